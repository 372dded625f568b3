import json

import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.config import build, dump_config, experiment_defaults, load_config, read_config_file


def test_experiment_defaults_validate_and_match_the_paper():
    cfg = load_config(base=experiment_defaults("simulate"))
    exp = build(cfg)
    assert exp.plant.name == "b747" and exp.uncertainty.name == "paper-test" and exp.duration == 110.0
    ann = exp.components[0]
    assert ann.n_hidden == 4 and float(ann.F) == 10.0 and float(ann.kappa) == 0.0 and not ann.robust.active


def test_malformed_toml(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\npreset = 'b747'\n")
    with pytest.raises(L.ConfigError, match="malformed config file"):
        read_config_file(bad)


def test_unknown_key_and_wrong_type_are_named(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[controller.ann]\nn_hiden = 4\n[simulation]\ndt = 'fast'\n")
    with pytest.raises(L.ConfigError) as info:
        load_config(f)
    text = str(info.value)
    assert "controller.ann.n_hiden: unknown key" in text and "simulation.dt" in text


def test_segments_config_and_bad_expression(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(
        '[uncertainty]\nsegments = [{start = 0, end = 1, expr = "0"}, {start = 1, end = 3, expr = "0.1*alpha*q + sin(t)"}]\n'
    )
    exp = build(load_config(f))
    assert exp.uncertainty.name == "custom" and exp.duration == 3.0
    f.write_text('[uncertainty]\nsegments = [{start = 0, end = 1, expr = "0.1*alpha*"}]\n')
    with pytest.raises(L.ExpressionError, match=r"uncertainty segment 0 \[0.0, 1.0\): invalid syntax"):
        build(load_config(f))
    f.write_text('[uncertainty]\nsegments = [{start = 0, end = 1, expr = "0"}, {start = 2, end = 3, expr = "0"}]\n')
    with pytest.raises(L.ConfigError, match="not contiguous"):
        build(load_config(f))


def test_custom_plant_and_matrix_config(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(
        "[plant]\nA_p = [[0.0, 1.0], [-2.0, -0.5]]\nB_p = [[0.0], [1.0]]\nC_p = [[1.0], [0.0]]\n"
        'state_names = ["pos", "vel"]\nstate_units = ["m", "m/s"]\n'
        '[uncertainty]\nsegments = [{start = 0, end = 5, expr = "0.3*sin(pos)*vel"}]\n'
        '[reference]\nkind = "doublet"\namplitude = 0.5\n'
    )
    exp = build(load_config(f))
    assert exp.plant.state_names == ("pos", "vel") and exp.plant.error_names == ("pos", "vel", "xi")
    res = exp.run()
    assert np.all(np.isfinite(res["e"])) and res["r"].max() == pytest.approx(0.5)
    f.write_text("[plant]\nA_p = [[0.0, 1.0], [-2.0, -0.5]]\nB_p = [[1.0], [0.0], [1.0]]\nC_p = [[1.0], [0.0]]\n")
    with pytest.raises(L.PlantError, match="B_p must have 2 rows"):
        build(load_config(f))


def test_dump_and_reload_roundtrip(tmp_path):
    cfg = load_config(overrides={"uncertainty": {"scale": 0.1}, "seed": 7}, base=experiment_defaults("simulate"))
    dump_config(cfg, tmp_path / "config.toml")
    again = load_config(tmp_path / "config.toml")
    assert again == cfg


def test_cli_simulate_writes_contract_files(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "simulate",
            "--uncertainty",
            "paper-train",
            "--scale",
            "0.2",
            "--duration",
            "12",
            "--seed",
            "3",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    met = json.loads((out / "metrics.json").read_text())
    for name in ("alpha", "q", "xi"):
        assert met[f"rms_e_{name}"] > 0 and met[f"peak_e_{name}"] >= met[f"rms_e_{name}"]
    assert [sw["t"] for sw in met["switches"]] == [5.0, 10.0]
    assert "energy_share" in met and "frac_rate_sat" in met and "total_variation_u" in met
    assert {"tracking.png", "errors.png", "controls.png", "trajectory.csv", "config.toml", "run.json"} <= {
        p.name for p in out.iterdir()
    }
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "x_alpha", "x_q", "x_xi"] and {
        "u_ad_elevator",
        "v_elevator",
        "f_hat_ann_elevator",
    } <= set(header)
    assert "u_lstm_elevator" not in header  # the ANN-only loop has no compensator signal
    run = json.loads((out / "run.json").read_text())
    assert run["seed"] == 3 and run["lstmac_version"] == L.__version__ and "git_revision" in run
    # the saved config reproduces the run
    code = main(["simulate", "--config", str(out / "config.toml"), "--no-figures", "--out", str(tmp_path / "again")])
    assert code == 0
    again = json.loads((tmp_path / "again" / "metrics.json").read_text())
    assert again["rms_e_q"] == met["rms_e_q"]


def test_cli_flags_override_file(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("seed = 1\n[uncertainty]\nscale = 5.0\n[simulation]\nduration = 4.0\n")
    assert (
        main(
            [
                "simulate",
                "--config",
                str(f),
                "--scale",
                "0.0",
                "--controller",
                "baseline",
                "--no-figures",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 0
    )
    cfg = load_config(tmp_path / "o" / "config.toml")
    assert cfg.uncertainty.scale == 0.0 and cfg.seed == 1 and cfg.controller.kind == "baseline"


def test_cli_errors_are_one_line_with_status_2(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text("[plant]\npreset = 'f16'\n")
    assert main(["simulate", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "error: unknown plant preset 'f16'" in err and "Traceback" not in err
    assert main(["simulate", "--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "cannot read config file" in capsys.readouterr().err


def test_cli_reports_divergence(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(
        '[uncertainty]\nsegments = [{start = 0, end = 2, expr = "0"}, {start = 2, end = 4, expr = "sqrt(x1 - 1)"}]\n'
    )
    assert main(["simulate", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "diverged" in err and "t = 2.0000 s" in err and "segment 1 [2, 4)" in err


def test_train_method_flag_is_the_training_method_not_the_solver():
    """`lstmac train --method` is the training method; the solver is `lstmac simulate --solver`."""
    from lstmac.cli import build_parser
    from lstmac.commands import overrides_from_args, train_overrides
    from lstmac.config import load_config

    args = build_parser().parse_args(["train", "--method", "paper", "--plant", "wing-rock", "--out", "x"])
    cfg = load_config(None, train_overrides(args), command="train")
    assert cfg.train.method == "paper" and cfg.simulation.solver == "rk4"
    assert cfg.plant.preset == "wing-rock" and cfg.train.uncertainty == "wing-rock-train"
    sim = build_parser().parse_args(["simulate", "--solver", "euler", "--out", "x"])
    assert overrides_from_args(sim) == {"simulation": {"solver": "euler"}}


def _sim_config(tmp_path, name, *args):
    import tomllib

    out = tmp_path / name
    # no uncertainty: what these read is the resolved config, and a run without f compiles fast
    assert (
        main(["simulate", "--duration", "0.5", "--uncertainty", "none", "--no-figures", "--out", str(out), *args]) == 0
    )
    return tomllib.loads((out / "config.toml").read_text())


def test_simulate_runs_a_peer_at_its_tuned_values_and_says_so(tmp_path, capsys):
    from lstmac.experiments.tuned import tuned_tables

    tuned = tuned_tables("b747", "limits")["cl-mrac"]["cl-mrac"]
    cfg = _sim_config(tmp_path, "tuned", "--setting", "limits", "--controller", "cl-mrac")
    assert cfg["controller"]["cl-mrac"]["gamma"] == tuned["gamma"]
    assert "cl-mrac at its tuned values of b747 limits" in capsys.readouterr().out
    default = L.config.load_config(None, {"controller": {"kind": "cl-mrac"}}).controller.component_config("cl-mrac")
    cfg = _sim_config(tmp_path, "untuned", "--setting", "limits", "--controller", "cl-mrac", "--untuned")
    assert cfg["controller"].get("cl-mrac", {}).get("gamma", default.gamma) == default.gamma != tuned["gamma"]
    assert "at its defaults (--untuned)" in capsys.readouterr().out
    # the config file's table wins over the tuned values; another tuned file is read when given
    mine = tmp_path / "mine.toml"
    mine.write_text("[controller.cl-mrac]\ngamma = 77.0\n")
    cfg = _sim_config(tmp_path, "file", "--setting", "limits", "--controller", "cl-mrac", "--config", str(mine))
    assert cfg["controller"]["cl-mrac"]["gamma"] == 77.0
    other = tmp_path / "tuned.toml"
    other.write_text("[b747.limits.cl-mrac.cl-mrac]\ngamma = 12.5\n")
    cfg = _sim_config(tmp_path, "other", "--setting", "limits", "--controller", "cl-mrac", "--tuned", str(other))
    assert cfg["controller"]["cl-mrac"]["gamma"] == 12.5
    capsys.readouterr()
    assert main(["simulate", "--controller", "cl-mrac", "--tuned", str(other), "--out", str(tmp_path / "x")]) == 2
    assert "--tuned needs --setting" in capsys.readouterr().err
