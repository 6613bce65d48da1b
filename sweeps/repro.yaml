# Reproduction at 2-core scale (issue 10): every method on Hopper-v5 (it terminates) and
# HalfCheetah-v5 (it never terminates), 3 seeds x 100,000 steps, SPEC's defaults otherwise.
# SB3 SAC runs beside it as the reference: benchmarks/sb3_reference.py (docs/results.md).
#
# Cost: 5 algos x 2 envs = 10 trials, each 3 seeds in one process (vectorize_seeds: 3), one CPU
#   and one torch thread per trial, so two trials run at once on a 2-core machine.
#   10 trials x 3 seeds x 100,000 steps = 3,000,000 training env steps (90,000 updates per seed),
#   plus 10 evaluations of 10 episodes per seed (up to 100,000 policy steps per seed).
# Estimated before the run, from two processes side by side with 1 thread each: sac about 100
#   and cprl about 62 seed-steps/s per process, so a sac trial ~50 min, a cprl trial ~80 min,
#   ~5 h for the sweep.
# Measured wall time (two trials at once on 2 cores, 3 seeds each), 929 min for the 10 trials:
#   cprl 81 and 84 min, sac 64 and 66 (beside an SB3 run for its first 45 min), rpc 77 and 79,
#   vib 125 and 128, lzsac 108 and 117 (vib and lzsac on a slower machine, lzsac partly beside
#   an SB3 run). Per trial, from each trial.json: docs/results.md, "Measured cost".
# SB3 SAC reference (benchmarks/sb3_reference.py, one process and one thread per run): 387 min
#   for its 6 runs, 51 to 56 min each, but 120 for HalfCheetah seed 1 (beside both lzsac trials).
# Run: cprl-sweep sweeps/repro.yaml (again to resume); report: cprl-report results/
name: repro
algos: [sac, cprl, rpc, vib, lzsac]
envs: [Hopper-v5, HalfCheetah-v5]
seeds: [0, 1, 2]
steps: 100000
config: {learning_starts: 10000, eval_every: 10000, eval_episodes: 10}
vectorize_seeds: 3
resources: {cpu: 1, gpu: 0}
max_failures: 2
