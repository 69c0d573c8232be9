name: cartpole_sa_ibp_dqn
description: DQN expert on cartpole trained against the critic adversary (critic attack)
command: neural-samm train-expert --config configs/expert_cartpole_sa_ibp.yaml --out
  models/cartpole_sa_ibp_dqn --quiet
seed: 0
created: '2026-12-24T21:05:38+00:00'
q_network:
  obs_shape:
  - 4
  num_actions: 2
  hidden:
  - 256
  - 256
  obs_mode: null
dqn:
  frames: 50000
  frames_per_batch: 256
  init_random_frames: 1024
  buffer_size: 100000
  batch_size: 64
  updates_per_batch: 128
  lr: 0.0023
  gamma: 0.99
  double_dqn: true
  loss_function: smooth_l1
  target_update: hard
  target_update_every: 128
  tau: 0.005
  eps_start: 1.0
  eps_end: 0.04
  eps_frames: 8000
  hidden:
  - 256
  - 256
  max_grad_norm: 10.0
  checkpoint_every: 10240
  select_every: 5120
  select_episodes: 5
  robust: sa_ibp
  robust_kappa: 1.0
  robust_eps: 0.05
  robust_pgd_steps: 5
  robust_margin: 0.0
  robust_eps_frames: 0
  robust_select_under_attack: false
  select_clean_too: false
  attack_fraction: 1.0
  seed: 0
metrics:
  frames: 50176
  train_wall_seconds: 263.20141132900017
  frames_per_second: 190.63727563861846
  final_epsilon: 0.03999999910593033
  adversary: critic
  selected_frames: 15360
  selection_returns:
  - 81.19999694824219
  - 90.19999694824219
  - 486.79998779296875
  - 107.19999694824219
  - 131.0
  - 144.39999389648438
  - 121.0
  - 102.80000305175781
  - 98.19999694824219
  - 102.80000305175781
  env_attack: pgd
  evaluation:
    none:
      mean_return: 479.35
      std_return: 31.42813230212703
      success_rate: null
      mean_length: 479.35
      episodes: 20
    uniform:
      mean_return: 479.35
      std_return: 31.42813230212703
      success_rate: null
      mean_length: 479.35
      episodes: 20
    critic:
      mean_return: 479.35
      std_return: 31.42813230212703
      success_rate: null
      mean_length: 479.35
      episodes: 20
  demos:
    episodes: 32
    steps: 15397
versions:
  neural_samm: 0.1.0
  python: 3.11.7
  torch: 2.13.0+cpu
  torchrl: 0.15.0
  tensordict: 0.15.7
  gymnasium: 1.4.0
files:
- card.yaml
- config.yaml
- metrics.json
- q_network.pt
- demos.pt
config:
  name: cartpole_sa_ibp_dqn
  seed: 0
  device: cpu
  env:
    kind: cartpole
    rows: 5
    cols: 5
    goal:
    - 4
    - 4
    danger:
    - - 1
      - 1
    - - 1
      - 3
    - - 3
      - 2
    initial:
    - - 0
      - 0
      - 0.4
    - - 0
      - 4
      - 0.2
    - - 4
      - 0
      - 0.2
    - - 2
      - 0
      - 0.2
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
    pretrain:
    - 0
    - 20
    tune:
    - 20
    - 40
    report:
    - 1000
    - 1020
    use: report
    transfer: true
  features:
    kind: paper_grid
    true_kind: auto
    encoder: coord
    obs: auto
    dim: 3
    hidden:
    - 64
    - 64
    spectral_norm: false
    pretrain: reward_rule
    pretrain_on: auto
    pretrain_steps: 400
    pretrain_episodes: 200
    pretrain_radius: 3
    joint: false
    joint_steps: 20
    joint_lr: 0.01
  true_weights:
  - 0.68
  - 0.34
  - 0.34
  - -0.51
  - -0.17
  adversary:
    kind: critic
    eps: 0.0
    pgd_steps: 1
    pgd_objective: clean_action_q
  expert:
    solver: exact
  demos:
    exact: true
  irl:
    method: samm
    iterations: 30
    inner: best_response
    qp: projection
    select: closest
    tol: 1.0e-06
    adversary_mode: fixed
    inner_steps: 100
    inner_restarts: 2
    solver: exact
    mce_steps: 300
    temperature: 1.0
  reproduce:
    adversaries:
    - uniform
    - rs
    - critic
    - optimal
    methods:
    - samm
    - max_margin
    variants:
    - as_written
    seeds: 3
    sampled_episodes: 500
    sampled_max_steps: 100
    table2_adversary: uniform
  ablate:
    feature_sets:
    - name: paper_grid
      kind: paper_grid
    - name: paper_grid[-goal]
      kind: paper_grid[-goal]
    - name: paper_grid[-horizontal]
      kind: paper_grid[-horizontal]
    - name: paper_grid[-vertical]
      kind: paper_grid[-vertical]
    - name: paper_grid[-danger]
      kind: paper_grid[-danger]
    - name: paper_grid[-boundary]
      kind: paper_grid[-boundary]
    - name: one_hot
      kind: one_hot
    - name: learned_coord_image_d3_reward_rule
      kind: learned
      encoder: coord
      obs: auto
      dim: 3
      hidden:
      - 64
      - 64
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
      hidden:
      - 64
      - 64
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
      hidden:
      - 64
      - 64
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
      hidden:
      - 64
      - 64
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
      hidden:
      - 64
      - 64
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
    adversaries:
    - uniform
    - rs
    - critic
    methods:
    - samm
    - max_margin
    seeds: 3
  dqn:
    preset: cartpole
    num_envs: 16
    obs: coords
    max_steps: 100
    eval_episodes: 20
    demo_episodes: 32
    demo_max_steps: 500
    demo_epsilon: 0.05
    frames: 50000
    robust: sa_ibp
    robust_kappa: 1.0
