# Quickstart: every target class with CEM and SGD at two demo sizes, one seed, on the default target goal
# (21.2, 21.2), evaluated on 100 seeded episodes each. Pairs that do not apply are skipped.
# Runs on the embedded default (in-process Ray on 127.0.0.1, MLflow in ./mlflow.db) in well under 10 minutes
# on 2 cores:   geoadapt sweep run sweeps/quickstart.yaml   then   geoadapt report --experiment quickstart
name: quickstart
description: every target class x {cem, sgd} x {500, 2000} demo timesteps, seed 0
space:
  target_class: {grid: [obs_align, action_align, action_realign, soft_switch, hard_switch, residual, scratch]}
  optimiser: {grid: [cem, sgd]}
  demo_timesteps: {grid: [500, 2000]}
  epsilon: {grid: [0.1], when: {target_class: hard_switch}}
fixed:
  eval_episodes: 100
search: {algorithm: grid}
repeats: 1
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: quickstart}
