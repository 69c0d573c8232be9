# Choosing the learned-feature setting on the paper-style family's TUNE layouts (issue 10):
# `neural-samm ablate --config configs/families_grid_tune.yaml`. Encoders trained across
# layouts learn on layouts.pretrain; the candidates are compared on layouts.tune; the report
# layouts (configs/families_grid.yaml) take no part. The true reward of every layout is the
# paper's w* on its five features.
name: families_grid_tune
env:
  kind: grid_family         # paper-style layouts 7x7-10x10, 3-6 danger cells, 2-4 starts
layouts:
  pretrain: [0, 20]
  tune: [20, 30]
  report: [2000, 2020]      # see configs/families_grid.yaml
  use: tune
ablate:
  feature_sets:
    - paper_grid
    - one_hot
    - rbf
    - {kind: learned, name: mlp_coords}
    - {kind: learned, encoder: local, dim: 4, pretrain: presence, name: local_presence_layout}
    - {kind: learned, encoder: coord, dim: 8, pretrain: presence, pretrain_on: family,
       pretrain_steps: 400, name: coord_presence_family}
    - {kind: learned, encoder: coord, dim: 3, pretrain: rewards, pretrain_steps: 400,
       name: coord_rewards_d3}
    - {kind: learned, encoder: coord, dim: 5, pretrain: rewards, pretrain_steps: 400,
       name: coord_rewards_d5}
    - {kind: learned, encoder: coord, dim: 8, pretrain: rewards, pretrain_steps: 400,
       name: coord_rewards_d8}
  adversaries: [uniform, critic]
  methods: [samm]
  seeds: 2
