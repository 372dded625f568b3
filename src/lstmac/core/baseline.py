"""Integral augmentation, LQR baseline, reference model and Lyapunov matrix.

docs/method.md section 1 (paper eqs 3-7, 16), with the sign convention of docs/method.md:

    x = [x_p; x_e],  x_e' = r - y
    A = [[A_p, 0], [-C_p^T, 0]],  B = [B_p; 0],  B_m = [0; +I],  C = [C_p; 0]
    u_bl = -K x,  K = LQR(A, B, Q_lqr, R_lqr),  A_m = A - B K  (Hurwitz)
    x_m' = A_m x_m + B_m r
    A_m^T P + P A_m = -Q
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from lstmac._errors import DesignError, PlantError
from lstmac.core.plant import MAX_ENTRY, LinearPlant, as_plant, numeric_array

__all__ = ["ClosedLoopDesign", "augment", "lqr_gain", "lyapunov_P"]

# an eigenvalue of A_m closer to the imaginary axis than this times max|A_m| is numerically marginal
_HURWITZ_MARGIN = 1e-12
# the largest relative residual accepted for the Riccati and Lyapunov solutions
_RESIDUAL_TOL = 1e-6


def augment(plant: LinearPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Integral augmentation of docs/method.md section 1.

    Returns:
        ``(A, B, B_m, C)`` with shapes (n, n), (n, m), (n, s), (n, s), n = n_p + s.
    """
    n_p, m, s = plant.n_p, plant.m, plant.s
    A = np.block([[plant.A_p, np.zeros((n_p, s))], [-plant.C_p.T, np.zeros((s, s))]])
    B = np.vstack([plant.B_p, np.zeros((s, m))])
    B_m = np.vstack([np.zeros((n_p, s)), np.eye(s)])
    C = np.vstack([plant.C_p, np.zeros((s, s))])
    return A, B, B_m, C


def _square(name: str, value: Any, size: int) -> np.ndarray:
    arr = numeric_array(name, value, DesignError)
    if arr.size and not np.all(np.isfinite(arr)):
        raise DesignError(f"{name} contains non-finite entries (inf or NaN)")
    if arr.size and np.abs(arr).max() > MAX_ENTRY:
        raise DesignError(
            f"{name} has an entry of magnitude {np.abs(arr).max():.3g}; weights beyond "
            f"{MAX_ENTRY:.0e} overflow the design in float64: rescale them"
        )
    if arr.ndim == 0:
        arr = arr * np.eye(size)
    elif arr.ndim == 1 and arr.shape[0] == size:
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise DesignError(
            f"{name} must be a scalar, a vector of {size}, or a {size}x{size} matrix; got shape {arr.shape}"
        )
    if not np.allclose(arr, arr.T, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise DesignError(f"{name} must be symmetric")
    return arr


def _solve_quietly(solver: Any, *args: Any) -> tuple[np.ndarray, str]:
    """Call a scipy solver with its warnings recorded (not raised, whatever the filters say)."""
    with warnings.catch_warnings(record=True) as caught, np.errstate(all="ignore"):
        warnings.simplefilter("always")
        out = solver(*args)
    notes = "; ".join(dict.fromkeys(str(w.message).split(".")[0] for w in caught))
    return out, (f" (scipy: {notes})" if notes else "")


def _relative_residual(residual: np.ndarray, *terms: np.ndarray) -> float:
    scale = sum(float(np.linalg.norm(t)) for t in terms)
    return float(np.linalg.norm(residual)) / scale if scale > 0 else float(np.linalg.norm(residual))


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Continuous LQR gain ``K = R^-1 B^T X`` with X from the Riccati equation (scipy).

    Raises:
        DesignError: when R is not positive definite, Q not positive semi-definite, or the
            Riccati equation has no (accurate, finite) stabilising solution.
    """
    if np.linalg.eigvalsh(R).min() <= 0:
        raise DesignError("R_lqr must be positive definite")
    if np.linalg.eigvalsh(Q).min() < -1e-12 * max(1.0, np.abs(Q).max()):
        raise DesignError("Q_lqr must be positive semi-definite")
    try:
        X, notes = _solve_quietly(sla.solve_continuous_are, A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError, OverflowError) as exc:
        raise DesignError(f"the LQR Riccati equation has no stabilising solution: {exc}") from None
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(X)):
            raise DesignError(
                "the LQR Riccati equation has no finite solution (the weights or the plant "
                f"are too badly scaled){notes}"
            )
        try:
            K = np.linalg.solve(R, B.T @ X)
        except np.linalg.LinAlgError as exc:
            raise DesignError(f"the LQR gain could not be computed: {exc}") from None
        if not np.all(np.isfinite(K)):
            raise DesignError(f"the LQR gain K is not finite (the weights or the plant are too badly scaled){notes}")
        quad = X @ B @ K
        rel = _relative_residual(A.T @ X + X @ A - quad + Q, A.T @ X, X @ A, quad, Q)
    if not rel < _RESIDUAL_TOL:
        raise DesignError(
            f"the LQR Riccati solution is inaccurate (relative residual {rel:.2g}): the plant "
            f"or the weights are too badly scaled{notes}"
        )
    return K


def lyapunov_P(A_m: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Solve ``A_m^T P + P A_m = -Q`` (scipy) and check that P is positive definite.

    Raises:
        DesignError: when the solution is not finite, inaccurate or not positive definite.
    """
    try:
        P, notes = _solve_quietly(sla.solve_continuous_lyapunov, A_m.T, -Q)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError, OverflowError) as exc:
        raise DesignError(f"the Lyapunov equation A_m^T P + P A_m = -Q could not be solved: {exc}") from None
    with np.errstate(all="ignore"):
        P = 0.5 * (P + P.T)
        if not np.all(np.isfinite(P)):
            raise DesignError(f"the Lyapunov solution P is not finite (A_m is too badly scaled){notes}")
        rel = _relative_residual(A_m.T @ P + P @ A_m + Q, A_m.T @ P, P @ A_m, Q)
    if not rel < _RESIDUAL_TOL:
        raise DesignError(
            f"the Lyapunov solution P is inaccurate (relative residual {rel:.2g}): A_m is too badly scaled{notes}"
        )
    if np.linalg.eigvalsh(P).min() <= 0:
        raise DesignError(f"the Lyapunov solution P is not positive definite{notes}")
    return P


def _zero_test_rank(plant: LinearPlant) -> int:
    """Rank of ``[[A_p, B_p], [C_p^T, 0]]``, each block scaled to unit size (a rank-preserving
    diagonal scaling: the test depends neither on the units nor on the magnitude of entries)."""

    def unit(M: np.ndarray) -> np.ndarray:
        big = np.abs(M).max()
        return M / big if big > 0 else M

    M = np.block([[unit(plant.A_p), unit(plant.B_p)], [unit(plant.C_p).T, np.zeros((plant.s, plant.m))]])
    return int(np.linalg.matrix_rank(M))


@dataclass(frozen=True)
class ClosedLoopDesign:
    """Everything the controllers share: augmented matrices, K, A_m, P.

    Build it with :meth:`from_plant`.

    Attributes:
        plant: the plant.
        A, B, B_m, C: augmented matrices (docs/method.md section 1).
        K: baseline gain (m, n).
        A_m: reference-model matrix ``A - B K``.
        P: Lyapunov matrix, ``A_m^T P + P A_m = -Q``.
        Q: the Lyapunov weight.
        Q_lqr, R_lqr: LQR weights (``None`` when K was given).
    """

    plant: LinearPlant
    A: np.ndarray
    B: np.ndarray
    B_m: np.ndarray
    C: np.ndarray
    K: np.ndarray
    A_m: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    Q_lqr: np.ndarray | None
    R_lqr: np.ndarray | None

    @classmethod
    def from_plant(
        cls,
        plant: Any,
        *,
        Q_lqr: ArrayLike = 1.0,
        R_lqr: ArrayLike = 1.0,
        Q: ArrayLike = 1.0,
        K: ArrayLike | None = None,
    ) -> ClosedLoopDesign:
        """Design the baseline for a plant.

        Arguments:
            plant: a :class:`LinearPlant`, a preset name, or a ``control.StateSpace``.
            Q_lqr: LQR state weight (n x n, or a scalar times I). Default I (paper).
            R_lqr: LQR input weight (m x m, or a scalar times I). Default 1 (paper).
            Q: Lyapunov weight for P. Default I (paper).
            K: optional baseline gain (m x n) to use instead of LQR.

        Raises:
            PlantError: when the augmented plant is not controllable (a zero at s = 0).
            DesignError: when LQR fails, A_m is not Hurwitz, or P is not positive definite.
        """
        plant = as_plant(plant)
        A, B, B_m, C = augment(plant)
        n, m = B.shape
        if _zero_test_rank(plant) < plant.n_p + plant.s:
            raise PlantError(
                "the integral-augmented plant is not controllable: the plant has a transmission "
                "zero at s = 0 (rank [[A_p, B_p], [C_p^T, 0]] < n_p + s), so integral action "
                "cannot track a constant command"
            )
        Q_l = R_l = None
        if K is None:
            Q_l = _square("Q_lqr", Q_lqr, n)
            R_l = _square("R_lqr", R_lqr, m)
            K_arr = lqr_gain(A, B, Q_l, R_l)
        else:
            K_arr = numeric_array("K", K, DesignError)
            if K_arr.ndim == 1:
                K_arr = K_arr.reshape(1, -1)
            if K_arr.shape != (m, n):
                raise DesignError(f"K must have shape ({m}, {n}), got {K_arr.shape}")
            if not np.all(np.isfinite(K_arr)):
                raise DesignError("K contains non-finite entries (inf or NaN)")
            if np.abs(K_arr).max() > MAX_ENTRY:
                raise DesignError(
                    f"K has an entry of magnitude {np.abs(K_arr).max():.3g}; gains beyond "
                    f"{MAX_ENTRY:.0e} overflow the design in float64"
                )
        Q_arr = _square("Q", Q, n)
        with np.errstate(all="ignore"):
            A_m = A - B @ K_arr
        if not np.all(np.isfinite(A_m)):
            raise DesignError("A_m = A - B K is not finite: the gain K is too large for float64")
        try:
            eig = np.linalg.eigvals(A_m)
        except np.linalg.LinAlgError as exc:
            raise DesignError(f"the eigenvalues of A_m = A - B K could not be computed: {exc}") from None
        if not np.all(np.isfinite(eig)) or np.max(eig.real) >= 0:
            raise DesignError(
                "A_m = A - B K is not Hurwitz: eigenvalues "
                + ", ".join(f"{z:.4g}" for z in eig)
                + "; the reference model would be unstable"
            )
        margin = _HURWITZ_MARGIN * np.abs(A_m).max()
        if np.max(eig.real) >= -margin:
            raise DesignError(
                "A_m = A - B K is not Hurwitz in float64: an eigenvalue has real part "
                f"{np.max(eig.real):.3g}, within {_HURWITZ_MARGIN:.0e} x max|A_m| of the imaginary axis "
                "(the plant or the weights are too badly scaled); eigenvalues " + ", ".join(f"{z:.4g}" for z in eig)
            )
        if np.linalg.eigvalsh(Q_arr).min() <= 0:
            raise DesignError("the Lyapunov weight Q must be positive definite")
        P = lyapunov_P(A_m, Q_arr)
        return cls(plant, A, B, B_m, C, K_arr, A_m, P, Q_arr, Q_l, R_l)

    @property
    def n(self) -> int:
        """Dimension of the augmented state."""
        return self.A.shape[0]

    @property
    def eig_A_m(self) -> np.ndarray:
        """Eigenvalues of the reference model."""
        return np.linalg.eigvals(self.A_m)

    def bandwidth_hz(self) -> float:
        """-3 dB bandwidth (Hz) of the reference model from r to y, the largest over channels.

        Used as the default cut-off between 'low' and 'high' frequencies in the
        energy-share metrics.
        """
        w = np.logspace(-3, 3, 4000)
        best = 0.0
        for j in range(self.plant.s):
            Cy = self.C[:, j]
            Bj = self.B_m[:, j]
            g = np.array([abs(Cy @ np.linalg.solve(1j * wk * np.eye(self.n) - self.A_m, Bj)) for wk in w])
            dc = abs(Cy @ np.linalg.solve(-self.A_m, Bj))
            below = np.nonzero(g < dc / np.sqrt(2.0))[0]
            if below.size:
                best = max(best, w[below[0]] / (2 * np.pi))
        return best

    def summary(self) -> dict[str, Any]:
        """A JSON-ready description."""
        return {
            "K": self.K.tolist(),
            "eig_A_m": [[float(z.real), float(z.imag)] for z in self.eig_A_m],
            "P": self.P.tolist(),
            "bandwidth_hz": self.bandwidth_hz(),
        }
