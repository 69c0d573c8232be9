# A DQN expert on the paper's 5x5 grid trained against the critic adversary, which reads
# the learner's live Q-network and shows argmin over B(s) of max_a Q (Appendix B.2 item 3).
# `neural-samm train-expert --config configs/expert_grid_critic.yaml --out models/grid_critic_dqn`
# The goal ends the episode, and the reward is +1 on the goal and -1 on danger cells
# (w* = [1, 0, 0, -1, 0] on the paper's five features), so success = reaching the goal.
name: grid_critic_dqn
seed: 0
env:
  terminal_goal: true
  reward_on: true_state     # the DQN collects the reward of the true state
true_weights: [1.0, 0.0, 0.0, -1.0, 0.0]
adversary:
  kind: critic
dqn:
  preset: grid
  obs: coords
  num_envs: 16
  max_steps: 50
  eval_episodes: 256
  demo_episodes: 256
  demo_max_steps: 50
