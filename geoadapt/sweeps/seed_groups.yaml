# Seed groups: every Optuna (TPE) trial is one config x 3 seeds run in lock step; the searcher sees the lower
# confidence bound mean - std/sqrt(3) of the success rate, so a lucky seed cannot win. In MLflow each config is a
# child run of the sweep with its seeds as children. Then:
#   geoadapt sweep best seed_groups --top 3 --out best.yaml --reevaluate 5
name: seed_groups
description: hard_switch x sgd, hysteresis and switching-loss weight tuned over seed groups of 3
fixed:
  target_class: hard_switch
  optimiser: sgd
  demo_timesteps: 500
  eval_episodes: 50
space:
  epsilon: {uniform: [0.0, 0.5]}
  alpha: {uniform: [0.5, 1.0]}
search: {algorithm: tpe, num_samples: 8, seed: 0}
seeds: {per_trial: 3, aggregate: lcb}
metric: eval/success_rate
mode: max
metric_reduction: last
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: seed-groups}
