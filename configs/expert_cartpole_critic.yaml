# A DQN expert on gymnasium's CartPole-v1 trained against the critic adversary: PGD on the
# learner's live Q-network in an L-inf ball of radius adversary.eps (raw observation units),
# minimising Q of the clean greedy action.
# `neural-samm train-expert --config configs/expert_cartpole_critic.yaml --out models/cartpole_critic_dqn`
name: cartpole_critic_dqn
seed: 0
env:
  kind: cartpole
adversary:
  kind: critic
  eps: 0.05
  pgd_steps: 1               # one signed-gradient step (FGSM-like); 5 steps made training collapse
dqn:
  preset: cartpole
  frames: 50000
  eval_episodes: 20
  demo_episodes: 32
  demo_max_steps: 500
