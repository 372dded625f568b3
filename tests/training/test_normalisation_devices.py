"""The normalisation rollouts over CL-MRAC's SVD stack on two CPU devices return (they used to deadlock:
jaxlib's batched LAPACK kernels wait on the intra-op pool that both devices' kernels block;
docs/training.md), with the numbers of one device."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = """
import json, sys
from lstmac._jax import configure_cpu_devices
devices = configure_cpu_devices(int(sys.argv[1]))
import lstmac as L
from lstmac.controllers.cl_mrac import ConcurrentLearningMRAC
from lstmac.training.normalisation import normalisation_constants
design = L.ClosedLoopDesign.from_plant("b747")
comp = ConcurrentLearningMRAC(design, selection="svd", gamma=3720.0, gamma_c=0.03)
n = normalisation_constants(L.Simulator(design, [comp]), L.get_uncertainty("paper-train"), runs=200, duration=2.0)
print(json.dumps({"devices": devices, "e_min": n.e_min.tolist(), "e_max": n.e_max.tolist()}))
"""


def _run(devices: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "LSTMAC_CPU_DEVICES"}
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(devices)], capture_output=True, text=True, env=env, timeout=300
    )
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_batched_linalg_is_found_in_the_loops_that_call_lapack(b747_design, short_schedule):
    import lstmac as L
    from lstmac.controllers.cl_mrac import ConcurrentLearningMRAC
    from lstmac.core.rollout import batched_linalg

    unc = short_schedule  # the controllers' calls decide, not the schedule (three segments trace fast)
    found = {}
    for name, comp in (
        ("svd", ConcurrentLearningMRAC(b747_design, selection="svd")),
        ("fifo", ConcurrentLearningMRAC(b747_design)),
        ("ann", L.AdaptiveNN(b747_design)),
    ):
        fn, runs = L.Simulator(b747_design, [comp]).rollout_fn([unc, unc], duration=0.1, seeds=[0, 1], record=("e",))
        found[name] = batched_linalg(fn, runs, None)
    assert found == {"svd": True, "fifo": False, "ann": False}


@pytest.mark.slow  # two subprocesses of about 40 s; without the fix the first never returns (timeout)
def test_the_svd_stack_normalisation_returns_on_two_cpu_devices_with_the_numbers_of_one():
    two = _run(2)
    assert two["devices"] == 2
    one = _run(1)
    assert two["e_min"] == one["e_min"] and two["e_max"] == one["e_max"]
