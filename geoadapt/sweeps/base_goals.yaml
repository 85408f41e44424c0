# Nothing shifted: each single-base class on each of CarGoal's base goals, from 500 demo timesteps, 5 seeds. The
# selection by state evidence (the default) should keep that goal's own base, and the trial drive there.
#   geoadapt sweep run sweeps/base_goals.yaml && geoadapt report --experiment base_goals
name: base_goals
description: single-base classes on the base goals themselves, 500 demo timesteps, states selection
targets: [[30.0, 0.0], [0.0, 30.0], [-30.0, 0.0]]
configs:
  - {target_class: obs_align, optimiser: cem}
  - {target_class: obs_action_align, optimiser: cem}
  - {target_class: action_align, optimiser: cem}
  - {target_class: action_align, optimiser: sgd}
  - {target_class: action_realign, optimiser: sgd}
  - {target_class: residual, optimiser: sgd}
fixed:
  demo_timesteps: 500
  eval_episodes: 50
search: {algorithm: grid}
repeats: 5
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: base_goals}
