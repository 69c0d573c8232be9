# A DQN expert on gymnasium's CartPole-v1 trained with SA-DQN's regulariser in its
# convex-relaxation form (Zhang et al. 2020; `dqn.robust: sa_ibp`, neural_samm/rl/deep/robust.py):
# the TD loss plus kappa * the hinge on an interval bound (IBP) of the greedy action's worst
# Q-margin over the L-inf ball of radius robust_eps (raw observation units). The other settings
# are configs/expert_cartpole_sa_dqn.yaml's (kappa 1, margin c 0, robust_eps 0.05 from the first
# update, snapshots selected clean); the bound instead of PGD was chosen on tune seeds 100-101
# (docs/results.md, "SA-DQN with the interval bound").
# The critic adversary at eps 0 is the identity: training is clean, as benchmarks/robustness.py's
# sa_dqn mode trains with `--overrides dqn.robust=sa_ibp dqn.robust_kappa=1` (its seed-0 run).
# `neural-samm train-expert --config configs/expert_cartpole_sa_ibp.yaml --out models/cartpole_sa_ibp_dqn`
# `neural-samm evaluate --model models/cartpole_sa_ibp_dqn --out runs/ibp_eval --episodes 20 --attacks none,pgd --eps 0,0.025,0.05,0.1 --pgd-steps 10`
# copied to models/cartpole_sa_ibp_dqn/evaluation (evaluate never writes inside the model it reads);
# the same with --pgd-objective target_cross_entropy to models/cartpole_sa_ibp_dqn/evaluation_ce.
name: cartpole_sa_ibp_dqn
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
  robust: sa_ibp
  robust_kappa: 1.0         # SA-DQN (PGD)'s tuned kappa; sa_ibp chosen over sa_pgd on seeds 100, 101
