# Cross-validated selection on the generalisation targets: obs_align and obs_action_align (CEM), the nominal task,
# 1, 2, 7 and 28 expert episodes, the base and fit-vs-prior chosen over 4 folds of the demo episodes
# (selection: cross_val; a single episode keeps held_out's split), against BC from scratch on the same demos.
# 15 seeds (from 1-2 episodes a 5-seed mean has a standard error of 0.05-0.14 here), 50 evaluation episodes.
# The README's "Cross-validated selection" compares it with generalisation.yaml's held_out runs (seeds 0-4).
#   geoadapt sweep run sweeps/generalisation_cross_val.yaml && geoadapt report --experiment generalisation_cross_val
# Published before the states prior (docs/results/): the imitation-loss prior (prior: rigid) and selection named
# explicitly, so these numbers still reproduce; the defaults now are prior: states and selection: states.
name: generalisation_cross_val
description: obs_align and obs_action_align (CEM, cross-validated) and BC from scratch x 2 targets x 1-28 demo episodes
targets: [[15.0, 25.980762], [14.142136, -14.142136]]
configs:
  - {target_class: obs_align, optimiser: cem, selection: cross_val}
  - {target_class: obs_action_align, optimiser: cem, selection: cross_val}
  - {target_class: scratch, optimiser: bc, selection: held_out}
space:
  demo_episodes: {grid: [1, 2, 7, 28]}
  prior: {grid: [rigid], when: {target_class: [obs_align, obs_action_align]}}
fixed:
  eval_episodes: 50
search: {algorithm: grid}
repeats: 15
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: generalisation_cross_val}
