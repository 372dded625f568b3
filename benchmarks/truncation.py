"""Does back-propagation through a whole 60 s episode give a useful gradient?  (issue 19)

    python benchmarks/truncation.py --config CONFIG.toml --models DIR [DIR ...] --windows 0 0.5 1 2 5

For a differentiable training's config (a training folder's config.toml) and its start models
(one per seed), the script builds the trainer and, for every episode of its rotation (f_train's
scales and the generator's train-split schedules), computes the gradient of the tracking cost with
back-propagation through the whole episode (window 0) and truncated to windows of the given
seconds (``[train] truncate``).  It prints, per window:

* the gradient's global norm, median and largest over the episodes;
* whether the gradient is a descent direction of the exact, whole-episode cost: the cost after a
  step of relative size ``--step`` (the parameters moved by ``step * |p| / |g|`` against ``g``),
  as the fraction of episodes where it falls, and the median change;
* seconds per gradient.

A window whose gradients do not explode and that lowers the whole-episode cost on most episodes is
the one to train with.  The numbers decided ``truncate`` of docs/training.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from lstmac import configure_cpu_devices


def main() -> int:
    configure_cpu_devices(None if os.environ.get("LSTMAC_CPU_DEVICES") else 1)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from lstmac.config import load_config
    from lstmac.core.uncertainty import get_uncertainty
    from lstmac.store.io import read_json
    from lstmac.store.model import load_model
    from lstmac.training.normalisation import Normalisation
    from lstmac.training.runs import experiment_for_training, hyperparams_from_config
    from lstmac.training.trainer import Trainer

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", type=Path, required=True, help="a differentiable training's config.toml")
    ap.add_argument("--models", type=Path, nargs="+", required=True, help="the start models, one per seed")
    ap.add_argument(
        "--normalisation", type=Path, default=None, help="normalisation.json (default: the one beside --config)"
    )
    ap.add_argument(
        "--windows",
        type=float,
        nargs="+",
        default=[0.0, 0.5, 1.0, 2.0, 5.0],
        help="truncation windows in seconds (0: the whole episode)",
    )
    ap.add_argument("--step", type=float, default=1e-3, help="relative step along -g for the descent check")
    ap.add_argument(
        "--no-base-gradient",
        action="store_true",
        help="with [train] base_gradient = false (the base law's state carries no gradient)",
    )
    ap.add_argument(
        "--variant",
        nargs="+",
        default=[],
        metavar="KEY=VALUE[,KEY=VALUE]",
        help="rows of [train] settings instead of --windows, e.g. surrogate=smooth truncate=1,surrogate=smooth",
    )
    args = ap.parse_args()

    nrm = Normalisation.from_dict(read_json(args.normalisation or args.config.parent / "normalisation.json"))
    import tomllib

    def parse(text: str) -> dict:
        return {
            k.strip(): tomllib.loads(
                f"v = {v.strip()}" if v.strip()[:1] in '-0123456789tf["' else f'v = "{v.strip()}"'
            )["v"]
            for k, v in (item.split("=", 1) for item in text.split(",") if item)
        }

    rows = [(v, parse(v)) for v in args.variant] or [(f"truncate={w:g}", {"truncate": w}) for w in args.windows]
    print(
        f"{'[train]':>30} | {'|g| median':>10} | {'|g| max':>10} | {'descent':>8} | "
        f"{'median dJ/J':>11} | {'s per grad':>10}"
    )
    for name, over in rows:
        over = {"method": "differentiable", "base_gradient": not args.no_base_gradient, **over}
        cfg = load_config(args.config, {"train": over})
        exp = experiment_for_training(cfg)
        dt = cfg.simulation.dt
        hp = hyperparams_from_config(cfg.train, dt)
        train_unc = get_uncertainty(cfg.train.uncertainty, exp.plant.state_names, m=exp.plant.m)
        nets = [load_model(d, design=exp.design, dt=dt).component.net for d in args.models]
        tr = Trainer(
            exp.design,
            exp.components[0],
            (nrm.e_min, nrm.e_max),
            train_unc,
            hp,
            list(range(len(nets))),
            actuator=exp.actuator,
            dt=dt,
            init_from=nets,
            sensors=exp.simulator.sensors,
        )

        def cost(params, key, scale, schedule, tr=tr):
            return tr.tracking_cost(tr.episode_trajectory(params, key, scale, jnp.asarray(1.0), schedule))

        grad = jax.jit(jax.value_and_grad(cost))
        exact = jax.jit(cost)
        norms, falls, changes, secs = [], [], [], []
        for i, _net in enumerate(nets):
            params = tr.init_params(i, i)
            for ep, (schedule, scale) in enumerate(tr.rotation):
                key = tr.episode_key(i, ep)
                args_ = (key, jnp.asarray(scale), jnp.asarray(schedule))
                t0 = time.perf_counter()
                c0, g = jax.block_until_ready(grad(params, *args_))
                secs.append(time.perf_counter() - t0)
                gn = float(jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(g))))
                pn = float(jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(params))))
                norms.append(gn)
                if not (np.isfinite(gn) and gn > 0 and np.isfinite(float(c0))):
                    falls.append(False)
                    changes.append(np.nan)
                    continue
                h = args.step * pn / gn
                c0 = float(c0)  # the values are the same whatever the window
                c1 = float(exact(jax.tree.map(lambda p, d, h=h: p - h * d, params, g), *args_))
                falls.append(c1 < c0)
                changes.append((c1 - c0) / c0)
        secs = secs[1:] or secs  # the first call compiles
        print(
            f"{name:>30} | {np.median(norms):>10.3g} | {np.max(norms):>10.3g} | "
            f"{np.mean(falls) * 100:>7.0f}% | {np.nanmedian(changes):>+11.2e} | {np.median(secs):>10.2f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
