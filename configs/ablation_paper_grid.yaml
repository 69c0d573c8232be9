# Feature ablation on the paper's 5x5 grid (`neural-samm ablate --config configs/ablation_paper_grid.yaml`):
# each of the paper's five features left out, all five, one-hot cells, and an MLP encoder on
# coords with and without autoencoder pretraining and spectral norm, plus joint training,
# a CNN on the image, and a local image encoder (docs/neural.md) frozen or pretrained.
# The true reward stays phi_paper . w* (features.true_kind: paper_grid).
name: ablation_paper_grid
seed: 0
ablate:
  feature_sets:
    - paper_grid
    - paper_grid[-goal]
    - paper_grid[-horizontal]
    - paper_grid[-vertical]
    - paper_grid[-danger]
    - paper_grid[-boundary]
    - one_hot
    - {kind: learned, encoder: mlp, dim: 8, pretrain: none}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: autoencoder, pretrain_steps: 300}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: none, spectral_norm: true}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: autoencoder, pretrain_steps: 300, spectral_norm: true}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: dynamics, pretrain_steps: 300}
    - {kind: learned, encoder: mlp, dim: 8, pretrain: none, joint: true}
    - {kind: learned, encoder: cnn, dim: 8, pretrain: none}
    - {kind: learned, encoder: local, dim: 4, pretrain: none}                          # frozen
    - {kind: learned, encoder: local, dim: 4, pretrain: neighbourhood, pretrain_steps: 300}
    - {kind: learned, encoder: local, dim: 4, pretrain: presence, pretrain_steps: 300}      # the best learned set
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, max_margin]
  seeds: 3
