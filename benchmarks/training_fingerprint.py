"""A tiny supervised training's weights, to check that a change leaves the training path bit-identical.

    git worktree add /tmp/old <revision>
    (cd /tmp/old && PYTHONPATH=src python /path/to/benchmarks/training_fingerprint.py /tmp/old.npy)
    PYTHONPATH=src python benchmarks/training_fingerprint.py /tmp/new.npy
    python -c "import numpy as np; print(np.array_equal(np.load('/tmp/old.npy'), np.load('/tmp/new.npy')))"

The run: b747 under the elevator limits, the rate-informed LSTM (8 units), 3 episodes of 6 s.
It prints the episodes' losses and saves the trained weights, flattened.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

import lstmac as L
from lstmac.config.assembly import build
from lstmac.experiments.setup import controller_config
from lstmac.training import TrainHyperparams
from lstmac.training.trainer import Trainer


def main(out: str) -> None:
    exp = build(controller_config("b747", "ann", "limits"))
    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 6, "-0.5*exp(x1*x2)")], ("alpha", "q"), name="tiny")
    hp = TrainHyperparams.defaults(
        episodes=3,
        ramp_episodes=1,
        duration=6.0,
        hidden_size=8,
        val_every=2,
        val_scales=(0.5,),
        val_random=1,
        checkpoint_every=2,
        offset_samples=50,
        rate_info=True,
    )
    tr = Trainer(
        exp.design,
        exp.components[0],
        (np.array([-0.05, -0.2, -0.08]), np.array([0.07, 0.19, 0.08])),
        unc,
        hp,
        [0],
        actuator=exp.actuator,
    )
    state = tr.train(progress=False)
    np.save(out, np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree.leaves(state.params)]))
    print([r["loss"] for r in state.log])


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "training_fingerprint.npy")
