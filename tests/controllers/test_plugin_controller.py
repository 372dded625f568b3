"""Adding a controller is one file, one registry line and its tests: this file is all three.

It defines a small controller (a pitch-rate damper, ``u_damp = -gain * q``), registers it,
and runs it through a TOML config, ``lstmac simulate`` and the metrics, touching no other file.
"""

from __future__ import annotations

import json
from typing import ClassVar

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, Field

import lstmac as L
from lstmac.cli import main


class DamperSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    gain: float = Field(0.5, ge=0, description="rate feedback gain")


class PitchDamper(L.Component):
    """``u_damp = -gain * x_p[1]`` (CONTROL)."""

    kind: ClassVar[str] = "test-damper"
    Config: ClassVar[type[BaseModel]] = DamperSettings
    gain: float

    @classmethod
    def from_config(cls, config: DamperSettings, build) -> PitchDamper:
        return cls(gain=config.gain)

    def signal_roles(self):
        return {"u_damp": L.Role.CONTROL}

    def evaluate(self, cont, disc, ctx):
        return {"u_damp": -self.gain * ctx.x_p[1:2]}, None


L.register(PitchDamper)  # the registry line


# two segments of f (a schedule compiles per segment; the plug-in's wiring is what this reads)
SCHEDULE = (
    '\n[[uncertainty.segments]]\nstart = 0.0\nend = 2.0\nexpr = "0"\n'
    '\n[[uncertainty.segments]]\nstart = 2.0\nend = 6.0\nexpr = "-0.1*exp(x1*x2)"\n'
)


def exp_uncertainty(path):
    import tomllib

    return tomllib.loads(path.read_text())["uncertainty"]


def test_plugin_runs_from_toml_through_simulate_and_metrics(tmp_path, capsys):
    cfg = tmp_path / "damper.toml"
    cfg.write_text(
        '[controller]\nkind = "ann+test-damper"\n\n[controller.test-damper]\ngain = 0.8\n\n'
        "[simulation]\nduration = 6.0\n" + SCHEDULE
    )
    assert main(["simulate", "--config", str(cfg), "--no-figures", "--out", str(tmp_path / "run")]) == 0
    met = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert met["rms_u_damp"] > 0 and "rms_u_damp_deg" in met  # its part is a metric by role
    header = (tmp_path / "run" / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert "u_damp_elevator" in header
    # the part really reaches the plant: u_cmd is the sum of all CONTROL parts
    exp = L.build(L.load_config(cfg))
    res = exp.simulator.run(exp.uncertainty, duration=6.0)
    total = res["u_bl"] + res["u_ad"] + res["v"] + res["u_damp"]
    assert np.allclose(res["u_cmd"], total, rtol=0, atol=1e-15)
    alone = L.build(L.load_config(None, {"simulation": {"duration": 6.0}, "uncertainty": exp_uncertainty(cfg)}))
    other = alone.simulator.run(alone.uncertainty, duration=6.0)
    assert np.max(np.abs(other["e"] - res["e"])) > 1e-4
    # a bad setting of the plug-in is named
    bad = tmp_path / "bad.toml"
    bad.write_text('[controller]\nkind = "test-damper"\n\n[controller.test-damper]\ngian = 1.0\n')
    assert main(["simulate", "--config", str(bad), "--out", str(tmp_path / "bad")]) == 2
    assert "test-damper" in capsys.readouterr().err


def test_unknown_kind_is_refused_with_the_registered_ones(capsys):
    assert "test-damper" in L.controller_kinds()
    # argparse refuses it before anything runs, in one line
    assert main(["simulate", "--controller", "ann+nope", "--out", "/tmp/never"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "nope" in err and "oracle" in err


@pytest.mark.parametrize("spec", ["ann+mpc", "mpc+lstm", "ann+clairvoyant", "oracle+l1", "cl-mrac+oracle-measured"])
def test_a_bound_composed_with_a_controller_is_refused_with_the_reason(spec, capsys):
    with pytest.raises(L.ConfigError, match="runs alone"):
        L.controllers.parse_kind(spec)
    assert main(["simulate", "--controller", spec, "--out", "/tmp/never"]) == 2
    err = capsys.readouterr().err
    assert "knows the true f" in err and len(err.strip().splitlines()) == 1
    assert L.controllers.parse_kind(spec.split("+")[-1])  # alone it runs
