"""Train the exact expert of every adversary kind: ``python train/experts.py [--config F]``."""

import sys

from neural_samm.cli import main

if __name__ == "__main__":
    sys.exit(main(["experts", *sys.argv[1:]]))
