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
    - {kind: learned}
    - {kind: learned, pretrain: autoencoder}
    - {kind: learned, spectral_norm: true}
    - {kind: learned, pretrain: autoencoder, spectral_norm: true}
    - {kind: learned, pretrain: dynamics}
    - {kind: learned, joint: true}
    - {kind: learned, encoder: cnn}
    - {kind: learned, encoder: local, dim: 4}                          # frozen
    - {kind: learned, encoder: local, dim: 4, pretrain: neighbourhood}
    - {kind: learned, encoder: local, dim: 4, pretrain: presence}      # the best learned set
  adversaries: [uniform, rs, critic, optimal]
  methods: [samm, max_margin]
  seeds: 3
