"""Run lstmac's benchmarks and print their figures (same as `lstmac bench`).

    python benchmarks/run.py                 # us per step, rollouts per second, s per episode
    python benchmarks/run.py --full          # plus the full 3-seed reproduction
    python benchmarks/run.py --out bench.json

Each figure is measured against a plain NumPy loop of the same model in the same
run (the ratio column), because these machines are noisy.
"""

import sys

from lstmac.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
