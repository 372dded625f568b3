"""Fixed-step solvers, passed to the simulator as ``solver=RK4()`` or ``solver=Euler()``.

The closed loop is a hybrid system (sampled LSTM, per-step rate-limiter
decisions, per-step divergence checks), so the solver is a small strategy
object that advances one step given the first stage, rather than a whole ODE
solve: the simulator computes stage 1 itself (it records every signal there).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx

from lstmac._jax import jax

__all__ = ["Solver", "RK4", "Euler", "SOLVERS"]

PyTree = Any


def _axpy(y: PyTree, k: PyTree, h: float) -> PyTree:
    return jax.tree.map(lambda a, b: a + h * b, y, k)


class Solver(eqx.Module):
    """Interface: ``advance(f, y, k1, dt)`` with ``f(y, c)`` the derivative at ``t + c dt``."""

    name: ClassVar[str] = ""
    order: ClassVar[int] = 0

    def advance(self, f: Callable[[PyTree, float], PyTree], y: PyTree, k1: PyTree, dt: float) -> PyTree:
        raise NotImplementedError


class RK4(Solver):
    """Classical 4th-order Runge-Kutta (the default)."""

    name: ClassVar[str] = "rk4"
    order: ClassVar[int] = 4

    def advance(self, f: Callable[[PyTree, float], PyTree], y: PyTree, k1: PyTree, dt: float) -> PyTree:
        k2 = f(_axpy(y, k1, 0.5 * dt), 0.5)
        k3 = f(_axpy(y, k2, 0.5 * dt), 0.5)
        k4 = f(_axpy(y, k3, dt), 1.0)
        return jax.tree.map(
            lambda a, b1, b2, b3, b4: a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4), y, k1, k2, k3, k4
        )


class Euler(Solver):
    """Explicit Euler (first order)."""

    name: ClassVar[str] = "euler"
    order: ClassVar[int] = 1

    def advance(self, f: Callable[[PyTree, float], PyTree], y: PyTree, k1: PyTree, dt: float) -> PyTree:
        return _axpy(y, k1, dt)


SOLVERS: dict[str, type[Solver]] = {"rk4": RK4, "euler": Euler}
