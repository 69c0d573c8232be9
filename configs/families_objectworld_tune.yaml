# Choosing the learned-feature setting on the object-world family's TUNE layouts (issue 10):
# `neural-samm ablate --config configs/families_objectworld_tune.yaml`. Object worlds of
# 10x10-16x16 cells with 6-12 objects of 2 colours; the true reward is the object rule of
# neural_samm.samdp.ObjectWorld, outside the span of the paper's five features. Encoders
# trained across layouts learn on layouts.pretrain; candidates are compared on layouts.tune.
name: families_objectworld_tune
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
    - one_hot
    - {kind: learned, encoder: local, dim: 8, pretrain: presence, name: local_presence_layout}
    - {kind: learned, encoder: coord, dim: 3, pretrain: rewards, pretrain_steps: 400,
       name: coord_rewards_d3}
    - {kind: learned, encoder: coord, dim: 5, pretrain: rewards, pretrain_steps: 400,
       name: coord_rewards_d5}
    - {kind: learned, encoder: coord, dim: 8, pretrain: rewards, pretrain_steps: 400,
       name: coord_rewards_d8}
  adversaries: [uniform, critic]
  methods: [samm]
  seeds: 2
