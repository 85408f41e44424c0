# Cross-validated selection on the generalisation targets: obs_align and obs_action_align (CEM), the nominal task,
# 1, 2, 7 and 28 expert episodes, the base and fit-vs-prior chosen over 4 folds of the demo episodes
# (selection: cross_val; a single episode keeps held_out's split). 5 seeds, 50 evaluation episodes, as
# generalisation.yaml, whose held_out runs it is compared with in the README ("Cross-validated selection").
#   geoadapt sweep run sweeps/generalisation_cross_val.yaml && geoadapt report --experiment generalisation_cross_val
name: generalisation_cross_val
description: obs_align and obs_action_align (CEM) x 2 targets x 1-28 demo episodes, cross-validated selection
targets: [[15.0, 25.980762], [14.142136, -14.142136]]
configs:
  - {target_class: obs_align, optimiser: cem}
  - {target_class: obs_action_align, optimiser: cem}
space:
  demo_episodes: {grid: [1, 2, 7, 28]}
fixed:
  selection: cross_val
  eval_episodes: 50
search: {algorithm: grid}
repeats: 5
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: generalisation_cross_val}
