# Learned vs handcrafted features on object worlds nobody tuned on (issue 10):
# `neural-samm ablate --config configs/families_objectworld.yaml` (69 min on 2 cores).
# 20 REPORT layouts (2000-2019; 10x10-16x16, 6-12 objects of 2 colours; the true reward is
# the object rule of neural_samm.samdp.ObjectWorld, outside the span of the paper's five
# features) x 3 seeds x 4 adversaries x 2 methods (SAMM-IRL, SA-MCE IRL). The learned set is
# the default of `features: {kind: learned}` (a coord encoder of 3 features trained across
# layouts.pretrain on their known rewards through one shared readout, `pretrain:
# reward_rule`), chosen on the grid family's tune layouts and checked on this family's
# (configs/families_objectworld_tune_methods.yaml; docs/neural.md).
name: families_objectworld
env:
  kind: objectworld_family
  n_colours: 2
layouts:
  pretrain: [0, 20]
  tune: [20, 30]
  report: [2000, 2020]
  use: report
ablate:
  feature_sets:
    - paper_grid
    - {kind: learned, name: learned_default}
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, sa_mce]
  seeds: 3
