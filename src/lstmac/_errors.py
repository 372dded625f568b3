"""Exception hierarchy of lstmac.

Every error that a user can provoke with bad input is a subclass of
:class:`LstmacError`, so that the CLI can report it in one line and exit with
status 2 instead of printing a traceback.
"""

from __future__ import annotations


class LstmacError(Exception):
    """Base class of every error lstmac raises on bad input or a failed run."""


class PlantError(LstmacError, ValueError):
    """A plant is malformed: wrong shapes, non-finite entries, uncontrollable."""


class DesignError(LstmacError, ValueError):
    """The baseline design failed: LQR, a non-Hurwitz A_m, an indefinite P."""


class ExpressionError(LstmacError, ValueError):
    """An uncertainty or reference expression string could not be parsed."""


class ConfigError(LstmacError, ValueError):
    """A configuration file or value is malformed."""


class SimulationDiverged(LstmacError, FloatingPointError):
    """The closed loop produced a non-finite state.

    Attributes:
        time: simulation time (s) of the first step whose result was not finite.
        step: index of that step.
        segment: index of the active uncertainty segment.
        segment_label: the segment's expression or label.
        run: index of the run in a batch (``None`` for a single run).
    """

    def __init__(
        self,
        message: str,
        *,
        time: float,
        step: int,
        segment: int,
        segment_label: str,
        run: int | None = None,
    ) -> None:
        super().__init__(message)
        self.time = time
        self.step = step
        self.segment = segment
        self.segment_label = segment_label
        self.run = run


class CheckpointError(LstmacError, OSError):
    """A model folder or checkpoint is missing, corrupt, truncated or mismatched."""


class RunFolderError(LstmacError, OSError):
    """An output folder is locked by another process, holds another run, or cannot be written."""
