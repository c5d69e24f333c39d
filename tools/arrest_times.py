"""Waiting times of the chute's arrest, read from a run's run.log (section 4.3's criteria).

For every target (point) of a gravity-driven run it reads the thermo rows (the last copy of a
row wins where a --resume computed rows again), and reports in sqrt(m/P_wall):

* ``t_arrest``: when the packing came to rest for good -- the start of the last stretch of
  rows whose E_kin stays below ``run.ekin_arrest`` (1e-7 P_wall d^2) to the end, counted from
  the start of the target's run (after its prelude); "-" if it never did;
* ``restarts``: quiescent stretches (E_kin below the criterion for at least one row) that
  ended in motion again, and ``longest_quiet_before_restart``: the longest of them -- what a
  confirmation time has to outlast for "arrested" to be final;
* the same two for the median-filtered E_kin (width ``run.median_filter_width`` rows,
  section 4.3) and for rearrangements (rows with no neighbour-list rebuild);
* the outcome of section 4.3 over the averaging window (flowing / intermittent / arrested).

    python tools/arrest_times.py RUN_DIR [--json OUT.json]

The adaptive protocol's arrest confirmation (granflow.runner.dem_point) must be longer than
every ``longest_quiet_before_restart`` measured near the bounds.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

ROW = re.compile(r"^(\S+)\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\d+)\s+\S+$")
START = re.compile(r"^# (\S+): (?:start|resumed from).*?size ([0-9.eE+-]+), value ([0-9.eE+-]+).*?\((\d+) prelude, "
                   r"(\d+) steady, (\d+) averaging\).*?dt ([0-9.eE+-]+), a row every (\d+) steps")
UNITS = re.compile(r"times t in d sqrt\(rho_s/P_wall\) \(= ([0-9.]+) sqrt\(m/P_wall\)")
SPEC = re.compile(r"^(ekin_arrest|ekin_flow|median_filter_width) = ([0-9.eE+-]+)$")


def read_log(path: Path) -> tuple[dict, dict, float, dict]:
    """({point: {step: row}}, {point: plan}, t_unit, {spec key: value}) of a run.log."""
    rows: dict = {}
    plans: dict = {}
    spec: dict = {}
    unit = 1.0
    for line in path.read_text().splitlines():
        m = ROW.match(line)
        if m and m.group(1) != "point":
            pid = m.group(1)
            step = int(m.group(2))
            rows.setdefault(pid, {})[step] = (float(m.group(3)), float(m.group(7)),
                                             int(m.group(9)))
            continue
        m = START.match(line)
        if m:
            g = m.groups()
            plans[g[0]] = {"size": float(g[1]), "value": float(g[2]), "prelude": int(g[3]),
                           "steady": int(g[4]), "average": int(g[5]), "dt": float(g[6]),
                           "every": int(g[7])}
            continue
        m = UNITS.search(line)
        if m:
            unit = float(m.group(1))
            continue
        m = SPEC.match(line)
        if m:
            spec[m.group(1)] = float(m.group(2))
    return rows, plans, unit, spec


def quiet_stretches(quiet: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges of consecutive True values."""
    out, start = [], None
    for i, q in enumerate(quiet):
        if q and start is None:
            start = i
        elif not q and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(quiet)))
    return out


def waiting_times(t: np.ndarray, quiet: np.ndarray, dt_row: float) -> dict:
    """When the last quiet stretch (to the end) began, and the quiet stretches that ended."""
    runs = quiet_stretches(quiet)
    final = runs[-1] if runs and runs[-1][1] == len(quiet) else None
    ended = [r for r in runs if r is not final]
    longest = max(((b - a) * dt_row for a, b in ended), default=0.0)
    return {"t_arrest": None if final is None else float(t[final[0]] - dt_row),
            "restarts": len(ended), "longest_quiet_before_restart": longest}


def analyse(run_dir: Path) -> list[dict]:
    from granflow.analysis.thresholds import median_filter, target_state

    rows, plans, unit, spec = read_log(run_dir / "run.log")
    arrest = spec.get("ekin_arrest", 1e-7)
    flow = spec.get("ekin_flow", 1e-2)
    width = int(spec.get("median_filter_width", 1))
    out = []
    order = {p: (pl["size"], pl["value"]) for p, pl in plans.items()}
    for pid in sorted(rows, key=lambda p: order.get(p, (math.inf, math.inf))):
        pl = plans.get(pid)
        if pl is None:
            continue
        steps = np.array(sorted(rows[pid]))
        if steps[-1] < pl["prelude"] + pl["steady"] + pl["average"]:
            continue                                       # not finished
        t = np.array([rows[pid][s][0] for s in steps]) / unit
        ek = np.array([rows[pid][s][1] for s in steps])
        rebuilds = np.array([rows[pid][s][2] for s in steps])
        t0 = pl["prelude"] * pl["dt"] / unit
        dt_row = pl["every"] * pl["dt"] / unit
        avg = steps > pl["prelude"] + pl["steady"]
        ek_avg = ek[avg]
        state = target_state(float(np.mean(ek_avg)), float(np.mean(median_filter(ek_avg, width))),
                             flow, arrest)
        rec = {"point": pid, "size": pl["size"], "G": pl["value"], "outcome": state, "rows": int(steps.size),
               "window": float((pl["steady"] + pl["average"]) * pl["dt"] / unit)}
        for name, quiet in (("raw", ek < arrest), ("filtered", median_filter(ek, width) < arrest),
                            ("no_rebuild", rebuilds == 0)):
            w = waiting_times(t - t0, quiet, dt_row)
            rec[name] = w
        out.append(rec)
    return out


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.0f}"


def table(recs: list[dict]) -> str:
    lines = ["| size | G | outcome | t_arrest raw | filtered | no rebuild | restarts raw / filtered / "
             "no rebuild | longest quiet before a restart raw / filtered / no rebuild |",
             "|---|---|---|---|---|---|---|---|"]
    for r in recs:
        w = [r[k] for k in ("raw", "filtered", "no_rebuild")]
        lines.append(f"| {r['size']:g} | {r['G']:.4g} | {r['outcome']} | " + " | ".join(_fmt(x['t_arrest']) for x in w)
                     + " | " + " / ".join(str(x["restarts"]) for x in w) + " | "
                     + " / ".join(_fmt(x["longest_quiet_before_restart"]) for x in w) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--json", type=Path, default=None, help="also write the records here")
    a = ap.parse_args(argv)
    if not (a.run_dir / "run.log").is_file():
        print(f"error: {a.run_dir / 'run.log'} does not exist", file=sys.stderr)
        return 2
    recs = analyse(a.run_dir)
    print("times in sqrt(m/P_wall), from the start of each target's windows; "
          f"{len(recs)} finished targets")
    print(table(recs))
    if a.json:
        a.json.write_text(json.dumps(recs, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
