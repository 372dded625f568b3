"""Where the clairvoyant's time goes: one schedule of a campaign's random case under cProfile, its
seconds split by who spends them (the QP solver, its set-up, cvxpy's canonicalisation, the
block-diagonal of the linearised steps, the linearisation and rollouts, JAX's compiling).

    python benchmarks/clairvoyant_profile.py campaigns/peers.toml --case b747-random --setting limits --schedule 2
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from lstmac.experiments.campaign import load_campaign
from lstmac.experiments.compare import unit_pick

#: (what, the profiled function whose cumulative seconds it is: file suffix, function name)
PARTS = [
    ("Clarabel's solve", ("clarabel_conif.py", "solve_via_data")),
    ("  of it, the solver set-up", ("clarabel_conif.py", "new_solver")),
    ("cvxpy's canonicalisation", ("problem.py", "get_problem_data")),
    ("the block-diagonal of the linearised steps", ("_trajopt.py", "_block_diag")),
    ("the linearisation (jacfwd)", ("_trajopt.py", "linearise")),
    ("the rollouts of the SCP", ("_trajopt.py", "rollout")),
    ("XLA compiling", ("compiler.py", "backend_compile_and_load")),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("campaign")
    ap.add_argument("--case", default="b747-random")
    ap.add_argument("--setting", default="limits")
    ap.add_argument("--schedule", type=int, default=0)
    args = ap.parse_args()
    campaign, _ = load_campaign(args.campaign)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    out = unit_pick(campaign.model_dump(), args.case, args.setting, args.schedule)
    prof.disable()
    wall = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    cum: dict[tuple[str, str], float] = {}
    for (file, _line, fn), (_cc, _nc, _tt, ct, _callers) in stats.items():
        for _what, (suffix, name) in PARTS:
            if file.endswith(suffix) and fn == name:
                cum[(suffix, name)] = cum.get((suffix, name), 0.0) + ct
    print(f"the clairvoyant on schedule {args.schedule} of {args.case}, {args.setting}: {wall:.1f} s", end="")
    print(" (its start diverged: passed over)" if "skipped" in out else "")
    print("| part | seconds | share |\n| --- | --- | --- |")
    for what, key in PARTS:
        s = cum.get(key, 0.0)
        print(f"| {what} | {s:.1f} | {100 * s / wall:.0f} % |")


if __name__ == "__main__":
    main()
