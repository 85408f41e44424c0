# Fig. 1's switching rows: soft and hard switching (epsilon 0.1, alpha 0.9) learned from demos by every demo-based
# optimiser, demo timesteps in {250, 500, 1000, 2000, 4000}, 5 seeds, on the default target goal. The switching
# classes' demos are noise-injected (DART, std 0.5: the trial default for these classes), so W sees the states
# closed-loop driving drifts into; `demo_noise: 0` gives the expert's clean demos. 200 trials.
#   geoadapt sweep run sweeps/switching_demos.yaml && geoadapt report --experiment switching_demos
name: switching_demos
description: soft and hard switching x demo-based optimiser x demo timesteps x 5 seeds
space:
  target_class: {grid: [soft_switch, hard_switch]}
  optimiser: {grid: [cem, sgd, bc, awr]}
  demo_timesteps: {grid: [250, 500, 1000, 2000, 4000]}
  epsilon: {grid: [0.1], when: {target_class: hard_switch}}
fixed:
  eval_episodes: 100
search: {algorithm: grid}
repeats: 5
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: switching_demos}
