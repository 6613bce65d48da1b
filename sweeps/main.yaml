# Rebuilds Table D2 and Fig. D2 (return: CPRL, LZSAC, RPC, VIB, plus SAC), Fig. D3 (CoT),
# Fig. D4 (Humanoid action sequences: cprl, rpc, sac) and Fig. D5 (bzip2 sizes); SPEC section 5.
#
# Full-scale cost: 5 algos x 6 tasks x 5 seeds = 150 trials x 3,000,000 steps
#   = 450,000,000 training env steps, plus evaluation: 30 episodes every 10,000 steps,
#   i.e. up to 300 x 30 x 1,000 = 9,000,000 deterministic policy steps per trial.
# Expected wall time per trial, assuming ~100 env steps/s for cprl on 2 cores (SPEC section 8;
#   sac and lzsac are faster, rpc/vib about the same): training 3M / 100 = ~8.3 h, evaluation
#   ~1.5 h (HalfCheetah, ~1,700 eval steps/s measured) to ~4 h (Humanoid, ~570 steps/s),
#   so ~10-12 h per trial and ~1,700 trial-hours (2 cores each) for the sweep.
# Run: cprl-sweep sweeps/main.yaml [--address auto]; report: cprl-report results/main
name: main
algos: [cprl, lzsac, rpc, vib, sac]
envs: [Walker2d-v5, Swimmer-v5, Hopper-v5, Ant-v5, HalfCheetah-v5, Humanoid-v5]
seeds: [0, 1, 2, 3, 4]
steps: 3000000
config: {eval_every: 10000, eval_episodes: 30}
resources: {cpu: 2, gpu: 0}
max_failures: 2
