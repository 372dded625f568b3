"""The differentiable CL-MRAC+LSTM models of benchmarks/learned.py against CL-MRAC on b747 paper-test
at growing scales under the limits (the scale the compensator was trained at, 0.05-0.12, up to the
test's 1): ``python benchmarks/learned_scales.py [MODELS]`` after learned.py has trained them
(default MODELS: runs/learned/models/cl-mrac+lstm/differentiable/limits)."""

from __future__ import annotations

import glob
import sys

from lstmac import configure_cpu_devices


def main(folder: str = "runs/learned/models/cl-mrac+lstm/differentiable/limits") -> int:
    configure_cpu_devices(1)  # as learned.py (the SVD-stack hang on several CPU devices)
    from lstmac.core.plant import get_plant
    from lstmac.core.uncertainty import get_uncertainty
    from lstmac.experiments.benchmark import run_benchmark
    from lstmac.experiments.tuned import tuned_tables

    pl = get_plant("b747")
    dirs = sorted(glob.glob(f"{folder}/seed-*"))
    if not dirs:
        raise SystemExit(f"no seed-* model folders in {folder}: run benchmarks/learned.py first")
    print("| paper-test scale | cl-mrac | cl-mrac+lstm (median of the models, their min-max) |")
    print("| --- | --- | --- |")
    for scale in (0.12, 0.25, 0.5, 1.0):
        unc = get_uncertainty("paper-test", pl.state_names, scale=scale, m=pl.m)
        res = run_benchmark(
            plant="b747",
            controllers=["cl-mrac", "cl-mrac+lstm"],
            setting="limits",
            schedules=[unc],
            schedule_name=f"paper-test x {scale:g}",
            duration=60.0,
            models={"lstm": dirs},
            tuned=tuned_tables("b747", "limits"),
        )
        base, comp = res.summary()
        print(
            f"| {scale:g} | {base['peak_e_y_median']:.3f} | {comp['peak_e_y_median']:.3f} "
            f"({comp['peak_e_y_seed_min']:.3f}-{comp['peak_e_y_seed_max']:.3f}) |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
