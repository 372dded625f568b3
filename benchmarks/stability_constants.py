"""The b747 constants of Theorem 1 (docs/stability.md): fit the n_h = 4 network to every
piece of f_train and f_test on the states the ANN closed loop visits, and print the
norms of the fitted weights, the fit residual and the largest |x_p|.

    python benchmarks/stability_constants.py
"""

import numpy as np

import lstmac as L
from lstmac.paper.stability import fit_ideal_weights

d = L.ClosedLoopDesign.from_plant("b747")
ann = L.AdaptiveNN(d, record_weights=True)
sim = L.Simulator(d, [ann])
worst = {"W": 0, "V": 0, "res": 0, "x": 0}
for name, dur, scales in [("paper-train", 60.0, [0.2, 1.0, 2.0]), ("paper-test", 110.0, [0.1, 1.0])]:
    for sc in scales:
        res = sim.run(L.get_uncertainty(name, scale=sc), duration=dur)
        seg = res["segment"]
        Vt = res["ann_V"].reshape(-1, 3, 4)
        worst["x"] = max(worst["x"], float(np.linalg.norm(res["x"][:, :2], axis=1).max()))
        for i in np.unique(seg):
            sel = seg == i
            W, V, r = fit_ideal_weights(res["x"][sel, :2], res["f"][sel], n_hidden=4, init_V=Vt[sel][-1], steps=300)
            worst["W"] = max(worst["W"], np.linalg.norm(W))
            worst["V"] = max(worst["V"], np.linalg.norm(V))
            worst["res"] = max(worst["res"], r)
            print(name, sc, i, f"W {np.linalg.norm(W):.3f} V {np.linalg.norm(V):.3f} res {r:.2e}")
print(worst)
