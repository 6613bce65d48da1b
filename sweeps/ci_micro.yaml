# CI micro-sweep: every registry algorithm on InvertedPendulum-v5, 2 seeds x 5,000 steps, with
# a small evaluation. Not a paper table or figure; it proves every method trains, evaluates,
# checkpoints and writes its SPEC section 7 files through the real sweep machinery.
#   cprl-sweep sweeps/ci_micro.yaml --restart && python -m cprl.sweep.check results/ci_micro
#
# Small networks and batches (64) keep it quick; the code paths are those of a full run.
#
# Full-scale cost: 7 algos x 2 seeds = 14 runs x 5,000 steps = 70,000 training env steps
#   (4,000 updates per run after 1,000 random steps), plus 2 evaluations of 3 episodes per run.
# Expected wall time per trial, assuming ~100 env steps/s for cprl on 2 cores (the paper-size
#   networks; these small ones are faster): under a minute per trial; the two seeds of an algo
#   share one process (vectorize_seeds: 2), one core each trial. Measured wall time of the
#   whole sweep: see docs/sweeps.md.
name: ci_micro
algos: [sac, cprl, rpc, vib, lzsac, non_infonce, non_cp]
envs: [InvertedPendulum-v5]
seeds: [0, 1]
steps: 5000
config: {eval_every: 2500, eval_episodes: 3, learning_starts: 1000, log_every: 500,
         checkpoint_every: 2500, batch_size: 64, hidden_size: 64}
vectorize_seeds: 2
resources: {cpu: 1, gpu: 0}
max_failures: 1
