# Learned vs handcrafted features on layouts nobody tuned on (issue 10), paper-style family:
# `neural-samm ablate --config configs/families_grid.yaml` (61 min on 2 cores).
# 20 REPORT layouts (7x7-10x10 grids, 3-6 danger cells, 2-4 weighted starts; the true reward
# is the paper's w* on each layout's five features) x 3 seeds x 4 adversaries x 2 methods
# (SAMM-IRL, SA-MCE IRL). Every setting was chosen on the tune layouts
# (configs/families_grid_tune*.yaml, configs/families_objectworld_tune.yaml; docs/neural.md).
# Encoders trained across layouts learn on layouts.pretrain, with the known rewards of those
# layouts read through one shared readout (pretrain: reward_rule, the default);
# coord_rule_other_rule learns from another rule (goal +1, danger -1) and is scored on w*:
# the encoder off the reward family it was trained on. The report range starts at 2000:
# layouts 1000-1005 were looked at while prototyping (docs/neural.md).
name: families_grid
env:
  kind: grid_family
layouts:
  pretrain: [0, 20]
  tune: [20, 30]
  report: [2000, 2020]
  use: report
ablate:
  feature_sets:
    - paper_grid
    - {kind: learned, name: learned_default}
    - {kind: learned, encoder: coord, dim: 3, pretrain: reward_rule, pretrain_steps: 400,
       pretrain_weights: [1.0, 0.0, 0.0, -1.0, 0.0], name: coord_rule_other_rule}
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, sa_mce]
  seeds: 3
