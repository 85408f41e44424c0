# The paper's Fig. 1 on the Sawyer arm (Meta-World's reach, goal hidden; the metaworld extra): success against
# demo timesteps for every target class x optimiser (CEM, SGD, BC, AWR, PPO), demo timesteps in
# {250, 500, 1000, 2000, 4000}, 3 seeds, on the arm's default target; with the residual policy, BC from scratch and
# PPO from scratch as baselines. PPO learns from the target's reward alone with 50,000 env steps (from scratch it
# reaches 95% success within about 10,000 on this task: geoadapt bench ppo --task sawyer_reach). Pairs that do not
# apply (scratch + cem) are skipped. 426 trials; 29 min 47 s on 2 cores (measured end to end, load average 0.5
# before it, nothing beside it; on a machine where sample_efficiency + switching took 25 min). With `repeats: 5` it
# is the 710-trial table of docs/results/sawyer_sample_efficiency.md, in 5/3 of the time.
# Resumable: geoadapt sweep resume sweep_runs/sawyer_sample_efficiency
#   geoadapt sweep run sweeps/sawyer_sample_efficiency.yaml && geoadapt report --experiment sawyer_sample_efficiency
# Published before the states prior (docs/results/): the imitation-loss prior (prior: rigid) and selection named
# explicitly, so these numbers still reproduce; the defaults now are prior: states and selection: states.
name: sawyer_sample_efficiency
description: sawyer_reach, target class x optimiser x demo timesteps x 3 seeds, with the from-scratch baselines
task: sawyer_reach
space:
  target_class: {grid: [obs_align, action_align, action_realign, soft_switch, hard_switch, residual, scratch]}
  optimiser: {grid: [cem, sgd, bc, awr, ppo]}
  demo_timesteps: {grid: [250, 500, 1000, 2000, 4000], when: {optimiser: [cem, sgd, bc, awr]}}
  epsilon: {grid: [0.1], when: {target_class: hard_switch}}
  prior: {grid: [rigid], when: {target_class: obs_align}}
  env_steps: {grid: [50000], when: {optimiser: ppo}}
fixed:
  selection: train
  eval_episodes: 100
search: {algorithm: grid}
repeats: 3
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: sawyer_sample_efficiency}
