"""A campaign's report (``DIR/report.md``), rendered from its saved tables: no computation here.

The sections: the gap each setting leaves (the best peer and the best learned row against
``mpc-measured``, per run), per plant and setting every controller on its largest fixed schedule and
on its Monte Carlo schedules (read against the bounds), the ANN's high-gain sweep, each case's
compact table, and the wall time per stage.  The page names the campaign file and its SHA-256.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from lstmac.config.settings import SETTINGS
from lstmac.experiments.benchmark import BenchmarkResult, fmt, save_benchmark
from lstmac.experiments.benchmark_result import stat_of
from lstmac.experiments.campaign import ALL_BOUNDS, Campaign
from lstmac.experiments.common import markdown_table
from lstmac.store.io import atomic_write_text

__all__ = [
    "render",
    "results",
    "compact_table",
    "headline",
    "gap_table",
    "subset_label",
    "is_learned_row",
    "bounds_text",
]


def subset_label(idx: list[int], runs: int, note: str = "") -> str:
    """The bounds' subset of the Monte Carlo schedules, described."""
    return (
        f"the first {len(idx)} of the {runs} random schedules (each drawn independently by the generator: a "
        f"random sample; indices {', '.join(map(str, idx))}{note})"
    )


def results(folder: Path, stem: str = "benchmark") -> dict[str, BenchmarkResult]:
    """A case folder's saved tables, by setting (``stem``: ``benchmark`` or ``refs``)."""
    per = {}
    for f in sorted(folder.glob(f"{stem}_*.json")):
        res = BenchmarkResult.from_dict(json.loads(f.read_text()))
        per[res.setting] = res
    return {s: per[s] for s in SETTINGS if s in per}


def is_learned_row(name: str) -> bool:
    """A learned row: its kind ends in a compensator (``ann+lstm (warm)``, ``lstm (warm, residual+error)``)."""
    from lstmac.controllers.registry import model_kinds

    return name.split(" (")[0].split("+")[-1] in model_kinds()


def compact_table(tables: list[BenchmarkResult]) -> list[str]:
    """One row per controller: median peak error [x mpc-measured, x mpc, or x the canceller], median
    peak |du/dt| and the diverged runs, per setting."""
    names = list(dict.fromkeys(c.kind for r in tables for c in r.controllers))
    header = ["controller"]
    for r in tables:
        ref = next(
            label
            for name, label in (("mpc-measured", "measured"), ("mpc", "mpc"), ("oracle", "oracle"))
            if r.get(name) is not None or name == "oracle"
        )
        header.append(
            f"{r.setting}: peak e_{r.output} ({r.units['y']}) [x {ref}] @ peak du/dt ({r.units['u']}/s), diverged"
        )
    rows = []
    for name in names:
        row = [f"`{name}`"]
        for r in tables:
            srow = next((x for x in r.summary() if x["controller"] == name), None)
            if srow is None:
                row.append("")
                continue
            ratio = srow.get("peak_e_y_x_measured", srow.get("peak_e_y_x_mpc", srow.get("peak_e_y_x_oracle")))
            row.append(
                f"{fmt(stat_of(srow, 'peak_e_y'))}"
                + (f" [{fmt(ratio, 2)}]" if ratio is not None else "")
                + f" @ {fmt(stat_of(srow, 'peak_rate_u'), 1)}, {srow['diverged']}/{srow['runs']}"
            )
        rows.append(row)
    return markdown_table(header, rows)


def headline(out: Path, setting: str, *, large_case: str, mc_case: str, large_name: str) -> list[str]:
    """One plant in one setting, one row per controller: its largest fixed schedule read against mpc, the
    Monte Carlo medians (and 90th percentiles) read against the canceller, and the bounds' subset
    read against mpc and the clairvoyant; ordered by the Monte Carlo median peak error."""
    large = results(out / large_case).get(setting)
    mc = results(out / mc_case).get(setting)
    sub = results(out / mc_case, "refs").get(setting)
    if large is None or mc is None:
        return []

    def rows_of(res: BenchmarkResult | None) -> dict[str, dict]:
        return {} if res is None else {r["controller"]: r for r in res.summary()}

    L, M, S = rows_of(large), rows_of(mc), rows_of(sub)
    names = list(dict.fromkeys(list(L) + list(S)))
    names.sort(key=lambda k: (stat_of(M[k], "peak_e_y") if k in M else math.inf, k))

    def ratio(r: dict, key: str, *refs: str) -> str:
        xs = [r.get(f"{key}_x_{ref}") for ref in refs]
        return "" if all(x is None for x in xs) else " [" + ", ".join(fmt(x, 2) for x in xs) + "]"

    def spread(r: dict, key: str) -> str:
        if f"{key}_seed_min" not in r:
            return ""
        return f" ({fmt(stat_of(r, key, 'seed_min'))}-{fmt(stat_of(r, key, 'seed_max'))})"

    header = [
        "controller",
        f"{large_name}: peak [x measured, x mpc] (seeds)",
        "RMS [x measured, x mpc]",
        "TV u",
        f"Monte Carlo ({mc.n}): peak median / p90 [x oracle]",
        "RMS median / p90 [x oracle]",
        "TV u",
        "diverged",
        f"subset ({sub.n if sub else 0}): peak [x measured, x mpc, x clairvoyant]",
        "RMS [x measured, x mpc, x clairvoyant]",
    ]
    rows = []
    for k in names:
        a, b, c = L.get(k), M.get(k), S.get(k)
        row = [f"`{k}`"]
        row += (
            ["", "", ""]
            if a is None
            else [
                fmt(stat_of(a, "peak_e_y")) + ratio(a, "peak_e_y", "measured", "mpc") + spread(a, "peak_e_y"),
                fmt(stat_of(a, "rms_e_y")) + ratio(a, "rms_e_y", "measured", "mpc"),
                fmt(stat_of(a, "total_variation_u"), 0),
            ]
        )
        row += (
            ["", "", "", ""]
            if b is None
            else [
                f"{fmt(stat_of(b, 'peak_e_y'))} / {fmt(stat_of(b, 'peak_e_y', 'p90'))}"
                + ratio(b, "peak_e_y", "oracle"),
                f"{fmt(stat_of(b, 'rms_e_y'))} / {fmt(stat_of(b, 'rms_e_y', 'p90'))}" + ratio(b, "rms_e_y", "oracle"),
                fmt(stat_of(b, "total_variation_u"), 0),
                f"{b['diverged']}/{b['runs']}",
            ]
        )
        row += (
            ["", ""]
            if c is None
            else [
                fmt(stat_of(c, "peak_e_y")) + ratio(c, "peak_e_y", "measured", "mpc", "clairvoyant"),
                fmt(stat_of(c, "rms_e_y")) + ratio(c, "rms_e_y", "measured", "mpc", "clairvoyant"),
            ]
        )
        rows.append(row)
    return markdown_table(header, rows)


def gap_table(out: Path, cases: list[str]) -> list[str]:
    """Per case and setting with ``mpc-measured``: the best peer's per-run ratios to it (median / p90 of
    peak and RMS e_y; :meth:`BenchmarkResult.gap`), and the best learned row's."""
    rows = []
    for case in cases:
        for setting in SETTINGS:
            res = results(out / case, "refs").get(setting) or results(out / case).get(setting)
            gap = [] if res is None else res.gap("mpc-measured")
            if res is None or not gap:
                continue
            peers = [g for g in gap if not is_learned_row(g["controller"])]
            learned = [g for g in gap if is_learned_row(g["controller"])]

            def cell(g: dict | None) -> list[str]:
                if g is None:
                    return ["", "", ""]
                return [
                    f"`{g['controller']}`",
                    f"{fmt(g['peak_ratio_median'], 3)} / {fmt(g['peak_ratio_p90'], 3)}",
                    f"{fmt(g['rms_ratio_median'], 3)} / {fmt(g['rms_ratio_p90'], 3)}",
                ]

            rows.append(
                [case, setting, str(res.n), *cell(peers[0] if peers else None), *cell(learned[0] if learned else None)]
            )
    if not rows:
        return []
    return markdown_table(
        [
            "case",
            "setting",
            "runs",
            "best peer",
            "peak x measured: median / p90",
            "RMS x measured: median / p90",
            "best learned row",
            "peak x measured: median / p90",
            "RMS x measured: median / p90",
        ],
        rows,
    )


def _gap_closed(row: dict | None, metric: str, limit: dict | None, peers: list[dict]) -> str:
    """The share of the gap between the lowest peer's median ``metric`` and the limit's that ``row`` closes."""
    if row is None or limit is None or not peers:
        return ""
    top, lim = min(stat_of(r, metric) for r in peers), stat_of(limit, metric)
    if top - lim <= 0.01 * abs(lim):  # the lowest peer is at the limit: no gap to close
        return "no gap"
    return fmt((top - stat_of(row, metric)) / (top - lim), 2)


def against_peers(out: Path, campaign: Campaign) -> list[str]:
    """Per plant and setting, each learned row against the peers (every row that is neither learned nor a
    bound) on the plant's Monte Carlo case: its median and 90th percentile of peak and RMS e_y over the
    lowest peer's of each (the best peer per figure), its total variation of u and its diverged runs beside
    those of the best peer (the peer of the lowest median peak), the share of the gap between the best
    peer and ``mpc-measured`` it closes on the bounds' subset (median peak, median RMS; the best peer per
    figure; 1 = at the measured limit; "no gap" where that peer is within 1 % of it), and on each fixed case its median peak and RMS over
    ``mpc-measured``'s."""
    from lstmac.experiments.benchmark_result import BOUNDS

    lines: list[str] = []
    for plant in dict.fromkeys(c.plant for c in campaign.case):
        mc = next((c for c in campaign.case if c.plant == plant and c.random), None)
        fixed = [c for c in campaign.case if c.plant == plant and not c.random]
        if mc is None:
            continue
        for setting in campaign.settings:
            res = results(out / mc.name).get(setting)
            if res is None:
                continue
            rows = res.summary()
            learned = sorted((r for r in rows if is_learned_row(r["controller"])), key=lambda r: stat_of(r, "peak_e_y"))
            peers = [r for r in rows if not is_learned_row(r["controller"]) and r["controller"] not in BOUNDS]
            if not learned or not peers:
                continue
            best = min(peers, key=lambda r: stat_of(r, "peak_e_y"))
            low = {
                (k, q): min(stat_of(r, k, q) for r in peers) for k in ("peak_e_y", "rms_e_y") for q in ("median", "p90")
            }
            sub = results(out / mc.name, "refs").get(setting)
            srows = {} if sub is None else {r["controller"]: r for r in sub.summary()}
            limit = srows.get("mpc-measured")
            speers = [r for k, r in srows.items() if not is_learned_row(k) and k not in BOUNDS]
            fixed_res = {c.name: results(out / c.name).get(setting) for c in fixed}

            header = [
                "learned row",
                "peak median / p90 [x lowest peer's]",
                "RMS median / p90 [x lowest peer's]",
                f"TV u (best peer `{best['controller']}`: {fmt(stat_of(best, 'total_variation_u'), 0)})",
                f"diverged (best peer: {best['diverged']}/{best['runs']})",
                "gap to mpc-measured closed: peak / RMS (subset)",
                *[f"{c.name}: peak / RMS x measured" for c in fixed],
            ]
            table = []
            for r in learned:
                cells = [
                    f"`{r['controller']}`",
                    f"{fmt(stat_of(r, 'peak_e_y'))} / {fmt(stat_of(r, 'peak_e_y', 'p90'))} "
                    f"[{fmt(stat_of(r, 'peak_e_y') / low['peak_e_y', 'median'], 2)}, {fmt(stat_of(r, 'peak_e_y', 'p90') / low['peak_e_y', 'p90'], 2)}]",
                    f"{fmt(stat_of(r, 'rms_e_y'))} / {fmt(stat_of(r, 'rms_e_y', 'p90'))} "
                    f"[{fmt(stat_of(r, 'rms_e_y') / low['rms_e_y', 'median'], 2)}, {fmt(stat_of(r, 'rms_e_y', 'p90') / low['rms_e_y', 'p90'], 2)}]",
                    fmt(stat_of(r, "total_variation_u"), 0),
                    f"{r['diverged']}/{r['runs']}",
                    f"{_gap_closed(srows.get(r['controller']), 'peak_e_y', limit, speers)} / "
                    f"{_gap_closed(srows.get(r['controller']), 'rms_e_y', limit, speers)}",
                ]
                for c in fixed:
                    fr = fixed_res.get(c.name)
                    frow = (
                        None
                        if fr is None
                        else next((x for x in fr.summary() if x["controller"] == r["controller"]), None)
                    )
                    cells.append(
                        ""
                        if frow is None or frow.get("peak_e_y_x_measured") is None
                        else f"{fmt(frow['peak_e_y_x_measured'], 3)} / {fmt(frow['rms_e_y_x_measured'], 3)}"
                    )
                table.append(cells)
            lines += [
                f"### {plant}, {setting}: Monte Carlo ({res.n} schedules)",
                "",
                *markdown_table(header, table),
                "",
            ]
    if not lines:
        return []
    return [
        "## The learned rows against the peers",
        "",
        "Per learned row on the Monte Carlo case: its median and 90th percentile over the lowest peer's of "
        "each figure (every peer at its tuned values; the bounds are not peers); its total variation of u and "
        "diverged runs beside the best peer's (the lowest median peak); the share of the gap between the "
        "lowest peer and `mpc-measured` it closes on the bounds' subset (1: at the measured limit; negative: "
        "above the lowest peer; no gap: that peer is within 1 % of the limit); on each fixed case its median peak and RMS over `mpc-measured`'s.",
        "",
        *lines,
    ]


def training_cost(out: Path, campaign: Campaign) -> list[str]:
    """The report's "Training cost" section: per chain and stage folder (``DIR/models/<plant>/<row>/``), its
    method, episodes, seconds (its run.json: over every invocation, the seeds batched together; none for a
    stage taken from another chain) and seconds per episode; each chain's total."""
    import tomllib

    rows = []
    for i, spec in enumerate(campaign.chain):
        label = spec.chain(tuple(campaign.settings)).label
        root = campaign.chain_folder(i, out)
        total = 0.0
        for meta in sorted(root.rglob("run.json"), key=lambda p: (len(p.relative_to(root).parts) > 1, str(p))):
            try:
                run = json.loads(meta.read_text())
                cfg = tomllib.loads((meta.parent / "config.toml").read_text())
                episodes, seconds = int(run["episodes"]), float(run["seconds"])
            except (OSError, ValueError, KeyError, TypeError, tomllib.TOMLDecodeError):
                continue
            stage = meta.parent.relative_to(root).as_posix()
            method = str(cfg.get("train", {}).get("method", ""))
            method = "supervised" if method == "recipe" else method  # the paper's target, -f_tilde
            shown = f"{seconds:.0f}"
            if (meta.parent / "taken_from.json").exists():  # another chain's finished pretraining, copied
                rows.append([f"`{label}`", stage, method, str(episodes), "0 (taken)", ""])
                continue
            if run.get("seconds_before_resume_measured") is False:  # resumed from a checkpoint without its time
                shown = f">= {seconds:.0f}"
            total += seconds
            rows.append([f"`{label}`", stage, method, str(episodes), shown, fmt(seconds / max(episodes, 1), 2)])
        if total:
            rows.append([f"`{label}`", "**all**", "", "", f"**{total:.0f}**", ""])
    if not rows:
        return []
    return [
        "## Training cost",
        "",
        "Per chain and stage folder: the training method, its episodes, its seconds (the seeds batched in one "
        "run, over every invocation of a resumed stage; `>=`: resumed from a checkpoint that did not carry its "
        "time, so the time before the resume is its episodes' only) and the seconds per episode. A stage "
        "`taken` copied another chain's finished pretraining of the same config and seeds.",
        "",
        *markdown_table(["chain", "stage", "method", "episodes", "seconds", "s / episode"], rows),
        "",
    ]


def l1_best_within(points: list[dict], target_dudt: float) -> float | None:
    """The lowest L1 peak error among the bandwidths whose peak |du/dt| is within the target's (+1 %)."""
    ok = [
        stat_of(p, "peak_e_y")
        for p in points
        if stat_of(p, "peak_e_y") is not None
        and stat_of(p, "peak_rate_u") is not None
        and math.isfinite(stat_of(p, "peak_e_y"))
        and stat_of(p, "peak_rate_u") <= target_dudt * 1.01
    ]
    return min(ok) if ok else None


def effort_text(setting: str, best: dict, oracle: dict, eff: dict) -> str:
    """The sentence on the best LSTM-based controller against L1 at the same peak |du/dt|."""
    l1p = l1_best_within(eff["points"], eff["target_dudt"])
    o = stat_of(oracle, "peak_e_y")
    text = (
        f"- {setting}: `{best['controller']}` peak e_y {stat_of(best, 'peak_e_y'):.3f} at peak |du/dt| "
        f"{stat_of(best, 'peak_rate_u'):.1f}"
        + (
            f" ({stat_of(best, 'peak_e_y') / o:.2f}x the canceller's {o:.3f}); "
            if o > 1e-9
            else " (the canceller is exact here); "
        )
    )
    if l1p is None:
        text += "no L1 bandwidth stays within that peak |du/dt|"
    else:
        verdict = "the LSTM-based controller is lower" if stat_of(best, "peak_e_y") < l1p else "L1 is lower"
        ratio = f" ({l1p / o:.2f}x the canceller)" if o > 1e-9 else ""
        text += (
            f"the best L1 within the same peak |du/dt| (over its bandwidths): {l1p:.3f}{ratio}; {verdict} by "
            f"{abs(stat_of(best, 'peak_e_y') - l1p) / max(l1p, stat_of(best, 'peak_e_y')) * 100:.0f} %."
        )

    def show(x: float | None, d: int) -> str:
        return "diverged" if x is None or not math.isfinite(x) else f"{x:.{d}f}"

    return (
        text
        + "\n  L1 sweep: "
        + "; ".join(
            f"omega {p['omega']:g}: peak |du/dt| {show(stat_of(p, 'peak_rate_u'), 1)}, peak e_y {show(stat_of(p, 'peak_e_y'), 3)}"
            for p in eff["points"]
        )
    )


def bounds_text(bounds: Sequence[str], mpc_horizon: float) -> str:
    """The report's sentence on the bounds: those of ``bounds`` it knows, each with what it is told ("" for none)."""
    told = {
        "oracle": "`oracle` (the perfect-knowledge canceller u = -K x - f, told of each switch at once)",
        "oracle-measured": "`oracle-measured` (the same told one sample late, as a measurement learns of a switch)",
        "mpc": f"`mpc` (receding horizon {mpc_horizon:g} s with a perfect model told at once: the bound "
        "on the information)",
        "mpc-measured": "`mpc-measured` (the same told one sample late: the measured limit, the limit a "
        "controller can reach; `x measured`)",
        "clairvoyant": "`clairvoyant` (the best input sequence knowing f and r over the whole run; RMS objective)",
    }
    named = [told[b] for b in ALL_BOUNDS if b in bounds]
    if not named:
        return ""
    listed = named[0] if len(named) == 1 else ", ".join(named[:-1]) + " and " + named[-1]
    return (
        f"Bounds: {listed}. "
        'The real setting samples every controller once per step (`sampling = "step"`), '
        "the ideal and limits settings at every solver stage."
    )


def render(
    campaign: Campaign,
    out: Path,
    *,
    campaign_file: str,
    digest: str,
    sweeps: Mapping[str, Any] | None = None,
    effort: Mapping[str, list[dict[str, Any]]] | None = None,
    timings: Mapping[str, Mapping[str, float]] | None = None,
    reused: Sequence[Mapping[str, Any]] = (),
) -> Path:
    """``out/report.md`` (and each case's files and figures) from the saved tables; ``reused``: the units
    taken from other campaigns' run folders (:meth:`lstmac.experiments.compare.CampaignRun.adopt`)."""
    from lstmac.experiments.gain_sweep import GainSweep

    lines = [
        f"# {campaign.title}",
        "",
        f"Campaign `{campaign_file}` (SHA-256 `{digest}`); `lstmac compare {campaign_file} --out DIR` makes this page.",
        "",
    ]
    if campaign.chain:
        seeds = sorted({s for c in campaign.chain for s in c.seeds})
        lines += [
            "Learned rows: the median over the models of the training seeds "
            f"{', '.join(map(str, seeds))}, each trained in the setting it runs in (the training chain: ideal, "
            "then limits warm-started from the ideal model of its seed, then real warm-started from the limits "
            "model; `lstmac.experiments.chain`).",
            "",
        ]
    else:
        lines += ["No learned rows: this campaign trains no compensator.", ""]
    said = bounds_text(campaign.bounds, campaign.mpc_horizon)
    if said:
        lines += [said, ""]
    for r in reused:
        rev = str(r.get("git_revision") or "unknown")[:7]
        made = f", made by `{r['campaign']}` (SHA-256 `{str(r.get('sha256'))[:8]}…`)" if r.get("campaign") else ""
        chains = list(r.get("trainings") or [])
        trained = (
            f"; the trained stages of {len(chains)} chain(s) ({', '.join(f'`{x}`' for x in chains)}), each taken "
            "back where its fingerprint is this campaign's"
            if chains
            else ""
        )
        lines += [
            f"Taken from `{r['folder']}` (`--reuse`): {r['units']} unit(s) of the peers' and the bounds' rows, "
            f"each on the same case and setting with the values this campaign gives it{trained}; computed there "
            f"at git revision `{rev}`{made}.",
            "",
        ]
    names = [c.name for c in campaign.case]
    gaps = gap_table(out, names)
    if gaps:
        lines += [
            "## The gap each setting leaves: the best peer against the measured limit",
            "",
            "Per run, the ratio of a controller's peak (and RMS) e_y to `mpc-measured`'s on the same schedule "
            "and run seed; its median and 90th percentile over the runs (the Monte Carlo cases: the "
            "bounds' subset). The best peer is the one of the lowest median peak ratio; the best learned "
            "row beside it where there is one.",
            "",
            *gaps,
            "",
        ]
    lines += against_peers(out, campaign)
    for plant in dict.fromkeys(c.plant for c in campaign.case):
        fixed = [c for c in campaign.case if c.plant == plant and not c.random]
        mc = [c for c in campaign.case if c.plant == plant and c.random]
        if not fixed or not mc:
            continue
        large = max(fixed, key=lambda c: c.scale)
        for setting in ("limits", "real"):
            table = headline(out, setting, large_case=large.name, mc_case=mc[0].name, large_name=large.label)
            if table:
                lines += [
                    f"## {plant} in the {setting} setting, every controller (peak and RMS e_y, total variation of u; "
                    f"0-{large.duration:g} s on {large.label})",
                    "",
                    *table,
                    "",
                ]
    for setting, sw in (sweeps or {}).items():
        gs = GainSweep(sw["rates"], sw["rows"], sw["setting"], sw["schedule"], sw["oscillation_threshold"])
        lines += [f"## ANN high-gain sweep ({setting})", "", gs.to_markdown(), ""]
    for case in campaign.case:
        for stem, what in (("benchmark", ""), ("refs", " with the bounds")):
            per = results(out / case.name, stem)
            if not per:
                continue
            ordered = list(per.values())
            sub = out / case.name / ("refs" if stem == "refs" else "")
            save_benchmark(ordered, sub, run_json=False)
            lines += [f"## {case.name}{what}: {ordered[0].plant}, {ordered[0].schedule}", ""]
            lines += compact_table(ordered) + [""]
            for res in ordered:
                secs = sum(c.seconds for c in res.controllers)
                lines += [
                    f"### {res.setting} ({res.n} run(s) per controller, {secs:.0f} s)",
                    "",
                    res.table_markdown(),
                    "",
                ]
    if effort and campaign.effort is not None:
        ecase = next(c for c in campaign.case if c.name == campaign.effort.case)
        lines += [f"## The best learned row against L1 at the same peak |du/dt| ({ecase.plant} {ecase.label})", ""]
        by_setting = {s: r.summary() for s, r in results(out / ecase.name).items()}
        for setting, points in effort.items():
            points = sorted(points, key=lambda p: p["omega"])
            rows = by_setting.get(setting, [])
            learned = [r for r in rows if is_learned_row(r["controller"])]
            oracle = next((r for r in rows if r["controller"] == "oracle"), None)
            if oracle is None:
                continue
            for row in sorted(learned, key=lambda r: stat_of(r, "peak_e_y")):
                lines.append(
                    effort_text(setting, row, oracle, {"points": points, "target_dudt": stat_of(row, "peak_rate_u")})
                )
        lines.append("")
    lines += training_cost(out, campaign)
    if timings:
        lines += timing_lines(timings)
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def timing_lines(timings: Mapping[str, Mapping[str, float]]) -> list[str]:
    """The report's "Wall time" section (``compare``'s ``timings``, summed over the runs that made the
    folder): per unit type (row, pick, bound, ...) the units run, their seconds and how much of them went
    to compiling; then each stage's wall seconds and their sum."""
    lines = [
        "## Wall time",
        "",
        "Summed over the runs that made this folder, each saving its seconds as each unit finishes (a run "
        "killed mid-stage keeps its finished units' seconds and its stage's wall time up to its last finished "
        "unit; its resumed run adds the units it ran).  Per unit "
        "type: the units' own seconds, and of them the compile time (JAX's compile events: tracing, lowering "
        "to MLIR, XLA's compilation or the read from the compilation cache `DIR/jax-cache/`).  Per stage: "
        "its wall time.",
        "",
        "| part | units | seconds | tracing s | lowering s | XLA compile s | cache hits | compile s saved by the cache |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    kinds = {k: t for k, t in timings.items() if "units" in t}
    stages = {k: t for k, t in timings.items() if "units" not in t}
    total: dict[str, float] = {}
    for name, t in kinds.items():
        for k, v in t.items():
            total[k] = total.get(k, 0.0) + v
        lines.append(
            f"| {name} | {t['units']:.0f} | {t.get('seconds', 0.0):.0f} | {t.get('trace', 0.0):.0f} | "
            f"{t.get('lower', 0.0):.0f} | {t.get('compile', 0.0):.0f} | {t.get('cache_hits', 0.0):.0f} | "
            f"{t.get('saved', 0.0):.0f} |"
        )
    if kinds:
        lines.append(
            f"| all units | {total['units']:.0f} | {total.get('seconds', 0.0):.0f} | {total.get('trace', 0.0):.0f} | "
            f"{total.get('lower', 0.0):.0f} | {total.get('compile', 0.0):.0f} | {total.get('cache_hits', 0.0):.0f} | "
            f"{total.get('saved', 0.0):.0f} |"
        )
    for name, t in stages.items():
        lines.append(f"| {name} (wall) | | {t.get('wall', 0.0):.0f} | | | | | |")
    if stages:
        lines.append(f"| total wall | | {sum(t.get('wall', 0.0) for t in stages.values()):.0f} | | | | | |")
    return [*lines, ""]
