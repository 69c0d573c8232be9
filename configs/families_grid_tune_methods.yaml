# Choosing the pretraining objective and the IRL method of the learned features on the paper-style
# family's TUNE layouts (issue 10), after the report showed SAMM-IRL's miss under the optimal
# adversary: `neural-samm ablate --config configs/families_grid_tune_methods.yaml` (21 min on
# 2 cores). rewards: a readout per layout; reward_rule: one readout shared by every layout.
# The report layouts take no part (docs/neural.md).
name: families_grid_tune_methods
env:
  kind: grid_family
layouts:
  pretrain: [0, 20]
  tune: [20, 30]
  report: [2000, 2020]      # see configs/families_grid.yaml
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
