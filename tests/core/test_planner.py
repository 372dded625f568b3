"""A planner plans each run before it, and its player sends the plan through the loop."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest

import lstmac as L
from lstmac.core.component import LoopModel
from lstmac.core.signals import Role


class _Offsets(L.Component):
    """Adds row ``step`` of its discrete state (one offset per step) to the command."""

    kind: ClassVar[str] = "offsets"
    sees_truth: ClassVar[bool] = True

    def signal_roles(self) -> dict[str, Role]:
        return {"u_offset": Role.CONTROL}

    def evaluate(self, cont: Any, disc: Any, ctx: L.Context) -> tuple[dict, None]:
        return {"u_offset": disc[ctx.step]}, None


class _Ramp(L.Planner):
    """Plans an offset that grows by the run's number of steps' worth of ``slope``: it reads the loop."""

    kind: ClassVar[str] = "ramp"

    def __init__(self, slope: float) -> None:
        self.slope = slope
        self.models: list[LoopModel] = []

    def player(self) -> L.Component:
        return _Offsets()

    def plan(self, model: LoopModel, uncertainty: Any, *, duration: float, key: Any, x_p0: Any, u0: Any):
        self.models.append(model)
        n = int(round(duration / model.dt))
        return self.slope * np.arange(n + 1, dtype=float)[:, None] * model.dt, {"steps": n}


def test_a_planner_plans_every_run_in_the_loop_and_its_player_sends_the_plan(b747_design, short_schedule):
    planner = _Ramp(0.01)
    sim = L.Simulator(b747_design, [planner], dt=0.01)
    assert isinstance(sim.components[0], _Offsets) and not isinstance(planner, L.Component)
    unc = short_schedule
    traj, _ = sim.rollout([unc, unc], duration=0.5, seeds=[0, 1], record=("u_offset", "u_cmd", "u_bl"))
    assert [r["run"] for r in sim.plan_reports] == [0, 1] and sim.plan_reports[0]["steps"] == 50
    assert planner.models[0].dt == sim.dt and planner.models[0].design is b747_design
    expected = 0.01 * np.arange(51) * 0.01
    np.testing.assert_allclose(traj["u_offset"][1, :, 0], expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(traj["u_cmd"], traj["u_bl"] + traj["u_offset"], rtol=0, atol=1e-15)


def test_the_component_interface_holds_no_planning_hooks():
    for hook in ("plan", "needs_plan", "streams", "reads_truth"):
        assert not hasattr(L.Component, hook), hook


def test_a_simulator_refuses_what_is_neither_a_component_nor_a_planner(b747_design):
    with pytest.raises(L.ConfigError, match="Components"):
        L.Simulator(b747_design, [object()])
