"""Closed-loop training of the compensator (paper Section III-A, docs/method.md section 2).

The package, one module per part:

* :mod:`~lstmac.config.training`: :class:`TrainConfig` (the ``[train]`` table and every default of
  training) and :class:`TrainHyperparams` (its resolved form); pydantic only, so reading a
  config file imports neither the trainer nor the optimiser;
* :mod:`~lstmac.training.normalisation`: the LSTM's input normalisation (eq 33);
* :mod:`~lstmac.training.optimiser`: coupled L2, clipping, Adam and the learning rate;
* :mod:`~lstmac.training.validation`: the validation schedules (never f_test);
* :mod:`~lstmac.training.trainer`: :class:`~lstmac.training.trainer.Trainer`, the jitted episode
  (rollout, BPTT, update) and the validation score;
* :mod:`~lstmac.training.seeds`: the worker pool that trains the seeds concurrently;
* :mod:`~lstmac.training.runs`: :func:`~lstmac.training.runs.run_training`, a training run with its
  output folder, checkpoints and resume (``lstmac train``).

This package's namespace holds only the configuration; the trainer and the run workflow are
imported from their modules (or from :mod:`lstmac`: ``lstmac.Trainer``, ``lstmac.run_training``).
"""

from lstmac.config.training import TrainConfig, TrainHyperparams

__all__ = ["TrainConfig", "TrainHyperparams"]
