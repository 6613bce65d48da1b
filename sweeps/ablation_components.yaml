# Rebuilds Fig. D6: CPRL vs its ablations non_infonce (no InfoNCE term) and non_cp (no
# information term at all) on Humanoid; SPEC section 5.
#
# Full-scale cost: 3 algos x 1 task x 5 seeds = 15 trials x 3,000,000 steps
#   = 45,000,000 training env steps, plus up to 9,000,000 evaluation policy steps per trial
#   (30 episodes every 10,000 steps).
# Expected wall time per trial, assuming ~100 env steps/s for cprl on 2 cores (the ablations
#   cost about the same): training ~8.3 h + Humanoid evaluation ~4 h (~570 eval steps/s)
#   = ~12 h per trial, ~180 trial-hours in all.
# The paper trains for the same length as its main runs; 3M steps is that length here.
name: ablation_components
algos: [cprl, non_infonce, non_cp]
envs: [Humanoid-v5]
seeds: [0, 1, 2, 3, 4]
steps: 3000000
config: {eval_every: 10000, eval_episodes: 30}
resources: {cpu: 2, gpu: 0}
