# Feature ablation on a 10x10 objectworld (`neural-samm ablate --config configs/ablation_objectworld.yaml`).
# The true reward is the object rule of neural_samm.samdp.ObjectWorld: -1 within 3 cells
# (Chebyshev) of a colour-0 object, +2 within 2 of a colour-1 object, +1 on the goal. The
# paper's five features know the goal, danger cells and walls, not the objects; the image
# observation has one channel per colour. The layout is random_objectworld(10, 10, 6, 2,
# seed=3) with P0 rounded to three decimals.
name: ablation_objectworld
seed: 0
env:
  kind: objectworld
  rows: 10
  cols: 10
  goal: [8, 6]
  danger: []
  initial: [[4, 8, 0.292], [2, 5, 0.253], [9, 3, 0.269], [4, 4, 0.186]]
  objects: [[4, 2, 0], [8, 9, 1], [9, 2, 1], [0, 3, 1], [2, 0, 0], [2, 2, 0]]
  n_colours: 2
  perturb_goal: false
ablate:
  feature_sets:
    - paper_grid
    - rbf
    - one_hot
    - {kind: learned, encoder: mlp, dim: 8, pretrain: none}                                   # MLP on coords, frozen
    - {kind: learned, encoder: mlp, dim: 8, pretrain: autoencoder, pretrain_steps: 300}
    - {kind: learned, encoder: cnn, dim: 8, pretrain: none}                      # CNN on the image, frozen
    - {kind: learned, encoder: cnn, dim: 8, pretrain: autoencoder, pretrain_steps: 300}
    - {kind: learned, encoder: cnn, dim: 8, pretrain: none, spectral_norm: true}
    - {kind: learned, encoder: local, dim: 8, pretrain: none}                          # frozen
    - {kind: learned, encoder: local, dim: 8, pretrain: neighbourhood, pretrain_steps: 300}
    - {kind: learned, encoder: local, dim: 8, pretrain: presence, pretrain_steps: 300}
    - {kind: learned, encoder: local, dim: 4, pretrain: presence, pretrain_steps: 300}
  adversaries: [uniform, rs, critic]
  methods: [samm, max_margin]
  seeds: 3
