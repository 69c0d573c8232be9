"""The feature ablation: ``python train/ablate.py [--config F] [--out D] [k=v ...]``."""

import sys

from neural_samm.cli import main

if __name__ == "__main__":
    sys.exit(main(["ablate", *sys.argv[1:]]))
