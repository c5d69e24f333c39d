"""What accuracy costs in time, for the DEM (``granflow accuracy STUDY.toml``).

A study TOML names a base experiment spec (and profile), the point to measure (size index and
sweep value), the reference settings (the most accurate ones), and knobs: each knob is one
spec key with the values to try, the other keys staying at the reference.  Every setting is
one DEM point (:func:`granflow.runner.run.run_point`); its error is |mu_wall - mu_wall_ref| with the
combined error bar sqrt(err^2 + err_ref^2), so a difference within noise is not taken for a
bias (the table flags |error| < 2 sigma as "noise").  The wall time is the point's engine time.

Outputs in the study folder: ``accuracy.json``, ``accuracy.csv``, ``accuracy.md`` (a table)
and ``accuracy.png`` (error against wall time, one point per setting, Pareto front marked).

Example (experiments/accuracy_planar.toml)::

    [study]
    spec = "planar_shear.toml"
    profile = "quick"
    size = 0
    value = 0.1
    metric = "mu_wall"               # or "I", "mu_bulk", ... any number of the point result
    [reference]
    "run.dt_over_tau_c" = 0.01
    [[knob]]
    key = "run.dt_over_tau_c"
    values = [0.02, 0.05, 0.1]
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from granflow.runner.run import run_point
from granflow.spec import load_spec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class StudyError(ValueError):
    """A bad study file: names the key and what is allowed."""


def load_study(path) -> dict:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise StudyError(f"{path}: no such study file") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    st = raw.get("study")
    if not isinstance(st, dict) or "spec" not in st:
        raise StudyError(f"{path}: missing [study] table with key study.spec (the base spec)")
    knobs = raw.get("knob", [])
    if not isinstance(knobs, list) or not knobs:
        raise StudyError(f"{path}: needs at least one [[knob]] with key and values")
    for k, kn in enumerate(knobs):
        if "key" not in kn or not isinstance(kn.get("values"), list) or not kn["values"]:
            raise StudyError(f"{path}: knob[{k}] needs key = \"section.name\" and a non-empty "
                             f"values list, got {kn}")
    spec_path = (path.parent / st["spec"]).resolve()
    return {"path": path, "spec": spec_path, "profile": st.get("profile"),
            "size": int(st.get("size", 0)), "value": st.get("value"),
            "metric": st.get("metric", "mu_wall"), "reference": dict(raw.get("reference", {})),
            "knobs": knobs, "repeats": int(st.get("repeats", 1))}


def settings(study: dict) -> list[dict]:
    """The reference, then one setting per knob value (reference values elsewhere)."""
    ref = dict(study["reference"])
    out = [{"name": "reference", "overrides": ref}]
    for kn in study["knobs"]:
        for v in kn["values"]:
            ov = dict(ref)
            ov[kn["key"]] = v
            label = kn.get("label", kn["key"].split(".")[-1])
            out.append({"name": f"{label}={v}", "knob": kn["key"], "knob_value": v,
                        "overrides": ov})
    return out


def run_study(study: dict, out_dir, say=print) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    prev = _load_partial(out_dir)
    for s in settings(study):
        key = json.dumps(s["overrides"], sort_keys=True)
        if key in prev:                         # a study survives interruption
            rows.append(prev[key])
            continue
        spec = load_spec(study["spec"], profile=study["profile"], overrides=s["overrides"])
        t0 = time.perf_counter()
        res = run_point(spec, size=study["size"], value=study["value"]).result()
        wall = time.perf_counter() - t0
        m = study["metric"]
        row = {"name": s["name"], "knob": s.get("knob"), "knob_value": s.get("knob_value"),
               "overrides": s["overrides"], "metric": m, "value": res[m],
               "err": res.get(m + "_err", math.nan), "seconds": wall,
               "engine_seconds": res["seconds"], "steps": res["steps"],
               "grain_steps": res["steps"] * res["n_total"]}
        rows.append(row)
        prev[key] = row
        _save_partial(out_dir, prev)
        say(f"{s['name']:>28s}: {m} = {row['value']:.4f} +- {row['err']:.4f} "
            f"({wall:.1f} s)")
    ref = rows[0]
    for r in rows:
        r["error"] = abs(r["value"] - ref["value"])
        r["sigma"] = math.sqrt(r["err"] ** 2 + ref["err"] ** 2) if r is not ref else r["err"]
        r["significant"] = bool(r is not ref and r["error"] > 2.0 * r["sigma"])
    front = pareto([(r["seconds"], r["error"]) for r in rows])
    for k, r in enumerate(rows):
        r["pareto"] = k in front
    res = {"study": str(study["path"]), "spec": str(study["spec"]),
           "profile": study["profile"], "metric": study["metric"], "rows": rows}
    (out_dir / "accuracy.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
    (out_dir / "accuracy.md").write_text(format_table(res))
    _csv(out_dir / "accuracy.csv", rows)
    from granflow.plots.accuracy import plot_accuracy

    plot_accuracy(res, out_dir / "accuracy.png")
    return res


def pareto(points) -> set[int]:
    """Indices of the points not dominated in (time, error): nothing both faster and better."""
    idx = set()
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e)
                   for j, (t2, e2) in enumerate(points) if j != i):
            idx.add(i)
    return idx


def format_table(res: dict) -> str:
    m = res["metric"]
    lines = [f"| setting | {m} | +- | error vs reference | 2 sigma | wall s | Pareto |",
             "|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        note = "" if r["name"] == "reference" else ("bias" if r["significant"] else "noise")
        lines.append(f"| {r['name']} | {r['value']:.4f} | {r['err']:.4f} | {r['error']:.4f} "
                     f"{note} | {2 * r['sigma']:.4f} | {r['seconds']:.1f} | "
                     f"{'*' if r['pareto'] else ''} |")
    return "\n".join(lines) + "\n"


def _csv(path: Path, rows) -> None:
    keys = ["name", "knob", "knob_value", "value", "err", "error", "sigma", "significant",
            "seconds", "engine_seconds", "steps", "grain_steps", "pareto"]
    with open(path, "w") as fh:
        fh.write(",".join(keys) + "\n")
        for r in rows:
            fh.write(",".join("" if r.get(k) is None else str(r.get(k)) for k in keys) + "\n")


def _load_partial(out_dir: Path) -> dict:
    p = out_dir / "accuracy.partial.json"
    if p.exists():
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError:
            return {}
    return {}


def _save_partial(out_dir: Path, prev: dict) -> None:
    tmp = out_dir / "accuracy.partial.json.tmp"
    tmp.write_text(json.dumps(prev, default=float))
    tmp.replace(out_dir / "accuracy.partial.json")
