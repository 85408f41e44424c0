# The quickstart as published before the states prior: obs_align's imitation-loss prior (prior: rigid) and the
# lowest-training-loss selection (selection: train) named, every other setting the quickstart's. Its report
# reproduces docs/results/quickstart_rigid.md (the quickstart's table until the states prior became the default).
#   geoadapt sweep run sweeps/quickstart_rigid.yaml && geoadapt report --experiment quickstart_rigid
name: quickstart_rigid
description: the quickstart with the imitation-loss prior and train selection
space:
  target_class: {grid: [obs_align, action_align, action_realign, soft_switch, hard_switch, residual, scratch]}
  optimiser: {grid: [cem, sgd]}
  demo_timesteps: {grid: [500, 2000]}
  epsilon: {grid: [0.1], when: {target_class: hard_switch}}
  prior: {grid: [rigid], when: {target_class: obs_align}}
fixed:
  selection: train
  eval_episodes: 100
search: {algorithm: grid}
repeats: 1
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: quickstart_rigid}
