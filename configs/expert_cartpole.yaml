# A DQN expert on gymnasium's CartPole-v1 trained without an adversary (the clean expert;
# the preset of `DQNConfig.cartpole()`: rl-baselines3-zoo's hyper-parameters, double DQN).
# `neural-samm train-expert --config configs/expert_cartpole.yaml --out models/cartpole_dqn`
name: cartpole_dqn
seed: 0
env:
  kind: cartpole
adversary:
  kind: none
dqn:
  preset: cartpole
  frames: 50000
  eval_episodes: 20
  demo_episodes: 32
  demo_max_steps: 500
