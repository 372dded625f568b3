"""Closed-loop training: determinism, resume, the k_lstm ramp, the optimiser, CLI."""

import json

import jax
import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.config import experiment_defaults, load_config
from lstmac.store.model import load_model
from lstmac.training import TrainHyperparams
from lstmac.training.optimiser import make_optimizer
from lstmac.training.runs import run_training
from lstmac.training.trainer import Trainer, ramp

TINY = dict(
    episodes=4,
    ramp_episodes=2,
    duration=6.0,
    hidden_size=8,
    val_every=2,
    val_scales=(0.5,),
    val_random=1,
    checkpoint_every=2,
    offset_samples=50,
)


@pytest.fixture(scope="module")
def tiny_trainer(b747_design, short_schedule):
    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 6, "-0.5*exp(x1*x2)")], ("alpha", "q"), name="tiny")
    return Trainer(
        b747_design,
        L.AdaptiveNN(b747_design),
        (np.array([-0.05, -0.2, -0.08]), np.array([0.07, 0.19, 0.08])),
        unc,
        TrainHyperparams.defaults(**TINY),
        [0, 1],
    )


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_ramp():
    assert [ramp(e, 4) for e in range(6)] == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]
    assert ramp(0, 0) == 1.0


def test_the_validation_reference_is_the_ann_alone_bit_for_bit(b747_design, tiny_trainer):
    """The ANN-only reference of the validation score comes from the validation loop with
    k_lstm = 0; it equals the runs of a loop without the compensator exactly."""
    tr = tiny_trainer
    ann_only = L.Simulator(b747_design, [tr.base], dt=tr.sim.dt)
    recs, _ = ann_only.rollout(
        tr.val_uncs, duration=tr.hyperparams.duration, seeds=tr.val_seeds, record=("e",), check=False
    )
    assert np.array_equal(tr.val_reference, tr._score_parts(recs["e"]))
    assert np.all(tr.val_reference > 0)


def test_same_seed_same_model_and_seeds_differ(tiny_trainer):
    a = tiny_trainer.train(progress=False)
    b = tiny_trainer.train(progress=False)
    for x, y in zip(_leaves(a.best_params), _leaves(b.best_params)):
        assert np.array_equal(x, y)
    assert not np.array_equal(_leaves(a.params[0])[0], _leaves(a.params[1])[0])
    assert len(a.log) == 8 and {r["seed"] for r in a.log} == {0, 1}
    assert [r["k_lstm"] for r in a.log if r["seed"] == 0] == [0.0, 0.5, 1.0, 1.0]
    assert [r["scale"] for r in a.log if r["seed"] == 0] == [0.2, 2.0, 0.2, 2.0]
    assert all(np.isfinite(r["loss"]) and r["loss"] > 0 for r in a.log)
    assert np.all(np.isfinite(a.best_score))


def test_best_checkpoint_is_chosen_after_the_ramp(b747_design, tiny_trainer):
    # validation every episode; the default rule may keep only episodes >= ramp_episodes (2)
    settings = TrainHyperparams.defaults(**{**TINY, "val_every": 1})
    trainer = Trainer(
        b747_design,
        tiny_trainer.base,
        (tiny_trainer.template.e_min, tiny_trainer.template.e_min + tiny_trainer.template.e_range),
        tiny_trainer.train_uncertainty,
        settings,
        [0, 1],
    )
    assert trainer.keep_best_start == 2
    state = trainer.train(progress=False)
    assert np.all(state.best_episode >= 2)
    scores = {(r["seed"], r["episode"]): r["val_score"] for r in state.log}
    for i, sd in enumerate(trainer.seeds):
        eligible = [scores[(sd, ep)] for ep in range(2, 5)]
        assert state.best_score[i] == min(eligible)
    anywhere = Trainer(
        b747_design,
        trainer.base,
        (trainer.template.e_min, trainer.template.e_min + trainer.template.e_range),
        trainer.train_uncertainty,
        TrainHyperparams.defaults(**{**TINY, "val_every": 1, "keep_best_from": 0}),
        [0, 1],
    )
    assert anywhere.keep_best_start == 0
    free = anywhere.train(progress=False)
    free_scores = {(r["seed"], r["episode"]): r["val_score"] for r in free.log}
    for i, sd in enumerate(anywhere.seeds):
        assert all(np.isnan(scores[(sd, 1)]) for sd in trainer.seeds)  # no validation before the ramp ends
        assert free_scores[(sd, 2)] == scores[(sd, 2)]  # validation does not change the training
        assert free.best_score[i] == min(free_scores[(sd, ep)] for ep in range(1, 5))
    with pytest.raises(L.ConfigError, match="keep_best_from"):
        TrainHyperparams.defaults(keep_best_from=-1)


def test_with_keep_start_a_warm_started_training_never_keeps_worse_weights_than_its_start(b747_design, tiny_trainer):
    first = tiny_trainer.train(progress=False)
    bounds = (tiny_trainer.template.e_min, tiny_trainer.template.e_min + tiny_trainer.template.e_range)
    args = (b747_design, tiny_trainer.base, bounds, tiny_trainer.train_uncertainty)
    # a rate this large spoils the weights: the start usually stays the best
    hyper = TrainHyperparams.defaults(**{**TINY, "val_every": 1, "keep_best_from": 0, "lr": 1.0, "keep_start": True})
    warm = Trainer(*args, hyper, [0, 1], init_from=first.best_params)
    state = warm.train(progress=False)
    for i, sd in enumerate(warm.seeds):
        start = warm.validation_score(first.best_params[i])
        episodes = [r["val_score"] for r in state.log if r["seed"] == sd]
        assert np.isfinite(start) and state.best_score[i] == min([start, *episodes])
        if state.best_episode[i] == 0:
            assert all(
                np.array_equal(a, b) for a, b in zip(_leaves(state.best_params[i]), _leaves(first.best_params[i]))
            )
        else:
            assert state.best_score[i] < start
    assert 0 in state.best_episode  # at lr = 1 the start is kept for at least one seed
    with pytest.raises(L.ConfigError, match="keep_start"):
        Trainer(*args, hyper, [0, 1])  # nothing to start from
    with pytest.raises(L.ConfigError, match="keep_start"):
        no_best = TrainHyperparams.defaults(**{**TINY, "keep_best": False, "keep_start": True})
        Trainer(*args, no_best, [0, 1], init_from=first.best_params)


def test_a_seed_trains_the_same_alone_or_beside_others(b747_design, tiny_trainer):
    """3 seeds share the devices (each device takes the seed furthest behind, validations on one
    device); seed 1 trained alone (its validations spread over the devices) gives the same numbers."""
    nrm = (tiny_trainer.template.e_min, tiny_trainer.template.e_min + tiny_trainer.template.e_range)
    settings = TrainHyperparams.defaults(**{**TINY, "episodes": 5, "val_every": 1, "checkpoint_every": 3})
    three = Trainer(b747_design, tiny_trainer.base, nrm, tiny_trainer.train_uncertainty, settings, [0, 1, 2])
    alone = Trainer(b747_design, tiny_trainer.base, nrm, tiny_trainer.train_uncertainty, settings, [1])
    seen = []
    a = three.train(progress=False, on_checkpoint=lambda st: seen.append((st.episode, len(st.log))))
    b = alone.train(progress=False)
    assert seen == [(3, 9), (5, 15)]  # every seed has done the same episodes at a checkpoint
    assert [(r["episode"], r["seed"]) for r in a.log] == [(ep, sd) for ep in range(1, 6) for sd in (0, 1, 2)]
    for x, y in zip(
        _leaves([a.params[1], a.opt_state[1], a.best_params[1]]),
        _leaves([b.params[0], b.opt_state[0], b.best_params[0]]),
    ):
        assert np.array_equal(x, y)
    rows_a = [r for r in a.log if r["seed"] == 1]
    for ra, rb in zip(rows_a, b.log, strict=True):
        for key in ("loss", "val_score", "best_score", "rms_e_q"):
            assert ra[key] == rb[key] or (np.isnan(ra[key]) and np.isnan(rb[key])), key
    assert a.best_score[1] == b.best_score[0] and a.best_episode[1] == b.best_episode[0]
    # the seeds' arrays are left on the devices that ran them; a lock-step episode takes them anywhere
    assert np.all(np.isfinite(three.run_episode(a)["loss"])) and a.episode == 6


def test_interrupted_and_resumed_equals_uninterrupted(tiny_trainer):
    full = tiny_trainer.train(progress=False)
    part = tiny_trainer.train(progress=False, stop_after=2)
    assert part.episode == 2
    resumed = tiny_trainer.train(part, progress=False)
    for x, y in zip(
        _leaves([full.params, full.opt_state, full.best_params]),
        _leaves([resumed.params, resumed.opt_state, resumed.best_params]),
    ):
        assert np.array_equal(x, y)
    assert np.array_equal(full.best_score, resumed.best_score)


def test_in_loop_forward_equals_offline_forward_for_the_gradient(tiny_trainer):
    """The loss reuses the loop's recorded gates; the gradient equals recomputing the forward pass."""
    import jax.numpy as jnp

    comp = tiny_trainer.train_template
    params = tiny_trainer.init_params(3)
    traj = tiny_trainer.episode_trajectory(params, jax.random.PRNGKey(0), jnp.asarray(1.0), jnp.asarray(1.0))
    e, gates, cells = traj["e"], traj["lstm_gates"], traj["lstm_c"]
    assert gates.shape == (e.shape[0], 32) and cells.shape == (e.shape[0], 8)
    target = traj["f_hat"] - traj["f"]

    def loss(p, rec):
        return jnp.mean((comp.offline_outputs(p, e, None, rec) - target) ** 2)

    g1 = jax.grad(loss)(params, {"lstm_gates": gates, "lstm_c": cells})
    g2 = jax.grad(loss)(params, None)
    for a, b in zip(_leaves(g1), _leaves(g2)):
        assert np.allclose(a, b, rtol=1e-9, atol=1e-15)
    # and the recorded forward pass is really the one used (else the equality above is trivial)
    g3 = jax.grad(loss)(params, {"lstm_gates": gates, "lstm_c": 1.1 * cells})
    scale = max(np.max(np.abs(b)) for b in _leaves(g2))
    assert max(np.max(np.abs(a - b)) for a, b in zip(_leaves(g3), _leaves(g2))) > 0.05 * scale  # measured 0.29


_WEIGHTS = ("cell.weight_ih", "cell.weight_hh", "head.weight")
_LEAVES = ("cell.weight_ih", "cell.weight_hh", "cell.bias", "head.weight", "head.bias")


def _get(tree, name):
    for part in name.split("."):
        tree = getattr(tree, part)
    return np.asarray(tree)


def _hand_optimizer(params, grads, *, l2, clip, b1, b2, lr, order, l2_on=_WEIGHTS, clip_mode="per-parameter"):
    """NumPy optimiser on dicts of leaves: the stages ``l2`` (coupled L2, g + l2 w), ``clip``,
    ``adam`` (bias-corrected, eps 1e-8 outside the square root) and ``decay`` (decoupled,
    u - lr l2 w, for AdamW) in the given order, then the -lr scaling.  Returns the updates of
    each step; params[k] are the parameters the step-k update sees."""
    m = {n: 0.0 for n in _LEAVES}
    v = {n: 0.0 for n in _LEAVES}
    out = []
    for k, (p, g) in enumerate(zip(params, grads), start=1):
        u = {n: g[n].copy() for n in _LEAVES}
        decay = {n: 0.0 for n in _LEAVES}
        for stage in order:
            if stage == "l2":
                u = {n: u[n] + (l2 * p[n] if n in l2_on else 0.0) for n in _LEAVES}
            elif stage == "clip" and clip_mode == "per-parameter":
                u = {n: u[n] * min(1.0, clip / np.linalg.norm(u[n])) for n in _LEAVES}
            elif stage == "clip" and clip_mode == "global":
                norm = np.sqrt(sum(np.sum(u[n] ** 2) for n in _LEAVES))
                u = {n: u[n] * min(1.0, clip / norm) for n in _LEAVES}
            elif stage == "adam":
                m = {n: b1 * m[n] + (1 - b1) * u[n] for n in _LEAVES}
                v = {n: b2 * v[n] + (1 - b2) * u[n] ** 2 for n in _LEAVES}
                u = {n: (m[n] / (1 - b1**k)) / (np.sqrt(v[n] / (1 - b2**k)) + 1e-8) for n in _LEAVES}
            elif stage == "decay":
                decay = {n: (l2 * p[n] if n in l2_on else 0.0) for n in _LEAVES}
        out.append({n: -lr * (u[n] + decay[n]) for n in _LEAVES})
    return out


@pytest.mark.parametrize("clip_mode", ["per-parameter", "global", "none"])
def test_optimizer_is_coupled_l2_then_clip_then_adam(clip_mode):
    """Two steps of make_optimizer against a NumPy hand computation of: gradient + l2 * w on the
    weight matrices only, then clipping at norm ``clip``, then Adam, then * -lr.  The first
    gradient is large (clipped), the second small, so that clipping also changes Adam's second
    step; every other order or variant of the stages gives a different update."""
    import types

    import jax.numpy as jnp

    from lstmac.controllers.lstm import LSTMNet

    # an object with only the attributes make_optimizer reads (not TrainHyperparams: its defaults may go)
    s = types.SimpleNamespace(
        l2=0.5, clip_mode=clip_mode, clip=1.0, beta1=0.8, beta2=0.95, lr=0.01, lr_schedule="constant"
    )
    template = LSTMNet(3, 4, 1, key=jax.random.PRNGKey(0))
    rng = np.random.default_rng(1)
    tree_of = lambda d: jax.tree.unflatten(jax.tree.structure(template), [jnp.asarray(d[n]) for n in _LEAVES])
    # random weights and biases (the biases start at zero in a fresh net, which would hide L2 on them)
    net = tree_of({n: rng.uniform(-1.0, 1.0, size=_get(template, n).shape) for n in _LEAVES})
    grads = [{n: scale * rng.normal(size=_get(net, n).shape) for n in _LEAVES} for scale in (30.0, 0.05)]

    opt = make_optimizer(s, net)
    state = opt.init(net)
    params = [{n: _get(net, n) for n in _LEAVES}]
    got = []
    for g in grads:
        p = tree_of(params[-1])
        upd, state = opt.update(tree_of(g), state, p)
        got.append({n: _get(upd, n) for n in _LEAVES})
        params.append({n: params[-1][n] + got[-1][n] for n in _LEAVES})
    params = params[:2]

    hp = dict(l2=s.l2, clip=s.clip, b1=s.beta1, b2=s.beta2, lr=s.lr, clip_mode=clip_mode)
    expected = _hand_optimizer(params, grads, order=("l2", "clip", "adam"), **hp)
    for step_got, step_exp in zip(got, expected):
        for n in _LEAVES:
            assert np.allclose(step_got[n], step_exp[n], rtol=1e-10, atol=1e-15), n

    def gap(updates):  # largest difference to the optimiser's updates, relative to lr
        return max(np.max(np.abs(a[n] - b[n])) for a, b in zip(got, updates) for n in _LEAVES) / s.lr

    wrong = {
        "L2 on biases too": _hand_optimizer(params, grads, order=("l2", "clip", "adam"), l2_on=_LEAVES, **hp),
        "no L2": _hand_optimizer(params, grads, order=("clip", "adam"), **hp),
        "decoupled decay (AdamW)": _hand_optimizer(params, grads, order=("clip", "adam", "decay"), **hp),
    }
    if clip_mode != "none":
        wrong |= {
            "clip then L2": _hand_optimizer(params, grads, order=("clip", "l2", "adam"), **hp),
            "clip after Adam": _hand_optimizer(params, grads, order=("l2", "adam", "clip"), **hp),
            "no clipping": _hand_optimizer(params, grads, order=("l2", "adam"), **hp),
            "other clip mode": _hand_optimizer(
                params,
                grads,
                order=("l2", "clip", "adam"),
                **{**hp, "clip_mode": "global" if clip_mode == "per-parameter" else "per-parameter"},
            ),
        }
    for name, updates in wrong.items():
        assert gap(updates) > 0.1, name  # measured: at least 0.18


@pytest.fixture(scope="module")
def tiny_cfg():
    over = {
        "train": {**{k: (list(v) if isinstance(v, tuple) else v) for k, v in TINY.items()}, "normalisation_runs": 4}
    }
    return load_config(overrides=over, base=experiment_defaults("train"))


def test_run_training_writes_model_and_resumes(tmp_path, tiny_cfg, b747_design):
    out = tmp_path / "run"
    part = run_training(tiny_cfg, out, progress=False, stop_after=2)
    assert part.model_dirs == [] and (out / "checkpoint" / "state.json").exists()
    with pytest.raises(L.CheckpointError, match="already holds a training run"):
        run_training(tiny_cfg, out, progress=False)
    before_s = json.loads((out / "checkpoint" / "state.json").read_text())["seconds"]
    assert 0 < before_s <= part.seconds
    done = run_training(tiny_cfg, out, resume=True, progress=False)
    assert done.episodes_run == 2 and done.model_dirs == [out / "model"]
    # the resumed run's time is the whole training's: the checkpoint's time before the resume and its own
    run = json.loads((out / "run.json").read_text())
    assert run["resumed_from"] == 2 and run["seconds_before_resume_measured"] is True
    assert run["seconds"] == pytest.approx(before_s + run["seconds_this_invocation"]) and done.seconds == run["seconds"]
    loaded = load_model(out, design=b747_design, dt=0.01)
    assert loaded.meta["training"]["episodes"] == 4 and loaded.component.net.hidden_size == 8
    # --resume with nothing to resume starts fresh: the uninterrupted run, which the resumed one equals
    fresh = run_training(tiny_cfg, tmp_path / "empty", resume=True, progress=False)
    assert fresh.episodes_run == 4
    a = load_model(fresh.model_dirs[0]).component.net
    b = loaded.component.net
    for x, y in zip(_leaves(a), _leaves(b)):
        assert np.array_equal(x, y)
    assert (out / "training_log.csv").read_text().count("\n") == 5
    assert (out / "learning_curve.png").exists() and (out / "normalisation.json").exists()
    other = tiny_cfg.model_copy(update={"train": tiny_cfg.train.model_copy(update={"hidden_size": 6})})
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(L.CheckpointError, match="different training set-up"):
        run_training(other, out, resume=True, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before  # a refused resume writes nothing
    # --resume on a finished run does not train again: it checks the model folders and returns them
    stamp = (out / "model" / "weights.eqx").stat().st_mtime_ns
    again = run_training(tiny_cfg, out, resume=True, progress=False)
    assert again.episodes_run == 0 and again.model_dirs == [out / "model"]
    assert (out / "model" / "weights.eqx").stat().st_mtime_ns == stamp
    assert again.best_score == done.best_score and again.best_episode == done.best_episode
    # a finished run's folder copied elsewhere (a campaign's chain taking another's pretraining) is taken
    # back there as it is: no episode, the same models
    import shutil

    shutil.copytree(out, tmp_path / "copy")
    taken = run_training(tiny_cfg, tmp_path / "copy", resume=True, progress=False)
    assert taken.episodes_run == 0 and taken.model_dirs == [tmp_path / "copy" / "model"]
    assert (tmp_path / "copy" / "model" / "weights.eqx").read_bytes() == (out / "model" / "weights.eqx").read_bytes()
    rows = again.logs[tiny_cfg.seed]
    assert len(rows) == 4 and all(isinstance(r["val_score"], float) for r in rows)  # NaN, not JSON's null


def test_a_checkpoint_without_its_time_gives_its_episodes_time_as_a_lower_bound():
    from lstmac.store.model import checkpoint_seconds

    log = [{"seed": 3, "seconds": 1.5}, {"seed": 4, "seconds": 9.0}, {"seed": 3, "seconds": 2.25}]
    assert checkpoint_seconds({"log": log}) == 3.75  # the first seed's episodes: the seeds ran batched
    assert checkpoint_seconds({"log": log, "seconds": 12.0}) == 12.0
    assert checkpoint_seconds({}) == 0.0


@pytest.mark.slow  # whole commands, interrupts and resumes: the end-to-end tier
def test_cli_train_and_simulate_with_model(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "[train]\nepisodes = 2\nramp_episodes = 1\nduration = 6.0\nhidden_size = 8\nval_every = 2\n"
        "val_scales = [0.5]\nval_random = 0\nnormalisation_runs = 4\noffset_samples = 50\n"
    )
    assert main(["train", "--config", str(cfg), "--seed", "5", "--quiet", "--out", str(tmp_path / "t")]) == 0
    assert "trained seed 5" in capsys.readouterr().out
    assert (
        main(
            [
                "simulate",
                "--controller",
                "ann+lstm",
                "--model",
                str(tmp_path / "t"),
                "--duration",
                "8",
                "--no-figures",
                "--out",
                str(tmp_path / "s"),
            ]
        )
        == 0
    )
    met = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert met["rms_u_lstm"] > 0
    assert main(["simulate", "--controller", "ann+lstm", "--duration", "8", "--out", str(tmp_path / "x")]) == 2
    assert "needs a trained model folder: --model DIR" in capsys.readouterr().err
    assert main(["train", "--config", str(cfg), "--quiet", "--resume", "--out", str(tmp_path / "none")]) == 0
    assert "trained seed 0" in capsys.readouterr().out  # nothing to resume: a fresh run


def test_an_update_with_a_non_finite_gradient_is_skipped_and_logged(b747_design, tiny_trainer, monkeypatch):
    """A network whose outputs are right but whose gradient is NaN (0 * d sqrt(0)): every update is
    skipped, the weights stay the initial ones, and the log says gradient_overflow."""
    import jax.numpy as jnp

    from lstmac.controllers.networks import NETWORKS, LSTMNet

    class NanGradLSTM(LSTMNet):
        def sequence(self, xs, record=None):
            out = super().sequence(xs, record)
            return out + 0.0 * jnp.sqrt(0.0 * out)  # the same values, a NaN gradient

    monkeypatch.setitem(NETWORKS, "nan-grad", NanGradLSTM)
    nrm = (tiny_trainer.template.e_min, tiny_trainer.template.e_min + tiny_trainer.template.e_range)
    trainer = Trainer(
        b747_design,
        tiny_trainer.base,
        nrm,
        tiny_trainer.train_uncertainty,
        TrainHyperparams.defaults(**{**TINY, "network": "nan-grad"}),
        [0],
    )
    state = trainer.train(progress=False)
    assert [r["gradient_overflow"] for r in state.log] == [True] * 4
    assert all(np.isfinite(r["loss"]) and not r["diverged"] for r in state.log)
    for x, y in zip(_leaves(state.params[0]), _leaves(trainer.init_params(0, 0))):
        assert np.array_equal(x, y)
    plain = tiny_trainer.train(progress=False)
    assert not any(r["gradient_overflow"] for r in plain.log)


@pytest.mark.parametrize("seeds", [[0], [0, 1, 2]])
def test_an_error_mid_block_leaves_the_state_of_the_block_start(b747_design, tiny_trainer, monkeypatch, seeds):
    """An exception in one seed's episode (here the 4th episode task of the block) stops the block and
    puts every seed back to the block's start; training then goes on to the uninterrupted result."""
    nrm = (tiny_trainer.template.e_min, tiny_trainer.template.e_min + tiny_trainer.template.e_range)
    settings = TrainHyperparams.defaults(**{**TINY, "checkpoint_every": 4})
    trainer = Trainer(b747_design, tiny_trainer.base, nrm, tiny_trainer.train_uncertainty, settings, seeds)
    full = trainer.train(progress=False)
    state = trainer.init_state()
    before = _leaves([state.params, state.opt_state, state.best_params])
    real, calls = trainer.seed_episode, []

    def flaky(*args):
        calls.append(1)
        if len(calls) == 4:
            raise RuntimeError("injected")
        return real(*args)

    monkeypatch.setattr(trainer, "seed_episode", flaky)
    with pytest.raises(RuntimeError, match="injected"):
        trainer.train(state, progress=False)
    assert state.episode == 0 and state.log == []
    for x, y in zip(before, _leaves([state.params, state.opt_state, state.best_params])):
        assert np.array_equal(x, y)
    monkeypatch.setattr(trainer, "seed_episode", real)
    again = trainer.train(state, progress=False)
    for x, y in zip(_leaves([full.params, full.best_params]), _leaves([again.params, again.best_params])):
        assert np.array_equal(x, y)


def test_cosine_learning_rate_schedule_goes_from_lr_to_lr_final():
    """With the same gradient at every step, Adam's normalised step is 1, so the update is the rate:
    lr at the first step, lr * lr_final at the last (episodes * grad_steps), cosine in between."""
    import math

    import jax.numpy as jnp

    from lstmac.controllers.lstm import LSTMNet

    net = LSTMNet(3, 4, 1, key=jax.random.PRNGKey(0))
    s = TrainHyperparams.defaults(
        lr=2e-3, lr_schedule="cosine", lr_final=0.05, episodes=10, grad_steps=2, l2=0.0, clip_mode="none"
    )
    opt = make_optimizer(s, net)
    state = opt.init(net)
    grads = jax.tree.map(jnp.ones_like, net)
    steps = []
    for _ in range(21):
        up, state = opt.update(grads, state, net)
        steps.append(-float(up.head.bias[0]))
    total = s.episodes * s.grad_steps
    for k in (0, 5, 10, 20):
        want = 2e-3 * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(k, total) / total)))
        assert steps[k] == pytest.approx(want, rel=1e-6)
    with pytest.raises(L.ConfigError, match="lr_schedule"):
        TrainHyperparams.defaults(lr_schedule="linear")


def _preset_train(name: str | None) -> object:
    """The [train] section of ``lstmac reproduce --config config/presets/<name>.toml`` (None: no --config)."""
    from importlib import resources

    if name is None:
        return load_config(None, {}, base=experiment_defaults("reproduce")).train
    with resources.as_file(resources.files("lstmac") / "config" / "presets" / f"{name}.toml") as path:
        return load_config(path, {}, base=experiment_defaults("reproduce")).train


def test_the_reproduction_presets_differ_from_the_training_defaults_only_where_they_say():
    """The default reproduction: 300 episodes, cosine from 3e-3, float64; reproduce_reference.toml:
    exactly the defaults of ``lstmac train`` (the earlier default); reproduce_fast.toml: the default
    reproduction with the float32 network (lstmac speed --full times both)."""
    train = load_config(None, {}, base=experiment_defaults("train")).train
    default, reference, fast = (_preset_train(n) for n in (None, "reproduce_reference", "reproduce_fast"))
    assert (default.episodes, default.lr, default.lr_schedule, default.precision) == (300, 3e-3, "cosine", "float64")
    assert (train.episodes, train.lr, train.lr_schedule) == (600, 1e-3, "constant")
    assert default.model_copy(update={"episodes": 600, "lr": 1e-3, "lr_schedule": "constant"}) == train
    assert reference == train
    assert fast.precision == "float32" and fast.model_copy(update={"precision": "float64"}) == default
