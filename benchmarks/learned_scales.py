"""The differentiable CL-MRAC+LSTM models of benchmarks/learned.py against CL-MRAC on b747 paper-test
at growing scales under the limits (the scale the compensator was trained at, 0.05-0.12, up to the
test's 1): ``python benchmarks/learned_scales.py`` after learned.py has trained them in runs/learned."""
import glob
from lstmac._jax import configure_cpu_devices
configure_cpu_devices(1)
from lstmac.plant import get_plant
from lstmac.uncertainty import get_uncertainty
from lstmac.studies.benchmark import run_benchmark
from lstmac.studies.tuned import tuned_tables
pl = get_plant("b747")
dirs = sorted(glob.glob("runs/learned/models/cl-mrac+lstm/differentiable/limits/seed-*"))
sup = sorted(glob.glob("runs/learned/models/cl-mrac+lstm/supervised/limits/seed-*"))
for scale in (0.12, 0.25, 0.5, 1.0):
    unc = get_uncertainty("paper-test", pl.state_names, scale=scale, m=pl.m)
    res = run_benchmark(plant="b747", controllers=["cl-mrac", "cl-mrac+lstm"], setting="limits", schedules=[unc],
                        schedule_name=f"x{scale}", duration=60.0, models={"lstm": dirs}, tuned=tuned_tables("b747", "limits"))
    print(scale, [(r["controller"], round(r["peak_e_y_median"], 3), round(r.get("peak_e_y_seed_min", 0), 3), round(r.get("peak_e_y_seed_max", 0), 3)) for r in res.summary()], flush=True)
