# Seeds 5-14 of generalisation_states.yaml's one-episode cells, logged to its experiment (15 seeds in all).
# Geometry from what the demonstrations show: obs_align with the states prior and state selection (the defaults),
# against BC from scratch on the same demos, on the two generalisation targets (60 deg at 30 m, -45 deg at 20 m),
# 1, 2, 7 and 28 expert episodes, seeds 0-4, 50 evaluation episodes; generalisation_states_one.yaml adds seeds
# 5-14 at one episode to the same experiment. The same trials with the imitation-loss prior are
# generalisation_cross_val.yaml's (prior: rigid, selection: cross_val).
#   geoadapt sweep run sweeps/generalisation_states.yaml && geoadapt sweep run sweeps/generalisation_states_one.yaml
#   geoadapt report --experiment generalisation_states
name: generalisation_states_one
description: obs_align (CEM, states prior and selection) and BC from scratch x 2 targets, one demo episode, seeds 5-14
targets: [[15.0, 25.980762], [14.142136, -14.142136]]
configs:
  - {target_class: obs_align, optimiser: cem}
  - {target_class: scratch, optimiser: bc, selection: held_out}
space:
  demo_episodes: {grid: [1]}
fixed:
  eval_episodes: 50
  seed: 5
search: {algorithm: grid}
repeats: 10
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: generalisation_states}
