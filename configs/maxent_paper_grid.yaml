# The MaxEnt family beside SAMM-IRL and Max-Margin IRL on the paper's 5x5 grid (issue 12):
# `neural-samm ablate --config configs/maxent_paper_grid.yaml`. The paper's five features,
# exact expectations, every adversary, seeds 0-2; MCE IRL reads the observer's mu~_E as if it
# were actual (as Max-Margin IRL does), SA-MCE IRL feeds its soft policy the expert's
# adversary (docs/equations.md). irl.mce_steps and irl.temperature are their defaults, not
# tuned. A result about this grid only.
name: maxent_paper_grid
seed: 0
ablate:
  feature_sets: [paper_grid]
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, max_margin, mce, sa_mce]
  seeds: 3
