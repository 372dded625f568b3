"""Linear MIMO plants with a matched uncertainty (SPEC section 1, paper eq 1).

    x_p' = A_p x_p + B_p (u + f(x_p, t)),    y = C_p^T x_p

``C_p`` follows the paper's shape convention: it is ``n_p x s`` and the output
is ``C_p^T x_p``.  (python-control's ``C`` is the transpose; see
:meth:`LinearPlant.from_statespace`.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._errors import PlantError

__all__ = [
    "ActuatorLimits",
    "LinearPlant",
    "PLANT_PRESETS",
    "b747",
    "get_plant",
    "matching_gain",
]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class ActuatorLimits:
    """Magnitude and rate limits of the plant's inputs, in SI units.

    Arguments:
        u_min: lower magnitude limit per input (m,).
        u_max: upper magnitude limit per input (m,).
        rate_max: symmetric rate limit per input (m,), units per second.
    """

    u_min: np.ndarray
    u_max: np.ndarray
    rate_max: np.ndarray

    def __post_init__(self) -> None:
        for name in ("u_min", "u_max", "rate_max"):
            value = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
            if value.ndim != 1:
                raise PlantError(f"actuator limit {name} must be a vector, got shape {value.shape}")
            if np.isnan(value).any():
                raise PlantError(f"actuator limit {name} contains NaN")
            object.__setattr__(self, name, value)
        if not (self.u_min.shape == self.u_max.shape == self.rate_max.shape):
            raise PlantError(
                "actuator limits must have one entry per input: "
                f"u_min {self.u_min.shape}, u_max {self.u_max.shape}, rate_max {self.rate_max.shape}"
            )
        if np.any(self.u_min >= self.u_max):
            raise PlantError(f"actuator limits need u_min < u_max, got {self.u_min} and {self.u_max}")
        if np.any(self.rate_max <= 0):
            raise PlantError(f"actuator rate limit must be positive, got {self.rate_max}")


def _matrix(name: str, value: Any, rows: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PlantError(f"{name} is not a numeric matrix: {exc}") from None
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise PlantError(f"{name} must be a 2-D matrix, got an array of shape {arr.shape}")
    if arr.size == 0:
        raise PlantError(f"{name} is empty")
    if rows is not None and arr.shape[0] != rows:
        raise PlantError(f"{name} must have {rows} rows (one per state), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PlantError(f"{name} contains non-finite entries (inf or NaN)")
    return arr


def controllability_rank(A: np.ndarray, B: np.ndarray) -> int:
    """Rank of the controllability matrix [B, AB, ..., A^{n-1} B] (SVD, relative tolerance)."""
    n = A.shape[0]
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A @ blocks[-1])
    ctrb = np.hstack(blocks)
    s = np.linalg.svd(ctrb, compute_uv=False)
    tol = max(ctrb.shape) * np.finfo(float).eps * max(s[0], 1.0) * 1e3
    return int(np.sum(s > tol))


@dataclass(frozen=True)
class LinearPlant:
    """A linear plant ``x_p' = A_p x_p + B_p (u + f)``, ``y = C_p^T x_p``.

    Arguments:
        A_p: state matrix (n_p, n_p).
        B_p: input matrix (n_p, m).
        C_p: output matrix (n_p, s), paper convention (y = C_p^T x_p).
        state_names: one name per state; used in configs, expressions and metrics.
        state_units: SI unit of each state (``"rad"``, ``"rad/s"``, ...).
        input_names, output_names: names of inputs and outputs.
        limits: optional actuator limits, used when saturation is switched on.
        name: a label.

    Raises:
        PlantError: on wrong shapes, non-finite entries, duplicate names, or when
            (A_p, B_p) is not controllable.
    """

    A_p: np.ndarray
    B_p: np.ndarray
    C_p: np.ndarray
    state_names: tuple[str, ...] = ()
    state_units: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    limits: ActuatorLimits | None = None
    name: str = "plant"
    input_units: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        A = _matrix("A_p", self.A_p)
        if A.shape[0] != A.shape[1]:
            raise PlantError(f"A_p must be square, got shape {A.shape}")
        n_p = A.shape[0]
        B = _matrix("B_p", self.B_p, rows=n_p)
        C = _matrix("C_p", self.C_p, rows=n_p)
        m, s = B.shape[1], C.shape[1]
        object.__setattr__(self, "A_p", A)
        object.__setattr__(self, "B_p", B)
        object.__setattr__(self, "C_p", C)

        def names(label: str, given: Sequence[str], count: int, default: str) -> tuple[str, ...]:
            out = tuple(given) if given else tuple(f"{default}{i + 1}" for i in range(count))
            if len(out) != count:
                raise PlantError(f"{label} must have {count} entries, got {len(out)}: {list(out)}")
            for item in out:
                if not isinstance(item, str) or not item.isidentifier():
                    raise PlantError(f"{label} entries must be identifiers, got {item!r}")
            if len(set(out)) != count:
                raise PlantError(f"{label} must be unique, got {list(out)}")
            return out

        object.__setattr__(self, "state_names", names("state_names", self.state_names, n_p, "x"))
        units = tuple(self.state_units) if self.state_units else ("",) * n_p
        if len(units) != n_p:
            raise PlantError(f"state_units must have {n_p} entries, got {len(units)}")
        object.__setattr__(self, "state_units", units)
        object.__setattr__(self, "input_names", names("input_names", self.input_names, m, "u"))
        in_units = tuple(self.input_units) if self.input_units else ("",) * m
        if len(in_units) != m:
            raise PlantError(f"input_units must have {m} entries, got {len(in_units)}")
        object.__setattr__(self, "input_units", in_units)
        object.__setattr__(self, "output_names", names("output_names", self.output_names, s, "y"))
        reserved = {"t", "xi", "pi"}
        clash = reserved.intersection(self.state_names)
        if clash:
            raise PlantError(f"state names {sorted(clash)} are reserved (t, xi, pi)")
        if s > m:
            raise PlantError(
                f"integral action needs at least as many inputs as outputs: m = {m}, s = {s}"
            )
        if self.limits is not None and self.limits.u_min.shape != (m,):
            raise PlantError(
                f"actuator limits have {self.limits.u_min.shape[0]} entries but the plant has {m} inputs"
            )
        rank = controllability_rank(A, B)
        if rank < n_p:
            raise PlantError(
                f"(A_p, B_p) is not controllable: the controllability matrix has rank {rank} < n_p = {n_p}"
            )

    # ------------------------------------------------------------------ sizes
    @property
    def n_p(self) -> int:
        """Number of plant states."""
        return self.A_p.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.B_p.shape[1]

    @property
    def s(self) -> int:
        """Number of outputs (= number of integral states)."""
        return self.C_p.shape[1]

    @property
    def error_names(self) -> tuple[str, ...]:
        """Names of the tracking-error components: the state names, then ``xi`` (``xi1``, ...)."""
        xi = ("xi",) if self.s == 1 else tuple(f"xi{i + 1}" for i in range(self.s))
        return self.state_names + xi

    @property
    def error_units(self) -> tuple[str, ...]:
        """SI unit of each error component (the integral of an output is unit*s)."""
        out_units = []
        for j in range(self.s):
            idx = int(np.argmax(np.abs(self.C_p[:, j])))
            unit = self.state_units[idx]
            out_units.append(unit[:-2] if unit.endswith("/s") else (f"{unit}*s" if unit else ""))
        return self.state_units + tuple(out_units)

    # ------------------------------------------------------------ conversions
    @classmethod
    def from_statespace(cls, sys: Any, **kwargs: Any) -> LinearPlant:
        """Build a plant from a ``control.StateSpace`` (continuous time).

        python-control writes ``y = C x``; lstmac uses ``C_p = C^T``.  A
        feedthrough ``D`` must be zero.
        """
        try:
            A, B, C, D = (np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D))
        except AttributeError:
            raise PlantError(f"expected a control.StateSpace, got {type(sys).__name__}") from None
        dt = getattr(sys, "dt", 0)
        if dt not in (0, None):
            raise PlantError(f"the plant must be continuous-time, got a discrete system with dt = {dt}")
        if D.size and np.any(D != 0):
            raise PlantError("the plant must have no feedthrough (D = 0)")
        for attr, key in (("state_labels", "state_names"), ("input_labels", "input_names"),
                          ("output_labels", "output_names")):
            labels = getattr(sys, attr, None)
            if key not in kwargs and labels and all(str(lb).isidentifier() for lb in labels):
                kwargs[key] = tuple(str(lb) for lb in labels)
        kwargs.setdefault("name", getattr(sys, "name", None) or "plant")
        return cls(A, B, C.T, **kwargs)

    def to_statespace(self) -> Any:
        """The plant as a ``control.StateSpace`` (needs python-control)."""
        import control  # noqa: PLC0415

        return control.ss(self.A_p, self.B_p, self.C_p.T, np.zeros((self.s, self.m)))

    def summary(self) -> dict[str, Any]:
        """A JSON-ready description."""
        out: dict[str, Any] = {
            "name": self.name,
            "A_p": self.A_p.tolist(),
            "B_p": self.B_p.tolist(),
            "C_p": self.C_p.tolist(),
            "state_names": list(self.state_names),
            "state_units": list(self.state_units),
            "input_names": list(self.input_names),
            "output_names": list(self.output_names),
        }
        if self.limits is not None:
            out["limits"] = {
                "u_min": self.limits.u_min.tolist(),
                "u_max": self.limits.u_max.tolist(),
                "rate_max": self.limits.rate_max.tolist(),
            }
        return out


def as_plant(plant: Any) -> LinearPlant:
    """Accept a :class:`LinearPlant`, a preset name, or a ``control.StateSpace``."""
    if isinstance(plant, LinearPlant):
        return plant
    if isinstance(plant, str):
        return get_plant(plant)
    if hasattr(plant, "A") and hasattr(plant, "B") and hasattr(plant, "C"):
        return LinearPlant.from_statespace(plant)
    raise PlantError(f"cannot use {type(plant).__name__} as a plant")


def b747() -> LinearPlant:
    """B-747 short-period pitch dynamics at 274 m/s, 6000 m (paper eq 43, SPEC section 2).

    States: angle of attack ``alpha`` (rad) and pitch rate ``q`` (rad/s); input:
    elevator deflection (rad); output: pitch rate.  Elevator limits +17/-23 deg
    and +-37 deg/s (used only when saturation is switched on).
    """
    return LinearPlant(
        A_p=np.array([[-0.32, 0.86], [-0.93, -0.43]]),
        B_p=np.array([[-0.02], [-1.16]]),
        C_p=np.array([[0.0], [1.0]]),
        state_names=("alpha", "q"),
        state_units=("rad", "rad/s"),
        input_names=("elevator",),
        input_units=("rad",),
        output_names=("q",),
        limits=ActuatorLimits(
            u_min=np.array([-23.0 * DEG]),
            u_max=np.array([17.0 * DEG]),
            rate_max=np.array([37.0 * DEG]),
        ),
        name="b747",
    )


PLANT_PRESETS = {"b747": b747}


def get_plant(name: str) -> LinearPlant:
    """Return a preset plant by name."""
    try:
        return PLANT_PRESETS[name]()
    except KeyError:
        raise PlantError(f"unknown plant preset {name!r}; available: {sorted(PLANT_PRESETS)}") from None


def matching_gain(plant: LinearPlant, A_u: Any, *, tol: float = 1e-9) -> np.ndarray:
    """Matching gain K_u of the paper's Remark 1: ``A_p = A_u - B_p K_u``.

    A plant whose true state matrix ``A_u`` is unknown can be controlled with the
    known design model ``A_p`` when ``A_u - A_p`` lies in the range of ``B_p``;
    the difference is then folded into the matched uncertainty,
    ``f(x_p) = K_u x_p + f_u(x_p)``.

    Returns:
        K_u with shape (m, n_p).

    Raises:
        PlantError: when ``A_u - A_p`` is not matched (not of the form B_p K_u).
    """
    A_u = _matrix("A_u", A_u, rows=plant.n_p)
    if A_u.shape != plant.A_p.shape:
        raise PlantError(f"A_u must have shape {plant.A_p.shape}, got {A_u.shape}")
    delta = A_u - plant.A_p
    K_u, *_ = np.linalg.lstsq(plant.B_p, delta, rcond=None)
    residual = np.linalg.norm(plant.B_p @ K_u - delta)
    if residual > tol * max(1.0, np.linalg.norm(delta)):
        raise PlantError(
            "A_u - A_p is not matched: no K_u satisfies A_p = A_u - B_p K_u "
            f"(least-squares residual {residual:.3g}); Remark 1 does not apply"
        )
    return K_u
