"""Shared fixtures.  Simulations here are short: the real numbers live in benchmarks/ and reproduce."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import jax
import matplotlib
import numpy as np
import pytest

import lstmac as L
from lstmac._jax import configure_cpu_devices

# The tests compile far more than they run (short horizons, many small loops), so XLA's
# backend runs at optimisation level 0: it halves the compile time (measured: test_loop's
# rollout_fn test 33 -> 23 s, the float32 training test 27 -> 14 s).  The command-line
# processes the tests start inherit it.  The numbers of a run are checked at the default
# level by benchmarks/ and `lstmac reproduce`, whose outputs the docs quote.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

# what the command line does for its process: file-only figures, one XLA CPU device per core
matplotlib.use("Agg")
configure_cpu_devices()

# One persistent XLA compilation cache for the test run, shared by the xdist workers and the
# command-line processes the tests start (they inherit the variable): the crash-safety and
# resume tests run the same training or benchmark in several processes, and each would compile
# it again.  A cached executable is the compiled program itself, so no number changes.
_CACHE = Path(tempfile.gettempdir()) / f"lstmac-test-jax-cache-{os.environ.get('PYTEST_XDIST_TESTRUNUID', os.getpid())}"
os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_CACHE)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))


def pytest_sessionfinish(session, exitstatus):
    if not hasattr(session.config, "workerinput"):  # the controller, once every worker is done
        shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def b747_design() -> L.ClosedLoopDesign:
    return L.ClosedLoopDesign.from_plant("b747")


@pytest.fixture(scope="session")
def short_schedule() -> L.Uncertainty:
    """A 3-segment schedule (cheap to compile) with a switch at 2 s and 4 s."""
    return L.Uncertainty.from_expressions(
        [(0, 2, "0"), (2, 4, "-0.5*exp(x1*x2)"), (4, 8, "0.5*x2 + 2*x1*x2")], ("alpha", "q"), name="short"
    )


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(1e-300, np.max(np.abs(b))))
