# The optimal and RS adversaries on the paper-style family's TUNE layouts (issue 10), run
# after the report showed learned features missing under the optimal adversary:
# `neural-samm ablate --config configs/families_grid_tune_optimal.yaml` (29 min on 2 cores).
# Tune layouts only; the report layouts (configs/families_grid.yaml) take no part.
name: families_grid_tune_optimal
env:
  kind: grid_family
layouts:
  pretrain: [0, 20]
  tune: [20, 30]
  report: [2000, 2020]
  use: tune
ablate:
  feature_sets:
    - paper_grid
    - {kind: learned, encoder: coord, dim: 3, pretrain: rewards, pretrain_steps: 400, name: coord_rewards_d3}
    - {kind: learned, encoder: coord, dim: 5, pretrain: rewards, pretrain_steps: 400, name: coord_rewards_d5}
    - {kind: learned, encoder: coord, dim: 8, pretrain: rewards, pretrain_steps: 400, name: coord_rewards_d8}
  adversaries: [optimal, rs]
  methods: [samm]
  seeds: 2
