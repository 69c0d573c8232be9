# A DQN expert on the paper's 5x5 grid trained by ATLA's alternation (Zhang et al. 2021,
# Algorithm 1): the first 5,120 frames clean, then at every checkpoint boundary (every
# 5,120 frames) the optimal adversary of the network's greedy policy is learned by DQN over
# B(s) (`adversary.kind: learned`, its defaults) and trained against; a last adversary is
# learned against the trained expert for its evaluation and demonstrations.
# `neural-samm train-expert --config configs/expert_grid_atla.yaml --out OUT` (about 1.5 min on one core)
# Measured (docs/results.md, "Robust training on the grid"): a trade of clean success for
# value under the exact optimal adversary, not a robust expert.
name: grid_atla_dqn
seed: 0
env:
  terminal_goal: true
  reward_on: true_state     # the DQN collects the reward of the true state
true_weights: [1.0, 0.0, 0.0, -1.0, 0.0]
adversary:
  kind: learned
dqn:
  preset: grid
  obs: coords
  num_envs: 16
  max_steps: 50
  eval_episodes: 256
  demo_episodes: 256
  demo_max_steps: 50
