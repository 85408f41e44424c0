# The paper's Figs. 3 and 4: hard switching over epsilon in {0, 0.05, 0.1, 0.2, 0.3, 0.5} with alpha = 0.9, alpha in
# {0.5, 1.0} at epsilon = 0.1 (alpha = 0.9 is in the first set), soft switching as the reference; 5 seeds each,
# trained by BC on 2,000 demo timesteps of the default target goal (outside the base goals' convex hull), with
# DART demos (the switching classes' default demonstrator noise, std 0.5) and success measured every 100 of BC's 1,000
# iterations during training (Fig. 3). 45 trials; 2 min 21 s on 2 cores.
#   geoadapt sweep run sweeps/switching.yaml && geoadapt report --experiment switching
name: switching
description: hard switching over epsilon and alpha, soft switching reference, 5 seeds
space:
  target_class: {grid: [hard_switch, soft_switch]}
  epsilon: {grid: [0.0, 0.05, 0.1, 0.2, 0.3, 0.5], when: {target_class: hard_switch}}
  alpha: {grid: [0.5, 0.9, 1.0], when: {epsilon: 0.1}}  # elsewhere alpha is the switching default, 0.9
fixed:
  optimiser: bc
  demo_timesteps: 2000
  iterations: 1000
  eval_every: 100
  train_eval_episodes: 20
  eval_episodes: 100
search: {algorithm: grid}
repeats: 5
max_concurrent_trials: 2
tracking: {experiment: switching}
