name: cartpole_sa_ibp_dqn
seed: 0
device: cpu
env:
  kind: cartpole
  rows: 5
  cols: 5
  goal: [4, 4]
  danger:
  - [1, 1]
  - [1, 3]
  - [3, 2]
  initial:
  - [0, 0, 0.4]
  - [0, 4, 0.2]
  - [4, 0, 0.2]
  - [2, 0, 0.2]
  slip: 0.0
  gamma: 0.9
  perturb_radius: 1
  perturb_goal: false
  terminal_goal: false
  reward_on: believed
  objects: []
  n_colours: 2
layouts:
  goal: anywhere
  pretrain: [0, 20]
  tune: [20, 40]
  report: [1000, 1020]
  use: report
  transfer: true
features:
  kind: paper_grid
  true_kind: auto
  encoder: coord
  obs: auto
  dim: 3
  hidden: [64, 64]
  spectral_norm: false
  pretrain: reward_rule
  pretrain_on: auto
  pretrain_steps: 400
  pretrain_episodes: 200
  pretrain_radius: 3
  joint: false
  joint_steps: 20
  joint_lr: 0.01
true_weights: [0.68, 0.34, 0.34, -0.51, -0.17]
adversary: {kind: critic, eps: 0.0, pgd_steps: 1, pgd_objective: clean_action_q}
expert: {solver: exact}
demos: {exact: true}
irl: {method: samm, iterations: 30, inner: best_response, qp: projection, select: closest,
  tol: 1.0e-06, adversary_mode: fixed, inner_steps: 100, inner_restarts: 2, solver: exact,
  mce_steps: 300, temperature: 1.0}
reproduce:
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, max_margin]
  variants: [as_written]
  seeds: 3
  sampled_episodes: 500
  sampled_max_steps: 100
  table2_adversary: uniform
ablate:
  feature_sets:
  - {name: paper_grid, kind: paper_grid}
  - {name: 'paper_grid[-goal]', kind: 'paper_grid[-goal]'}
  - {name: 'paper_grid[-horizontal]', kind: 'paper_grid[-horizontal]'}
  - {name: 'paper_grid[-vertical]', kind: 'paper_grid[-vertical]'}
  - {name: 'paper_grid[-danger]', kind: 'paper_grid[-danger]'}
  - {name: 'paper_grid[-boundary]', kind: 'paper_grid[-boundary]'}
  - {name: one_hot, kind: one_hot}
  - name: learned_coord_image_d3_reward_rule
    kind: learned
    encoder: coord
    obs: auto
    dim: 3
    hidden: [64, 64]
    spectral_norm: false
    pretrain: reward_rule
    pretrain_on: auto
    pretrain_weights: null
    pretrain_steps: 400
    pretrain_episodes: 200
    pretrain_radius: 3
    joint: false
    joint_steps: 20
    joint_lr: 0.01
  - name: learned_mlp_coords
    kind: learned
    encoder: mlp
    obs: auto
    dim: 8
    hidden: [64, 64]
    spectral_norm: false
    pretrain: none
    pretrain_on: auto
    pretrain_weights: null
    pretrain_steps: 400
    pretrain_episodes: 200
    pretrain_radius: 3
    joint: false
    joint_steps: 20
    joint_lr: 0.01
  - name: learned_mlp_coords_autoencoder
    kind: learned
    encoder: mlp
    obs: auto
    dim: 8
    hidden: [64, 64]
    spectral_norm: false
    pretrain: autoencoder
    pretrain_on: auto
    pretrain_weights: null
    pretrain_steps: 300
    pretrain_episodes: 200
    pretrain_radius: 3
    joint: false
    joint_steps: 20
    joint_lr: 0.01
  - name: learned_mlp_coords_sn
    kind: learned
    encoder: mlp
    obs: auto
    dim: 8
    hidden: [64, 64]
    spectral_norm: true
    pretrain: none
    pretrain_on: auto
    pretrain_weights: null
    pretrain_steps: 400
    pretrain_episodes: 200
    pretrain_radius: 3
    joint: false
    joint_steps: 20
    joint_lr: 0.01
  - name: learned_mlp_coords_autoencoder_sn
    kind: learned
    encoder: mlp
    obs: auto
    dim: 8
    hidden: [64, 64]
    spectral_norm: true
    pretrain: autoencoder
    pretrain_on: auto
    pretrain_weights: null
    pretrain_steps: 300
    pretrain_episodes: 200
    pretrain_radius: 3
    joint: false
    joint_steps: 20
    joint_lr: 0.01
  adversaries: [uniform, rs, critic]
  methods: [samm, max_margin]
  seeds: 3
dqn: {preset: cartpole, num_envs: 16, obs: coords, max_steps: 100, eval_episodes: 20,
  demo_episodes: 32, demo_max_steps: 500, demo_epsilon: 0.05, frames: 50000, robust: sa_ibp,
  robust_kappa: 1.0}
