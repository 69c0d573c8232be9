"""One IRL experiment: ``python train/irl.py --config F [--out D] [k=v ...]``."""

import sys

from neural_samm.cli import main

if __name__ == "__main__":
    sys.exit(main(["irl", *sys.argv[1:]]))
