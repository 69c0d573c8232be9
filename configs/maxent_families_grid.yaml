# The MaxEnt family beside SAMM-IRL and Max-Margin IRL on report layouts of the paper-style
# family (issue 12): `neural-samm ablate --config configs/maxent_families_grid.yaml`.
# 10 REPORT layouts (2000-2009: 7x7-10x10 grids, 3-6 danger cells, 2-4 weighted starts; the
# true reward is the paper's w* on each layout's five features) x 3 seeds x 5 adversaries
# (none included) x 4 methods; the paper's five features, exact expectations; every method
# at its defaults (irl.mce_steps, irl.temperature not tuned), nothing chosen on these
# layouts. The companion of configs/maxent_paper_grid.yaml on layouts that are not the
# paper's.
name: maxent_families_grid
env:
  kind: grid_family
layouts:
  report: [2000, 2010]
  use: report
  transfer: false
ablate:
  feature_sets: [paper_grid]
  adversaries: [none, uniform, rs, critic, optimal]
  methods: [samm, max_margin, mce, sa_mce]
  seeds: 3
