"""The paper's plain training method against lstmac's recipe, on f_test (issue 3, docs/training.md).

    python benchmarks/compare_methods.py --out runs/methods [--episodes 500] [--seeds 3]
    python benchmarks/compare_methods.py --out runs/methods --recipe runs/paper/train   # reuse a reproduce run

Trains `method = "paper"` (no zero offset, no relative loss, no averaging, the last
weights) for each seed, and the recipe too unless --recipe points to trained models,
then prints peak and RMS e_q, peak e_alpha (f_test x 1 and x 0.1, 0-60 s), the start-up
kick (|u_lstm| in the first second, where f = 0), and each seed's validation curve summary.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lstmac.config import experiment_defaults, load_config
from lstmac.paper.evaluation import evaluate_models
from lstmac.store.model import load_model
from lstmac.training.runs import experiment_for_training, run_training


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--recipe", type=Path, help="a training folder with seed-<s>/model (e.g. a reproduce run's train/)")
    args = ap.parse_args()
    seeds = list(range(args.seeds))
    models = {}
    logs = {}
    for method in ("paper", "recipe"):
        if method == "recipe" and args.recipe is not None:
            folders = [args.recipe / f"seed-{s}" / "model" for s in seeds]
            logs[method] = None
        else:
            cfg = load_config(
                overrides={"train": {"method": method, "episodes": args.episodes}}, base=experiment_defaults("train")
            )
            run = run_training(cfg, args.out / method, seeds=seeds, seed_folders=True, progress=True)
            folders = run.model_dirs
            logs[method] = run.logs
        cfg = load_config(base=experiment_defaults("train"))
        exp = experiment_for_training(cfg)
        for s, folder in zip(seeds, folders):
            models[f"{method} seed {s}"] = load_model(folder, design=exp.design).component
    ev = evaluate_models(exp.design, exp.components[0], models)
    rows = {}
    for label in models:
        row = {}
        for sl in ("large", "small"):
            w = ev.metrics[sl]["windows"]["0-60"]["lstm"][label]
            row[sl] = {k: w[k] for k in ("peak_e_q_deg", "rms_e_q_deg", "peak_e_alpha_deg")}
        u = ev.lstm[label]["small"]["u_lstm"][:, 0]
        row["start_kick_deg"] = float(np.max(np.abs(u[:100])) * 180 / np.pi)
        rows[label] = row
    ann = {
        sl: {
            k: ev.metrics[sl]["windows"]["0-60"]["ann"][k] for k in ("peak_e_q_deg", "rms_e_q_deg", "peak_e_alpha_deg")
        }
        for sl in ("large", "small")
    }
    print(
        f"{'':22s} {'large: peak e_q':>16s} {'rms e_q':>9s} {'peak e_a':>9s} | {'small: peak e_q':>16s} "
        f"{'rms e_q':>9s} | kick [deg]"
    )
    print(
        f"{'ANN only':22s} {ann['large']['peak_e_q_deg']:16.3f} {ann['large']['rms_e_q_deg']:9.4f} "
        f"{ann['large']['peak_e_alpha_deg']:9.3f} | {ann['small']['peak_e_q_deg']:16.4f} {ann['small']['rms_e_q_deg']:9.4f} |"
    )
    for label, r in rows.items():
        print(
            f"{label:22s} {r['large']['peak_e_q_deg']:16.3f} {r['large']['rms_e_q_deg']:9.4f} "
            f"{r['large']['peak_e_alpha_deg']:9.3f} | {r['small']['peak_e_q_deg']:16.4f} {r['small']['rms_e_q_deg']:9.4f} "
            f"| {r['start_kick_deg']:.3g}"
        )
    curves = {}
    for method, lg in logs.items():
        if not lg:
            continue
        for s, rows_ in lg.items():
            val = [(r["episode"], r["val_score"]) for r in rows_ if np.isfinite(r["val_score"])]
            curves[f"{method} seed {s}"] = val
            v = np.array([x[1] for x in val])
            print(
                f"validation {method} seed {s}: min {v.min():.3f} at episode {val[int(v.argmin())][0]}, "
                f"last {v[-1]:.3f}, max after episode 100 {v[[e > 100 for e, _ in val]].max():.3f}"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "comparison.json").write_text(
        json.dumps({"ann_only": ann, "models": rows, "validation": curves}, indent=1)
    )


if __name__ == "__main__":
    main()
