"""The paper reproduction: ``python train/reproduce.py [--config F] [--out D] [k=v ...]``."""

import sys

from neural_samm.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
