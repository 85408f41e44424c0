# Generalisation: which method to trust when the task moves. Every geometric class (one optimiser each, the one
# that suits it on CarGoal), the residual policy, BC from scratch and PPO from scratch, on two target goals no
# base policy knows (60 deg at 30 m, between the base goals' directions; -45 deg at 20 m, outside them and nearer)
# under five task conditions:
#   nominal                        the default car, demos and evaluation from the 3 m start disc
#   friction 0.4, mass 1,800 kg    other dynamics for the demos, the training rollouts and the evaluation
#   steer_gain -1                  a mirrored steering actuator (the expert compensates it; the bases do not)
#   steer_offset 0.1 rad           a steering offset
#   wide start                     demos from the default disc, evaluation from a 15 m one (eval_env)
# from 1, 2, 7 and 28 expert episodes (PPO: 200,000 env steps of the target task's reward, no demos).
# Demo-based trials select on held-out demo episodes (selection: held_out). 5 seeds, 50 evaluation episodes.
#   geoadapt sweep run sweeps/generalisation.yaml && geoadapt report --experiment generalisation
# Published before the states prior (docs/results/): the imitation-loss prior (prior: rigid) and selection named
# explicitly, so these numbers still reproduce; the defaults now are prior: states and selection: states.
name: generalisation
description: geometric classes, residual, BC and PPO from scratch x 2 targets x 5 task conditions x 1-28 demo episodes
targets: [[15.0, 25.980762], [14.142136, -14.142136]]
configs:
  - {target_class: obs_align, optimiser: cem}
  - {target_class: obs_action_align, optimiser: cem}
  - {target_class: action_align, optimiser: cem}
  - {target_class: action_realign, optimiser: sgd}
  - {target_class: soft_switch, optimiser: sgd}
  - {target_class: residual, optimiser: sgd}
  - {target_class: scratch, optimiser: bc}
  - {target_class: scratch, optimiser: ppo, env_steps: 200000}
space:
  demo_episodes: {grid: [1, 2, 7, 28], when: {optimiser: [cem, sgd, bc]}}
  selection: {grid: [held_out], when: {optimiser: [cem, sgd, bc]}}
  prior: {grid: [rigid], when: {target_class: [obs_align, obs_action_align]}}
  env: {grid: [{}, {friction: 0.4, mass: 1800}, {steer_gain: -1}, {steer_offset: 0.1}]}
  eval_env: {grid: [{}, {start_radius: 15}], when: {env: {}}}
fixed:
  eval_episodes: 50
search: {algorithm: grid}
repeats: 5
metric: eval/success_rate
mode: max
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: generalisation}
