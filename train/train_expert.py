"""A deep expert: ``python train/train_expert.py --config F [--out D] [--resume] [k=v ...]``."""

import sys

from neural_samm.cli import main

if __name__ == "__main__":
    sys.exit(main(["train-expert", *sys.argv[1:]]))
