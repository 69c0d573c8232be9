# SAMM-IRL from the shipped DQN expert models/grid_critic_dqn, without training an expert:
# `neural-samm irl --config configs/irl_grid_critic_dqn.yaml` (irl.method=max_margin for the
# baseline). The world and true reward are the expert's (configs/expert_grid_critic.yaml);
# mu~_E comes from its recorded demonstrations, and the learner meets the tabular kernel
# the critic applied to that expert (models/grid_critic_dqn/adversary_kernel.pt).
name: irl_grid_critic_dqn
seed: 0
env:
  terminal_goal: true
  reward_on: true_state     # the DQN collects the reward of the true state
true_weights: [1.0, 0.0, 0.0, -1.0, 0.0]
adversary:
  kind: critic              # the model's; checked against its card
demos:
  source: models/grid_critic_dqn
