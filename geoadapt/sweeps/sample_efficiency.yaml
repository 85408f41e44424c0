# The paper's Fig. 1: success against demo timesteps for every target class x optimiser (CEM, SGD, BC, AWR, PPO),
# demo timesteps in {250, 500, 1000, 2000, 4000}, 3 seeds, on the default target goal; the baselines are in the
# grid too: residual policy (pi_base + f(s)), BC from scratch (scratch + bc) and PPO from scratch (scratch + ppo).
# Demo size is skipped for PPO, which learns from the target task's reward (200,000 env steps) and no demos.
# Pairs that do not apply (scratch + cem) are skipped. 426 trials; 39 min 56 s on 2 cores (measured end to end, load
# average 0.9 before it, nothing beside it), so this sweep and switching.yaml take 45 min together. With
# `repeats: 5` it is the 710-trial table of docs/results/sample_efficiency.md, in 5/3 of the time.
# Resumable: geoadapt sweep resume sweep_runs/sample_efficiency
#   geoadapt sweep run sweeps/sample_efficiency.yaml && geoadapt report --experiment sample_efficiency
# Published before the states prior (docs/results/): the imitation-loss prior (prior: rigid) and selection named
# explicitly, so these numbers still reproduce; the defaults now are prior: states and selection: states.
name: sample_efficiency
description: target class x optimiser x demo timesteps x 3 seeds, with the residual and from-scratch baselines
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
repeats: 3
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: sample_efficiency}
