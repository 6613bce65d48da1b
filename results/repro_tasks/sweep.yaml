# Table D2 whole at 2-core scale (issue 27): the methods missing from the six tasks, with the
# protocol of sweeps/repro.yaml (3 seeds x 100,000 steps, learning_starts 10k, 10 evaluation
# episodes every 10k steps, SPEC's defaults otherwise). With results/repro/ (Hopper-v5,
# HalfCheetah-v5) and results/repro_ablations/ (Walker2d-v5's cprl at the default point and
# sac) it fills every cell of Table D2. SB3 SAC runs beside it as the reference:
#   python benchmarks/sb3_reference.py --envs Humanoid-v5 Ant-v5 Swimmer-v5 --out ...
#
# Trials (18, each 3 seeds in one process), in the order they run:
#   Walker2d-v5: lzsac, rpc, vib            (its cprl and sac: results/repro_ablations/)
#   Humanoid-v5: cprl, rpc, sac, lzsac, vib (cprl, rpc and sac first: Fig. D4)
#   Ant-v5, then Swimmer-v5: the same five
# checkpoint_every 10,000 (repro: 50,000): a session's end cuts every trial that runs, and a
#   trial resumes from its last checkpoint, so this loses at most 10k steps per cut trial. It
#   changes nothing else (a checkpoint is written, not read, unless the trial resumes).
# Swimmer keeps SPEC's gamma 0.99 on both sides (ours and SB3's); RL Zoo's 0.9999 is not used.
#
# Cost: 18 trials x 3 seeds x 100,000 steps = 5,400,000 training env steps (90,000 updates per
#   seed), plus 10 evaluations of 10 episodes per seed. One CPU and one torch thread per trial,
#   two trials at once on a 2-core machine.
# Calibration before the start (2026-12-18, 2-core AMD EPYC, AVX2): cprl and sac side by side,
#   one thread each, 3 seeds in one process, fused update, 2,000 updates; steady env steps per
#   second (train.csv sps, the row after the compile), with the session's other work beside:
#     Humanoid-v5  cprl 13.1  sac 12.8  (sac's critic reads the 348-d observation; cprl's the
#                                        latent, so here sac is no cheaper than cprl)
#     Ant-v5       cprl 18.5  sac 23.2
#     Swimmer-v5   cprl 19.3  sac 22.0
#     Walker2d-v5  cprl 9.9   vib 10.1  (a third process, tests, shared the 2 cores with these
#                                        two: lower bounds; repro_ablations measured 77-92 min
#                                        per Walker2d trial on a Xeon)
# Expected wall time: 90k updates at those rates, plus the random steps and evaluations, is
#   about 120 min per Humanoid trial, 85 per Ant trial and 80 per Swimmer trial for cprl; with
#   the other methods at their repro ratios to cprl (rpc 0.95, sac 0.8, vib 1.0, lzsac 1.4: no
#   fused path), about 5.3 cprl-trials per task: ~320 min wall for Humanoid, ~230 for Ant,
#   ~210 for Swimmer and ~140 for Walker2d's three, two at a time: ~15 h. SB3 SAC's 9 runs add
#   ~10 core-hours (its Hopper runs took ~55 min each alone; Humanoid's critic is ~2x that).
#   The issue's estimate was 11-13 h plus ~4 h. Measured per trial: docs/results.md.
# Run: cprl-sweep sweeps/repro_tasks.yaml --max-concurrent 2 (again to resume);
# report: cprl-report results/
name: repro_tasks
parts:
  - {algos: [lzsac, rpc, vib], envs: [Walker2d-v5]}
  - {algos: [cprl, rpc, sac, lzsac, vib], envs: [Humanoid-v5]}
  - {algos: [cprl, rpc, sac, lzsac, vib], envs: [Ant-v5]}
  - {algos: [cprl, rpc, sac, lzsac, vib], envs: [Swimmer-v5]}
seeds: [0, 1, 2]
steps: 100000
config: {learning_starts: 10000, eval_every: 10000, eval_episodes: 10, checkpoint_every: 10000}
vectorize_seeds: 3
resources: {cpu: 1, gpu: 0}
max_failures: 2
