# The Sawyer arm's quickstart (Meta-World's reach, goal hidden; the metaworld extra): every target class with CEM
# and SGD at two demo sizes, one seed, on the arm's default target (120 degrees about the base axis, outside the
# base goals' 75-105 degrees), evaluated on 100 seeded episodes each. Pairs that do not apply are skipped.
#   geoadapt sweep run sweeps/sawyer_quickstart.yaml   then   geoadapt report --experiment sawyer_quickstart
# Published before the states prior (docs/results/): the imitation-loss prior (prior: rigid) and selection named
# explicitly, so these numbers still reproduce; the defaults now are prior: states and selection: states.
name: sawyer_quickstart
description: sawyer_reach, every target class x {cem, sgd} x {500, 2000} demo timesteps, seed 0
task: sawyer_reach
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
tracking: {experiment: sawyer_quickstart}
