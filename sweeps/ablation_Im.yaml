# Rebuilds Fig. D7 (left): the InfoNCE constraint I_m in {-1.0, -1.2, ..., -2.0} with
# I_n = -5.0 fixed, CPRL on Walker2d, 1M steps; SPEC section 5.
#
# Full-scale cost: 6 grid points x 5 seeds = 30 trials x 1,000,000 steps
#   = 30,000,000 training env steps, plus up to 3,000,000 evaluation policy steps per trial
#   (30 episodes every 10,000 steps).
# Expected wall time per trial, assuming ~100 env steps/s for cprl on 2 cores: training
#   1M / 100 = ~2.8 h + evaluation ~0.5 h = ~3.3 h per trial, ~100 trial-hours in all.
name: ablation_Im
algos: [cprl]
envs: [Walker2d-v5]
seeds: [0, 1, 2, 3, 4]
steps: 1000000
config: {eval_every: 10000, eval_episodes: 30, I_n: -5.0}
grid: {I_m: [-1.0, -1.2, -1.4, -1.6, -1.8, -2.0]}
resources: {cpu: 2, gpu: 0}
