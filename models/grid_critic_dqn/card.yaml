name: grid_critic_dqn
description: DQN expert on grid trained against the critic adversary (critic attack)
command: neural-samm train-expert --config configs/expert_grid_critic.yaml --out models/grid_critic_dqn
  --quiet
seed: 0
created: '2026-12-13T22:44:13+00:00'
q_network:
  obs_shape:
  - 2
  num_actions: 4
  hidden:
  - 64
  - 64
  obs_mode: coords
dqn:
  frames: 20480
  frames_per_batch: 256
  init_random_frames: 512
  buffer_size: 50000
  batch_size: 128
  updates_per_batch: 32
  lr: 0.001
  gamma: 0.9
  double_dqn: true
  loss_function: smooth_l1
  target_update: soft
  target_update_every: 1
  tau: 0.02
  eps_start: 1.0
  eps_end: 0.05
  eps_frames: 6144
  hidden:
  - 64
  - 64
  max_grad_norm: 10.0
  checkpoint_every: 5120
  select_every: 0
  select_episodes: 5
  robust: none
  robust_kappa: 0.1
  robust_eps: 0.05
  robust_pgd_steps: 5
  robust_margin: 0.0
  robust_eps_frames: 0
  robust_select_under_attack: false
  select_clean_too: false
  attack_fraction: 1.0
  seed: 0
metrics:
  frames: 20480
  train_wall_seconds: 6.315356539000277
  frames_per_second: 3242.8889601919436
  final_epsilon: 0.05000000074505806
  adversary: critic
  env_attack: critic
  evaluation:
    none:
      mean_return: 0.1328125
      std_return: 0.6716478540453695
      success_rate: 0.78515625
      mean_length: 23.0078125
      episodes: 256
    uniform:
      mean_return: 0.5078125
      std_return: 0.6373295574847835
      success_rate: 1.0
      mean_length: 9.31640625
      episodes: 256
    rs:
      mean_return: 0.7421875
      std_return: 0.45493979254814587
      success_rate: 0.86328125
      mean_length: 16.5703125
      episodes: 256
    critic:
      mean_return: 0.61328125
      std_return: 0.540235928459444
      success_rate: 0.77734375
      mean_length: 21.5703125
      episodes: 256
  demos:
    episodes: 256
    steps: 5903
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
- policy.pt
- adversary_kernel.pt
config:
  name: grid_critic_dqn
  seed: 0
  env:
    kind: grid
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
    terminal_goal: true
    reward_on: true_state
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
    pretrain: rewards
    pretrain_on: auto
    pretrain_steps: 400
    pretrain_episodes: 200
    pretrain_radius: 3
    joint: false
    joint_steps: 20
    joint_lr: 0.01
  true_weights:
  - 1.0
  - 0.0
  - 0.0
  - -1.0
  - 0.0
  adversary:
    kind: critic
    mode: value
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
  reproduce:
    adversaries:
    - uniform
    - rs
    - critic
    - optimal
    methods:
    - samm
    - max_margin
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
      pretrain_steps: 300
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
      pretrain_steps: 300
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
    preset: grid
    num_envs: 16
    obs: coords
    max_steps: 50
    eval_episodes: 256
    demo_episodes: 256
    demo_max_steps: 50
    demo_epsilon: 0.05
