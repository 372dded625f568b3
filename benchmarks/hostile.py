"""Run the hostile-user cases (benchmarks/hostile_cases.toml) as a user would, each a fresh ``lstmac``
process in an empty folder, check each ends as it must, and write the table of cases and messages:

    python benchmarks/hostile.py [--docs docs/hostile_cases.md] [--jobs 2] [--only WORDS]

A case passes when its command exits with the status it wants (2, a named error, unless it says
otherwise) within the time limit, prints no traceback, its message holds the words it wants (and none
of those it must not), the paths it names as absent do not exist afterwards and the files it names as
kept are unchanged.  The exit status is the number of failed cases (0: all pass).  The slow test tier
runs it (tests/test_hostile.py).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "benchmarks" / "hostile_cases.toml"
LIMIT_S = 300  # a command that runs longer hangs


def _noise(line: str) -> bool:
    """XLA's slow-compile banners and log lines (not lstmac's messages)."""
    s = line.strip()
    return not s or s.startswith(("E1", "W1", "I1", "****", "[Compiling module")) or "slow_operation_alarm" in s


def _run(argv: list[str], cwd: Path, extra_env: dict[str, str] | None = None) -> tuple[int | None, str]:
    cmd = [sys.executable, "-c", "from lstmac.cli import main; raise SystemExit(main())", *argv]
    env = {k: v for k, v in os.environ.items() if k != "LSTMAC_FAULT"}
    for k, v in (extra_env or {}).items():  # a path in the case's folder goes first (a module made missing)
        v = v.replace("{tmp}", str(cwd))
        env[k] = v + os.pathsep + env[k] if k == "PYTHONPATH" and env.get(k) else v
    try:
        done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=LIMIT_S, env=env)
    except subprocess.TimeoutExpired:
        return None, f"no end within {LIMIT_S} s"
    return done.returncode, "\n".join(ln for ln in (done.stderr + "\n" + done.stdout).splitlines() if not _noise(ln))


def _digest(path: Path) -> str | None:
    if not path.exists():
        return None
    if path.is_file():
        return hashlib.sha256(path.read_bytes()).hexdigest()
    return "folder"


def _message(out: str, rc: int | None, words: list[str]) -> str:
    lines = out.splitlines()
    if rc not in (0, None):
        errors = [ln for ln in lines if "error" in ln.lower()]
        line = errors[-1] if errors else (lines[-1] if lines else "")
        return line.split(": error: ", 1)[-1].strip()
    for w in words:
        hit = [ln for ln in lines if w in ln]
        if hit:
            return hit[0].strip()
    return "(ran to the end)" if rc == 0 else out.strip()


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """Run one case in a fresh folder: ``{"case", "rc", "message", "seconds", "problems"}``."""
    with tempfile.TemporaryDirectory(prefix="lstmac-hostile-") as tmp:
        cwd = Path(tmp)
        for name, text in case.get("files", {}).items():
            (cwd / name).parent.mkdir(parents=True, exist_ok=True)
            (cwd / name).write_text(text)
        env = case.get("env")
        problems = []
        for argv in case.get("before", []):
            rc, out = _run(argv, cwd)
            if rc != 0:
                problems.append(f"set-up `lstmac {' '.join(argv)}` exited {rc}: {out[-300:]}")
        for argv in case.get("before_fail", []):
            rc, out = _run(argv, cwd)
            if rc in (0, None) or "Traceback" in out:
                problems.append(f"the failing first command `lstmac {' '.join(argv)}` exited {rc}: {out[-300:]}")
        kept = {p: _digest(cwd / p) for p in case.get("kept", [])}
        t0 = time.perf_counter()
        rc, out = _run(case["argv"], cwd, env)
        seconds = time.perf_counter() - t0
        want = int(case.get("rc", 2))
        if rc != want:
            problems.append(f"exit status {rc}, wanted {want}")
        if "Traceback" in out:
            problems.append("a traceback")
        problems += [f"no {w!r} in the output" for w in case.get("words", []) if w not in out]
        problems += [f"{w!r} in the output" for w in case.get("unwanted", []) if w in out]
        problems += [f"{p} exists afterwards" for p in case.get("absent", []) if (cwd / p).exists()]
        problems += [f"{p} changed or went" for p, d in kept.items() if d is None or _digest(cwd / p) != d]
        return {
            "case": case,
            "rc": rc,
            "message": _message(out, rc, case.get("words", [])),
            "seconds": seconds,
            "problems": problems,
        }


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render(results: list[dict[str, Any]], tested: list[dict[str, Any]] = ()) -> str:  # type: ignore[assignment]
    """docs/hostile_cases.md: the count per surface, then every case with its command and message."""
    surfaces: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        surfaces.setdefault(r["case"]["surface"], []).append(r)
    lines = [
        "<!-- generated by: python benchmarks/hostile.py --docs docs/hostile_cases.md -->",
        "# Hostile-user cases",
        "",
        "Each case is run as a user would: a fresh `lstmac` process in an empty folder (the set-up commands "
        "first). It passes when the command ends with the exit status it wants (2: a named error; 0: a correct "
        f"result) within {LIMIT_S} s, prints no traceback, its message holds the words the case wants, and the "
        "folders it must not leave do not exist afterwards (the files it must keep are unchanged). The cases: "
        "`benchmarks/hostile_cases.toml`; the slow test tier runs them (`tests/test_hostile.py`).",
        "",
        "| surface | cases | pass |",
        "| --- | --- | --- |",
    ]
    for s, rs in surfaces.items():
        lines.append(f"| {s} | {len(rs)} | {sum(not r['problems'] for r in rs)} |")
    lines.append(f"| all | {len(results)} | {sum(not r['problems'] for r in results)} |")
    if tested:
        lines += [
            "",
            "## Checked by a unit test alone",
            "",
            "Cases that need a running Dask scheduler or a stalled job, set up inside the test itself.",
            "",
            "| surface | case | class | message | test |",
            "| --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {t['surface']} | {_cell(t['name'])} | {t['class']} | {_cell(t['message'])} | `{t['test']}` |"
            for t in tested
        ]
    for s, rs in surfaces.items():
        lines += [
            "",
            f"## {s}",
            "",
            "| case | class | command | exit | message now | test |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for r in rs:
            c = r["case"]
            cmd = "lstmac " + " ".join(a if " " not in a else f"'{a}'" for a in c["argv"])
            first = [*c.get("before", []), *c.get("before_fail", [])]
            if first:
                cmd = "; ".join("lstmac " + " ".join(a) for a in first) + "; then " + cmd
            status = str(r["rc"]) + ("" if not r["problems"] else " **FAILS: " + "; ".join(r["problems"]) + "**")
            test = f"`{c['test']}`" if c.get("test") else ""
            lines.append(
                f"| {_cell(c['name'])} | {c['class']} | `{_cell(cmd)}` | {_cell(status)} | {_cell(r['message'])} | {test} |"
            )
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--docs", type=Path, help="write the table here (docs/hostile_cases.md)")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    ap.add_argument("--only", help="run only the cases whose name holds these words")
    args = ap.parse_args()
    data = tomllib.loads(CASES.read_text())
    cases = data["case"]
    if args.only:
        cases = [c for c in cases if args.only in c["name"]]
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        results = list(pool.map(run_case, cases))
    for r in results:
        mark = "ok  " if not r["problems"] else "FAIL"
        print(f"{mark} {r['seconds']:5.1f} s  [{r['case']['surface']}] {r['case']['name']}: {r['message'][:140]}")
        for p in r["problems"]:
            print(f"       {p}")
    failed = sum(bool(r["problems"]) for r in results)
    print(f"{len(results) - failed} of {len(results)} cases pass")
    if args.docs is not None:
        from lstmac.store.io import atomic_write_text

        atomic_write_text(args.docs, render(results, data.get("tested", [])))
    return failed


if __name__ == "__main__":
    raise SystemExit(main())
