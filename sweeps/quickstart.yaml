# Quickstart: SAC and CPRL learn InvertedPendulum-v5 in a few minutes on a laptop, side by
# side (one core each); not a paper table or figure (SPEC section 5 lists those):
#   cprl-sweep sweeps/quickstart.yaml && cprl-report results/quickstart
# The methods keep SPEC's defaults; only the run is short: 15,000 steps, a 1,000-step
# uniform warm-up, and 5 evaluation episodes every 1,000 steps.
#
# Full-scale cost: 2 trials x 15,000 steps = 30,000 training env steps (14,000 updates per
#   trial), plus 15 evaluations of 5 episodes per trial (up to 75,000 policy steps).
# Measured wall time of the whole command on a 2-core machine: see the README ("Two commands").
name: quickstart
algos: [sac, cprl]
envs: [InvertedPendulum-v5]
seeds: [0]
steps: 15000
config: {eval_every: 1000, eval_episodes: 5, learning_starts: 1000, log_every: 500,
         checkpoint_every: 5000}
resources: {cpu: 1, gpu: 0}
