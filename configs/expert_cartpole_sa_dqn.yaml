# A DQN expert on gymnasium's CartPole-v1 trained with SA-DQN's robustness regulariser
# (Zhang et al. 2020; `dqn.robust: sa_pgd`, neural_samm/rl/deep/robust.py): the TD loss plus
# kappa * the hinge on the greedy action's Q-margin over the L-inf ball of radius robust_eps
# (raw observation units), its inner maximum by 5-step PGD. Settings: kappa 1 (DQNConfig
# default 0.1), margin c 0, robust_eps 0.05 from the first update (no ramp), snapshots
# selected clean (tuned on seeds 100-101, docs/results.md "Robust training on CartPole").
# The critic adversary at eps 0 is the identity: training is clean, as benchmarks/robustness.py's
# sa_dqn mode trains (the same training config as its seed-0 run), and `neural-samm evaluate` can pick the PGD
# objective (--pgd-objective) of the model's own critic attack.
# `neural-samm train-expert --config configs/expert_cartpole_sa_dqn.yaml --out models/cartpole_sa_dqn`
# `neural-samm evaluate --model models/cartpole_sa_dqn --out runs/sa_eval --episodes 20 --attacks none,pgd --eps 0,0.025,0.05,0.1 --pgd-steps 10`
# copied to models/cartpole_sa_dqn/evaluation (evaluate never writes inside the model it reads);
# the same with --pgd-objective target_cross_entropy to models/cartpole_sa_dqn/evaluation_ce.
name: cartpole_sa_dqn
seed: 0
env:
  kind: cartpole
adversary:
  kind: critic
  eps: 0.0                   # the identity while training (clean training)
  pgd_steps: 1               # as configs/expert_cartpole_critic.yaml; no effect at eps 0
dqn:
  preset: cartpole
  frames: 50000
  eval_episodes: 20
  demo_episodes: 32
  demo_max_steps: 500
  robust: sa_pgd
  robust_kappa: 1.0         # tuned (seeds 100, 101) over kappa 1 with c 0 / 1 and ramp 0 / 25k frames
