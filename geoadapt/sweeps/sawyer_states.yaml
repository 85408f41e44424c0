# Geometry from what the demonstrations show, on the Sawyer arm: obs_align (translations: the arm's actions are
# world-frame, so a rotation would need them turned back) with the states prior (the default) and with the
# imitation-loss prior (prior: rigid, selection: train: the arm's published setting), against BC from scratch, on
# the arm's default target, 1 and 7 expert episodes, 5 seeds, 50 evaluation episodes.
#   geoadapt sweep run sweeps/sawyer_states.yaml && geoadapt report --experiment sawyer_states
name: sawyer_states
description: sawyer_reach, obs_align (CEM) with the states and the rigid prior, and BC from scratch x 1 and 7 demo episodes
task: sawyer_reach
configs:
  - {target_class: obs_align, optimiser: cem}
  - {target_class: obs_align, optimiser: cem, prior: rigid, selection: train}
  - {target_class: scratch, optimiser: bc, selection: held_out}
space:
  demo_episodes: {grid: [1, 7]}
fixed:
  eval_episodes: 50
search: {algorithm: grid}
repeats: 5
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: sawyer_states}
