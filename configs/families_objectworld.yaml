# Learned vs handcrafted features on object worlds nobody tuned on (issue 10):
# `neural-samm ablate --config configs/families_objectworld.yaml` (about 30 min on 2 cores).
# 10 REPORT layouts (2000-2009: half the range of configs/families_grid.yaml, for the time
# a run takes on 2 cores; 10x10-16x16, 6-12 objects of 2 colours; the true reward is the object
# rule of neural_samm.samdp.ObjectWorld, outside the span of the paper's five features) x 3
# seeds x 4 adversaries. The settings were chosen on the tune layouts of
# configs/families_objectworld_tune.yaml and configs/families_grid_tune.yaml
# (docs/neural.md). The learned set is pinned to `pretrain: rewards`, the default when these
# numbers were measured (a coord encoder of 3 features trained across layouts.pretrain on
# their known rewards, a readout per layout); the later default `reward_rule` (with SA-MCE)
# has not been run on the object-world report layouts.
name: families_objectworld
env:
  kind: objectworld_family
  n_colours: 2
layouts:
  pretrain: [0, 20]
  tune: [20, 30]
  report: [2000, 2010]
  use: report
ablate:
  feature_sets:
    - paper_grid
    - {kind: learned, pretrain: rewards, name: learned_default}
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm]
  seeds: 3
