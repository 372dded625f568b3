"""Linear MIMO plants with a matched uncertainty (docs/method.md section 1, paper eq 1).

    x_p' = A_p x_p + B_p (u + f(x_p, t)),    y = C_p^T x_p

``C_p`` follows the paper's shape convention: it is ``n_p x s`` and the output
is ``C_p^T x_p``.  (python-control's ``C`` is the transpose; see
:meth:`LinearPlant.from_statespace`.)
"""

from __future__ import annotations

import keyword
import math
import re
import unicodedata
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lstmac._errors import PlantError
from lstmac.core.expressions import CONSTANTS, FUNCTIONS

if TYPE_CHECKING:
    import control

__all__ = [
    "ActuatorLimits",
    "LinearPlant",
    "PLANT_PRESETS",
    "b747",
    "get_plant",
    "wing_rock",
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
            value = np.atleast_1d(numeric_array(f"actuator limit {name}", getattr(self, name)))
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


#: the largest entry magnitude accepted in a plant matrix: beyond it the design's products
#: (Riccati, Lyapunov, the controllability matrix) leave the range of float64.
MAX_ENTRY = 1e100


def numeric_array(name: str, value: Any, error: type[Exception] = PlantError) -> np.ndarray:
    """``value`` as a float array, refusing text, booleans, complex numbers, None and ragged lists."""
    if value is None:
        raise error(f"{name} must be numeric, got None")
    if isinstance(value, (str, bytes)):
        raise error(f"{name} must be numeric, got the text {value!r:.40}")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} is not a numeric matrix (ragged rows?): {exc}") from None
    kind = raw.dtype.kind
    if kind in "iuf":
        return raw.astype(float)
    if kind == "b":
        raise error(f"{name} must be numeric, got booleans")
    if kind == "c":
        raise error(f"{name} has complex entries; only real numbers are allowed")
    if kind in "USa":
        raise error(f"{name} must be numeric, got text entries")
    if kind == "O":
        flat = raw.ravel()
        for item in flat:
            if isinstance(item, (bool, np.bool_, str, bytes, complex, np.complexfloating)) or item is None:
                raise error(f"{name} has a non-numeric entry {item!r:.40}")
        try:
            return np.array([float(item) for item in flat], dtype=float).reshape(raw.shape)
        except (TypeError, ValueError, OverflowError) as exc:
            raise error(f"{name} is not a numeric matrix: {exc}") from None
    raise error(f"{name} is not a numeric matrix (dtype {raw.dtype})")


def _matrix(name: str, value: Any, rows: int | None = None) -> np.ndarray:
    arr = numeric_array(name, value)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise PlantError(f"{name} must be a 2-D matrix, got an array of shape {arr.shape}")
    if arr.size == 0:
        raise PlantError(f"{name} is empty")
    if rows is not None and arr.shape[0] != rows:
        raise PlantError(f"{name} must have {rows} rows (one per state), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        i, j = np.argwhere(~np.isfinite(arr))[0]
        raise PlantError(f"{name} contains non-finite entries (inf or NaN): {name}[{i}, {j}] = {arr[i, j]}")
    big = np.abs(arr).max()
    if big > MAX_ENTRY:
        i, j = np.unravel_index(int(np.argmax(np.abs(arr))), arr.shape)
        raise PlantError(
            f"{name} has an entry of magnitude {big:.3g} ({name}[{i}, {j}]); entries beyond {MAX_ENTRY:.0e} "
            "overflow the design in float64: rescale the plant's units"
        )
    return arr


def _unit_scale(M: np.ndarray) -> np.ndarray:
    """``M`` divided by its largest entry magnitude (rank tests that do not depend on units)."""
    big = np.abs(M).max() if M.size else 0.0
    return M / big if big > 0 else M


def scaled_rank(M: np.ndarray) -> int:
    """Numerical rank of ``M`` with a tolerance relative to its own size (not to 1)."""
    M = _unit_scale(np.asarray(M, dtype=float))
    if not M.size or not np.any(M):
        return 0
    return int(np.linalg.matrix_rank(M))


def controllability_rank(A: np.ndarray, B: np.ndarray) -> int:
    """Rank of the controllability matrix [B, AB, ..., A^{n-1} B] (SVD, relative tolerance).

    A and B are scaled to unit size first, and each block A^k B is normalised, so that the
    test depends neither on the units nor on the magnitude of the entries (no overflow).
    """
    n = A.shape[0]
    a, b = _unit_scale(A), _unit_scale(B)
    if not np.any(b):
        return 0
    blocks = [b]
    for _ in range(n - 1):
        nxt = a @ blocks[-1]
        size = np.abs(nxt).max()
        if size == 0:
            break
        blocks.append(nxt / size)
    ctrb = np.hstack(blocks)
    s = np.linalg.svd(ctrb, compute_uv=False)
    tol = max(ctrb.shape) * np.finfo(float).eps * s[0] * 1e3
    return int(np.sum(s > tol))


def _check_names(label: str, given: Any, count: int, default: str) -> tuple[str, ...]:
    if isinstance(given, str):
        raise PlantError(f"{label} must be a list of {count} names, got the string {given!r}")
    try:
        out = tuple(given) if given is not None and len(given) else tuple(f"{default}{i + 1}" for i in range(count))
    except TypeError:
        raise PlantError(f"{label} must be a list of {count} names, got {type(given).__name__}") from None
    if len(out) != count:
        raise PlantError(f"{label} must have {count} entries, got {len(out)}: {list(out)}")
    for item in out:
        if not isinstance(item, str) or not item.isidentifier():
            raise PlantError(f"{label} entries must be identifiers, got {item!r}")
        if keyword.iskeyword(item):
            raise PlantError(f"{label} entry {item!r} is a Python keyword; expressions cannot use it as a name")
        if unicodedata.normalize("NFKC", item) != item:
            raise PlantError(
                f"{label} entry {item!r} is not in Unicode normal form NFKC "
                f"(expressions would read it as {unicodedata.normalize('NFKC', item)!r})"
            )
    if len(set(out)) != count:
        dup = sorted({x for x in out if out.count(x) > 1})
        raise PlantError(f"{label} must be unique, got {list(out)} ({', '.join(dup)} repeated)")
    return out


def _check_units(label: str, given: Any, count: int) -> tuple[str, ...]:
    if isinstance(given, str):
        raise PlantError(f"{label} must be a list of {count} unit strings, got the string {given!r}")
    try:
        units = tuple(given) if given is not None and len(given) else ("",) * count
    except TypeError:
        raise PlantError(f"{label} must be a list of {count} unit strings, got {type(given).__name__}") from None
    if len(units) != count:
        raise PlantError(f"{label} must have {count} entries, got {len(units)}")
    for unit in units:
        if not isinstance(unit, str):
            raise PlantError(f"{label} entries must be strings such as 'rad' or 'rad/s', got {unit!r}")
    return units


def _check_state_names(names: tuple[str, ...]) -> None:
    """State names may not clash with the other names an uncertainty expression knows."""
    reserved = {"t", "xi", "pi"}
    clash = reserved.intersection(names)
    if clash:
        raise PlantError(f"state names {sorted(clash)} are reserved (t, xi, pi)")
    for i, name in enumerate(names):
        if name in FUNCTIONS or name in CONSTANTS:
            raise PlantError(f"state name {name!r} is reserved: it is an expression function or constant")
        alias = re.fullmatch(r"x([0-9]+)", name)
        if alias and name != f"x{i + 1}":
            raise PlantError(
                f"state name {name!r} (state {i + 1}) clashes with the expression alias {name} "
                f"(x1..x{len(names)} name the states by position); rename it"
            )
        if re.fullmatch(r"xi[0-9]*", name):
            raise PlantError(f"state name {name!r} is reserved: xi, xi1.. name the integral states")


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
        if not isinstance(self.name, str):
            raise PlantError(f"the plant name must be a string, got {type(self.name).__name__}")
        object.__setattr__(self, "state_names", _check_names("state_names", self.state_names, n_p, "x"))
        object.__setattr__(self, "state_units", _check_units("state_units", self.state_units, n_p))
        object.__setattr__(self, "input_names", _check_names("input_names", self.input_names, m, "u"))
        object.__setattr__(self, "input_units", _check_units("input_units", self.input_units, m))
        object.__setattr__(self, "output_names", _check_names("output_names", self.output_names, s, "y"))
        _check_state_names(self.state_names)
        if s > m:
            raise PlantError(f"integral action needs at least as many inputs as outputs: m = {m}, s = {s}")
        if self.limits is not None and not isinstance(self.limits, ActuatorLimits):
            raise PlantError(f"limits must be an ActuatorLimits or None, got {type(self.limits).__name__}")
        if self.limits is not None and self.limits.u_min.shape != (m,):
            raise PlantError(f"actuator limits have {self.limits.u_min.shape[0]} entries but the plant has {m} inputs")
        rank = controllability_rank(A, B)
        if rank < n_p:
            raise PlantError(
                f"(A_p, B_p) is not controllable: the controllability matrix has rank {rank} < n_p = {n_p}"
            )
        rank_B = scaled_rank(B)
        if rank_B < s:
            raise PlantError(
                f"B_p has rank {rank_B} < s = {s}: integral action on {s} outputs needs {s} independent inputs"
            )
        rank_C = scaled_rank(C)
        if rank_C < s:
            raise PlantError(
                f"C_p has rank {rank_C} < s = {s}: the outputs are not independent "
                "(a zero or repeated column), so they cannot all track a command"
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
        for attr, key in (
            ("state_labels", "state_names"),
            ("input_labels", "input_names"),
            ("output_labels", "output_names"),
        ):
            labels = getattr(sys, attr, None)
            if key not in kwargs and labels and all(str(lb).isidentifier() for lb in labels):
                kwargs[key] = tuple(str(lb) for lb in labels)
        kwargs.setdefault("name", getattr(sys, "name", None) or "plant")
        return cls(A, B, C.T, **kwargs)

    def to_statespace(self) -> control.StateSpace:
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
    """B-747 short-period pitch dynamics at 274 m/s, 6000 m (paper eq 43, docs/method.md section 2).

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


#: Control effectiveness L_delta of the wing-rock benchmark (roll acceleration per unit aileron).
#: L_delta = 3 is the value of the commonly quoted form of the model; of the sources checked
#: (docs/wing_rock.md) only one public implementation states it (a Python ``WingRock`` class,
#: ``self.L = 3  # control effective``); Chowdhary's, Kingravi's and Joshi's own codes use
#: L_delta = 1 (the control enters through an approximate inversion).  Not confirmed from a paper.
WING_ROCK_L_DELTA = 3.0

#: The nominal wing-rock coefficients W* = [W0, W1, W2, W3, W4, W5] of
#: Delta(x) = W0 + W1 phi + W2 p + W3 |phi| p + W4 |p| p + W5 phi^3 (roll acceleration, rad/s^2),
#: as in the MATLAB codes of Chowdhary, Kingravi et al. (wing-rock simulations of concurrent
#: learning, BKR-CL and GP-MRAC).  The original model is attributed to Monahemi and Krstic
#: (1996); that paper was not available to check (docs/wing_rock.md).
WING_ROCK_W = (0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214)


def wing_rock() -> LinearPlant:
    """Wing-rock roll dynamics of a slender delta wing (docs/wing_rock.md).

    The benchmark of the concurrent-learning and GP-MRAC literature (Chowdhary and Johnson;
    Kingravi, Chowdhary et al.; Joshi and Chowdhary's DMRAC)::

        phi' = p,    p' = L_delta delta + Delta(phi, p)

    written in the project's form ``x_p' = A_p x_p + B_p (u + f)`` with
    ``A_p = [[0, 1], [0, 0]]`` (a double integrator), ``B_p = [0, L_delta]^T``,
    ``L_delta = 3``, and the matched uncertainty in input units ``f = Delta / L_delta``
    (the ``wing-rock-*`` uncertainty presets).  States: roll angle ``phi`` (rad) and roll
    rate ``p`` (rad/s); input: aileron (rad); output: the roll angle.

    The standard model has no actuator limits.  The limits used with saturation on (and in
    the ``limits`` and ``real`` settings) are lstmac's choice for a normalised aileron
    (docs/wing_rock.md): |aileron| <= 0.8 and |aileron rate| <= 4 /s.  The largest trim of the
    wing-rock schedules is 0.61 (2 W* at |phi| = 0.5 rad), so the magnitude limit leaves about
    30 % for manoeuvring; the baseline's answer to a 1 rad command transition (3.2 /s) passes
    the rate limit.  Both bind after sudden changes: the ANN loop commands up to 0.86 after the
    command transitions inside the strongest segments and 4.1 /s after the uncertainty switch
    at 43 s of wing-rock-test.  Tighter limits (0.75 and 3 /s) still leave the
    ANN loop finite in the ``limits`` setting but not with the ``real`` setting's lag and delay.
    """
    return LinearPlant(
        A_p=np.array([[0.0, 1.0], [0.0, 0.0]]),
        B_p=np.array([[0.0], [WING_ROCK_L_DELTA]]),
        C_p=np.array([[1.0], [0.0]]),
        state_names=("phi", "p"),
        state_units=("rad", "rad/s"),
        input_names=("aileron",),
        input_units=("rad",),
        output_names=("phi",),
        limits=ActuatorLimits(
            u_min=np.array([-0.8]),
            u_max=np.array([0.8]),
            rate_max=np.array([4.0]),
        ),
        name="wing-rock",
    )


PLANT_PRESETS = {"b747": b747, "wing-rock": wing_rock}


def get_plant(name: str) -> LinearPlant:
    """Return a preset plant by name."""
    if not isinstance(name, str):
        raise PlantError(f"a plant preset name must be a string, got {type(name).__name__}")
    try:
        return PLANT_PRESETS[name]()
    except KeyError:
        raise PlantError(f"unknown plant preset {name!r}; available: {sorted(PLANT_PRESETS)}") from None


def matching_gain(plant: LinearPlant, A_u: ArrayLike, *, tol: float = 1e-9) -> np.ndarray:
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
    try:
        K_u, *_ = np.linalg.lstsq(plant.B_p, delta, rcond=None)
    except np.linalg.LinAlgError as exc:
        raise PlantError(f"the matching gain K_u could not be computed: {exc}") from None
    residual = np.linalg.norm(plant.B_p @ K_u - delta)
    if residual > tol * max(1.0, np.linalg.norm(delta)):
        raise PlantError(
            "A_u - A_p is not matched: no K_u satisfies A_p = A_u - B_p K_u "
            f"(least-squares residual {residual:.3g}); Remark 1 does not apply"
        )
    return K_u
