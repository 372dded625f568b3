"""Run lstmac's benchmarks and print their figures (same as `lstmac speed`).

    python benchmarks/speed.py                 # us per step, rollouts per second, s per episode
    python benchmarks/speed.py --full          # plus the full 3-seed reproduction
    python benchmarks/speed.py --out bench.json

Each figure is measured against a plain NumPy loop of the same model in the same
run (the ratio column), because these machines are noisy.
"""

import sys

from lstmac.cli import main

if __name__ == "__main__":
    sys.exit(main(["speed", *sys.argv[1:]]))
