# Quickstart: a few minutes on a laptop. SAC and CPRL on InvertedPendulum-v5, one seed,
# 4,000 steps each; not a paper table or figure (SPEC section 5 lists those), just a check that
# everything runs end to end: cprl-sweep sweeps/quickstart.yaml && cprl-report results/quickstart
#
# Full-scale cost: 2 trials x 4,000 steps = 8,000 training env steps, plus 4 evaluations of 5
#   episodes per trial (up to 20,000 policy steps).
# Expected wall time per trial, assuming ~100 env steps/s for cprl on 2 cores: ~40 s for cprl,
#   less for sac, plus ~10 s of Ray start-up for the sweep (measured numbers: docs/sweeps.md).
name: quickstart
algos: [sac, cprl]
envs: [InvertedPendulum-v5]
seeds: [0]
steps: 4000
config: {eval_every: 1000, eval_episodes: 5, learning_starts: 1000, log_every: 500,
         checkpoint_every: 1000}
resources: {cpu: 1, gpu: 0}
