# The ablations at 2-core scale (issue 18): Fig. D6 (CPRL's components) and Fig. D7 (its
# information constraints I_n and I_m) on Walker2d-v5, 3 seeds x 100,000 steps, with the
# settings of sweeps/repro.yaml and SPEC's defaults otherwise. The paper's Fig. D6 used
# Humanoid; at 100k steps a Humanoid barely stands, so D6 moves to Walker2d, Fig. D7's task.
# SB3 SAC runs beside it as the reference:
#   python benchmarks/sb3_reference.py --envs Walker2d-v5 --out results/repro_ablations
#
# Trials (8, each 3 seeds in one process), in the order they run:
#   cprl, I_n in {-5, -1, -10} at I_m = -1.4          Fig. D7 (right); -5/-1.4 is the default
#   cprl, I_m in {-1.0, -2.0} at I_n = -5             Fig. D7 (left), with -1.4 from above
#   non_infonce, non_cp                               Fig. D6
#   sac                                               Table D2's SAC row on a third task
#
# Cost: 8 trials x 3 seeds x 100,000 steps = 2,400,000 training env steps (90,000 updates per
#   seed), plus 10 evaluations of 10 episodes per seed (up to 100,000 policy steps per seed).
#   One CPU and one torch thread per trial, so two trials run at once on a 2-core machine.
# Expected wall time, from the repro run (cprl 81-84 min per trial two at a time): about 80-90
#   min per trial, ~6 h for the sweep, plus 3 SB3 runs of ~55 min.
# Measured wall time (two trials at once on a 2-core Xeon, 3 seeds each): cprl at I_n = -5 and
#   at I_n = -1, 77 min each. Per trial, from each trial.json: docs/results.md, "Measured
#   cost (ablations)", as the trials finish.
# Run: cprl-sweep sweeps/repro_ablations.yaml (again to resume); report: cprl-report results/
name: repro_ablations
parts:
  - {algos: [cprl], grid: {I_n: [-5.0, -1.0, -10.0], I_m: [-1.4]}}
  - {algos: [cprl], grid: {I_n: [-5.0], I_m: [-1.0, -2.0]}}
  - {algos: [non_infonce, non_cp, sac]}
envs: [Walker2d-v5]
seeds: [0, 1, 2]
steps: 100000
config: {learning_starts: 10000, eval_every: 10000, eval_episodes: 10}
vectorize_seeds: 3
resources: {cpu: 1, gpu: 0}
max_failures: 2
