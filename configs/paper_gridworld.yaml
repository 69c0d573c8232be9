# The paper's 5x5 grid-world experiment (Section 5, Appendix B): `neural-samm reproduce`.
# Every key is at the library default; this file is that default written out, so editing a
# copy is the way to run a variant. The paper leaves several choices open (danger cells, P0,
# feature formulas, whether the goal may be perturbed, ...): docs/paper_grid.md gives ours.
name: paper_gridworld
seed: 0
env:
  kind: grid
  rows: 5
  cols: 5
  goal: [4, 4]
  danger: [[1, 1], [1, 3], [3, 2]]
  initial: [[0, 0, 0.4], [0, 4, 0.2], [4, 0, 0.2], [2, 0, 0.2]]
  slip: 0.0
  gamma: 0.9                # Table 3
  perturb_radius: 1         # one-cell shifts up/down/left/right (Appendix B.2)
  perturb_goal: false
  terminal_goal: false
  reward_on: believed       # the paper's Appendix A.4; see ../shared notes "Keep the reward..."
features:
  kind: paper_grid          # goal reached, horizontal/vertical direction, danger, near boundary
true_weights: [0.68, 0.34, 0.34, -0.51, -0.17]   # w* of Table 4
adversary:
  kind: uniform             # used by `neural-samm irl`; `reproduce` sweeps reproduce.adversaries
expert:
  solver: exact
demos:
  exact: true               # the sampled setting is reproduce.sampled_*
irl:
  method: samm
  iterations: 30
  inner: best_response      # Figure 3b: the observer meets the expert's fixed adversary
  qp: projection            # Abbeel & Ng's projection variant (the QP is irl.qp=max_margin)
  select: closest           # the w whose policy's mu~ came closest to mu~_E
  tol: 1.0e-06
  adversary_mode: fixed
  inner_steps: 100
  inner_restarts: 2
  solver: exact
reproduce:
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, max_margin]
  seeds: 3
  sampled_episodes: 500     # Table 3: 500 episodes, 100 steps per trajectory
  sampled_max_steps: 100
  table2_adversary: uniform
