# The paper's Fig. 1: success against demo timesteps for every target class x optimiser (CEM, SGD, BC, AWR, PPO),
# demo timesteps in {250, 500, 1000, 2000, 4000}, 5 seeds, on the default target goal; the baselines are in the
# grid too: residual policy (pi_base + f(s)), BC from scratch (scratch + bc) and PPO from scratch (scratch + ppo).
# Demo size is skipped for PPO, which learns from the target task's reward (200,000 env steps) and no demos.
# Pairs that do not apply (scratch + cem) are skipped. 710 trials; 1 h 35 min on 2 cores (measured end to end,
# with a CI run alongside for 12 minutes). Resumable: geoadapt sweep resume sweep_runs/sample_efficiency
#   geoadapt sweep run sweeps/sample_efficiency.yaml && geoadapt report --experiment sample_efficiency
# Published before the states prior (docs/results/): the imitation-loss prior (prior: rigid) and selection named
# explicitly, so these numbers still reproduce; the defaults now are prior: states and selection: states.
name: sample_efficiency
description: target class x optimiser x demo timesteps x 5 seeds, with the residual and from-scratch baselines
space:
  target_class: {grid: [obs_align, action_align, action_realign, soft_switch, hard_switch, residual, scratch]}
  optimiser: {grid: [cem, sgd, bc, awr, ppo]}
  demo_timesteps: {grid: [250, 500, 1000, 2000, 4000], when: {optimiser: [cem, sgd, bc, awr]}}
  epsilon: {grid: [0.1], when: {target_class: hard_switch}}
  prior: {grid: [rigid], when: {target_class: obs_align}}
  env_steps: {grid: [200000], when: {optimiser: ppo}}
fixed:
  selection: train
  eval_episodes: 100
search: {algorithm: grid}
repeats: 5
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: sample_efficiency}
