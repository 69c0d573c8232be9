# A DQN expert on gymnasium's CartPole-v1 trained against the critic adversary: one-step PGD
# on the learner's live Q-network in an L-inf ball of radius adversary.eps (raw observation
# units), towards the worst clean action (pgd_objective target_cross_entropy, SA-DQN's attack).
# The objective was chosen on tune seeds 100-101 (docs/results.md, "Robust training on
# CartPole"): under the other objective (the clean greedy action's Q, which on CartPole tends
# to help the agent) the trained experts lost their clean return (218-490). Snapshots are
# kept by the lower of their return clean and under the attack (select_clean_too, chosen on
# tune seeds 102-103: it co-adapts with its attack there too, and the plain selection kept
# snapshots returning 180-215 clean).
# `neural-samm train-expert --config configs/expert_cartpole_critic.yaml --out models/cartpole_critic_dqn`
name: cartpole_critic_dqn
seed: 0
env:
  kind: cartpole
adversary:
  kind: critic
  eps: 0.05
  pgd_steps: 1               # one signed-gradient step (FGSM-like); 5 steps made training collapse
  pgd_objective: target_cross_entropy
dqn:
  preset: cartpole
  frames: 50000
  select_clean_too: true     # keep the snapshot by min(clean, under the attack): seeds 102-103
  eval_episodes: 20
  demo_episodes: 32
  demo_max_steps: 500
