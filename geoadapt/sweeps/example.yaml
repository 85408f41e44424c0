# A small sweep for the tests and a first look: two target classes x two optimisers, hysteresis searched for
# hard switching only, two seeds each. Trials are tiny (few demos, iterations and evaluation episodes).
name: example
description: obs_align and hard_switch, CEM and SGD, on the default target goal
targets: [[21.21, 21.21]]
fixed:
  demo_timesteps: 200
  iterations: 3
  eval_episodes: 8
space:
  target_class: {grid: [obs_align, hard_switch]}
  optimiser: {grid: [cem, sgd]}
  epsilon: {grid: [0.0, 0.3], when: {target_class: hard_switch}}
search:
  algorithm: grid
repeats: 1
metric: eval/success_rate
mode: max
resources: {cpu: 1}
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: geoadapt-example}
