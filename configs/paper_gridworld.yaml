# The paper's 5x5 grid-world experiment (Section 5, Appendix B): `neural-samm reproduce`.
# Every key is at the library default; this file is that default written out, so editing a
# copy is the way to run a variant. The paper leaves several choices open (danger cells, P0,
# feature formulas, whether the goal may be perturbed, ...): docs/paper_grid.md gives ours.
name: paper_gridworld
seed: 0
device: cpu                 # auto | cpu | cuda | cuda:N (neural_samm.devices)
env:
  kind: grid
  rows: 5
  cols: 5
  goal: [4, 4]
  danger: [[1, 1], [1, 3], [3, 2]]
  initial: [[0, 0, 0.4], [0, 4, 0.2], [4, 0, 0.2], [2, 0, 0.2]]
  slip: 0.0
  gamma: 0.9                # Table 3
  perturb_radius: 1         # one-cell shifts up/down/left/right (Appendix B.2)
  perturb_goal: false
  terminal_goal: false
  reward_on: believed       # the paper's Appendix A.4; see ../shared notes "Keep the reward..."
  objects: []               # env.kind objectworld only: [[row, col, colour], ...]
  n_colours: 2
layouts:                    # env.kind grid_family | objectworld_family (and encoders pretrained
                            # across layouts): the family generator and its disjoint
                            # pretrain / tune / report layouts
  rows: null                # [lo, hi]; null: 7-10 on grids, 10-16 on object worlds
  cols: null                # null: square layouts
  n_danger: null            # null: 3-6 on grids, 0 on object worlds
  n_initial: null           # null: 2-4
  goal: anywhere            # anywhere | corner | border
  n_objects: null           # object worlds; null: 6-12
  pretrain: [0, 20]         # encoders trained across layouts learn from these [lo, hi)
  tune: [20, 40]            # settings are chosen on these
  report: [1000, 1020]      # numbers are reported from these
  use: report
  index: null               # irl on a family: the layout (null: the first of `use`)
  transfer: true            # transfer_scc / transfer_evd on the next layout of the same role
features:
  kind: paper_grid          # goal reached, horizontal/vertical direction, danger, near boundary
  true_kind: auto           # the true reward's features: here paper_grid
  # the keys below apply to kind: learned (docs/neural.md)
  encoder: coord            # mlp (coords | one_hot), cnn, local or coord (image, any size)
  obs: auto                 # auto: coords for mlp, image for the others
  dim: 3
  hidden: [64, 64]
  spectral_norm: false
  pretrain: reward_rule     # none | autoencoder | dynamics | neighbourhood | presence |
                            # rewards | reward_rule (known rewards, one shared readout)
  pretrain_on: auto         # layout | family (across layouts.pretrain); auto: family for the
                            # reward objectives
  pretrain_weights: null    # reward objectives: the pretrain layouts' rule (null: true_weights)
  pretrain_steps: 400
  pretrain_episodes: 200
  pretrain_radius: 3        # image window of neighbourhood / presence
  joint: false              # train the encoder inside SAMM-IRL (robust margin objective)
  joint_steps: 20
  joint_lr: 0.01
true_weights: [0.68, 0.34, 0.34, -0.51, -0.17]   # w* of Table 4
adversary:
  kind: uniform             # used by `neural-samm irl`; `reproduce` sweeps reproduce.adversaries
expert:
  solver: exact
demos:
  exact: true               # the sampled setting is reproduce.sampled_*
irl:
  method: samm
  iterations: 30
  inner: best_response      # Figure 3b: the observer meets the expert's fixed adversary
  qp: projection            # Abbeel & Ng's projection variant (the QP is irl.qp=max_margin)
  select: closest           # the w whose policy's mu~ came closest to mu~_E
  tol: 1.0e-06
  adversary_mode: fixed
  inner_steps: 100
  inner_restarts: 2
  solver: exact
  mce_steps: 300            # irl.method=mce | sa_mce: optimiser steps, soft-policy temperature
  temperature: 1.0
reproduce:
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, max_margin]
  variants: [as_written]    # also SAMM-IRL as Algorithm 3 is written (irl.qp=max_margin,
                            # irl.select=last), its own column; [] runs none
  seeds: 3
  sampled_episodes: 500     # Table 3: 500 episodes, 100 steps per trajectory
  sampled_max_steps: 100
  table2_adversary: uniform
ablate:                     # neural-samm ablate: feature sets x adversaries x seeds x methods
  feature_sets:
    - paper_grid
    - paper_grid[-goal]
    - paper_grid[-horizontal]
    - paper_grid[-vertical]
    - paper_grid[-danger]
    - paper_grid[-boundary]
    - one_hot
    - {kind: learned}         # the default learned features (docs/neural.md)
    - {kind: learned, encoder: mlp, dim: 8, pretrain: none}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: autoencoder, pretrain_steps: 300}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: none, spectral_norm: true}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: autoencoder, pretrain_steps: 300,
       spectral_norm: true}
  adversaries: [uniform, rs, critic]
  methods: [samm, max_margin]
  seeds: 3
dqn:                        # neural-samm train-expert: a deep expert trained against the adversary
  preset: auto              # auto | grid | cartpole (neural_samm.config.DQNConfig presets)
  num_envs: 16              # batched grid sub-environments
  obs: coords               # coords | image
  max_steps: 100
  eval_episodes: 200
  demo_episodes: 256
  demo_max_steps: 100
  demo_epsilon: 0.05        # the recorded expert acts epsilon-greedily
  # the DQN hyper-parameters (DQNConfig); null: the preset's value (docs/config.md lists both)
  frames: null
  frames_per_batch: null
  init_random_frames: null
  buffer_size: null
  batch_size: null
  updates_per_batch: null
  lr: null
  gamma: null
  double_dqn: null
  loss_function: null
  target_update: null
  target_update_every: null
  tau: null
  eps_start: null
  eps_end: null
  eps_frames: null
  hidden: null
  max_grad_norm: null
  checkpoint_every: null
  select_every: null        # keep the best of greedy evaluations every N frames (0: the last)
  select_episodes: null
  robust: null              # none | sa_pgd | sa_ibp (SA-DQN; CartPole) | sa_set (grids)
  robust_kappa: null
  robust_eps: null
  robust_pgd_steps: null
  robust_margin: null
  robust_eps_frames: null
  robust_select_under_attack: null
  select_clean_too: null
  attack_fraction: null     # share of training observations the adversary attacks (1: all)
