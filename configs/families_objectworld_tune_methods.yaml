# The object-world check of the grid family's choice (issue 10): the pretraining objective
# (`rewards`: a readout per layout; `reward_rule`: one readout shared by every layout) and the
# IRL method (SAMM-IRL, SA-MCE) on the object-world family's TUNE layouts:
# `neural-samm ablate --config configs/families_objectworld_tune_methods.yaml`.
# The report layouts take no part (docs/neural.md).
name: families_objectworld_tune_methods
env:
  kind: objectworld_family
  n_colours: 2
layouts:
  pretrain: [0, 20]
  tune: [20, 30]
  report: [2000, 2020]      # see configs/families_objectworld.yaml
  use: tune
ablate:
  feature_sets:
    - paper_grid
    - {kind: learned, encoder: coord, dim: 3, pretrain: rewards, pretrain_steps: 400,
       name: coord_rewards_d3}
    - {kind: learned, encoder: coord, dim: 3, pretrain: reward_rule, pretrain_steps: 400,
       name: coord_rule_d3}
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, sa_mce]
  seeds: 2
