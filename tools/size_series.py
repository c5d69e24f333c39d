"""The size series of the paper (Figs. 2b-d, 3b-d, 4b): committed data, redrawn by one command.

The data are small files in the repository (``docs/data/size_series/<config>.json`` and its
CSV tables), collected from finished run folders; the figures and the verdict table are drawn
from those files alone (the NGF lines are computed: the analytic roots of eqs. (12), (16),
(21) with the data's mu_s and A, and the cell's NGF flow curves and profiles that the run
stored), so no run store is needed to redraw them::

    python tools/size_series.py collect planar_gravity runs/planar_gravity-paper1 runs/planar_gravity-paper_sizes
    python tools/size_series.py figures            # docs/figures/size_series_*.png
    python tools/size_series.py table              # the verdicts, as docs/validation.md shows them
    python tools/size_series.py docs               # both, into docs/figures and docs/validation.md

``collect`` keeps, per size: the threshold (or the chute's bounds) with its error and
message, the NGF threshold in the cell as simulated and the paper's root, the flow curve
with each point's stop reason, first-layer speed (the wall slip) and cost, the NGF flow curve
of the cell, the slowest point's velocity and mu profiles with NGF's, the run's cost, and
where it came from (the commit and command that computed the points, every resume of the
run and the commit whose analysis wrote its results, the profile and overrides).  A size already in
the file is replaced by the newer run's.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "size_series"
FIGURES = ROOT / "docs" / "figures"

#: per configuration: the paper's figures of the series, and the sizes' name
FIGS = {"planar_gravity": ("2b", "2c", "2d", "ell/d"), "annular": ("3b", "3c", "3d", "R/d"),
        "chute": (None, "4b", None, "W/d")}
#: the acceptance of a boundary-driven size: |DEM - NGF in the cell| <= max(ABS, SIGMAS err)
AGREE_ABS, AGREE_SIGMAS = 0.02, 2.0
#: a chute width agrees when the cell's NGF threshold lies within this of [lower, upper]
BAND_TOL = 0.02

POINT_KEYS = ("id", "v_tilde", "value", "mu_wall", "mu_wall_err", "P_meas_rel_dev", "steady",
              "stopped", "grain_steps", "seconds", "steps", "dt", "n_grains", "warm_start",
              "ekin", "ekin_filtered", "ngf_cell_mu_wall", "ngf_cell_v_first_over_v_wall",
              "packing", "seed", "fixed_grain_steps")


def _sessions(run: Path) -> list[dict]:
    """Each start and resume of the run, from run.log's headers: when, the command, the git
    revision (the first computed the points; a resume reduces them again with its code)."""
    log = run / "run.log"
    out: list[dict] = []
    if not log.exists():
        return out
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith("granflow run.log ("):
            out.append({"header": line[len("granflow run.log ("):].rstrip(")")})
        elif out and line.startswith("command:") and "command" not in out[-1]:
            out[-1]["command"] = line.split(":", 1)[1].strip()
        elif out and line.startswith("versions:") and "git" not in out[-1]:
            git = [w for w in line.split(", ") if w.startswith("git ")]
            out[-1]["git"] = git[0][4:] if git else None
    return out


def _first_layer(p: dict) -> float | None:
    w = p.get("walls") or {}
    return w.get("v_first_top_over_v_wall", w.get("v_first_over_v_wall"))


def sizes_of_run(run: Path) -> tuple[dict, list[dict]]:
    """(header, one entry per size) of a finished run folder's results.json."""
    res = json.loads((run / "results.json").read_text())
    cfg = res["config"]
    soft = res.get("software") or {}
    sessions = _sessions(run)
    first = sessions[0] if sessions else {}
    source = {"run": run.name, "profile": res.get("profile"), "overrides": res.get("overrides"),
              "git_revision": first.get("git"), "command": first.get("command"),
              "analysis_git_revision": soft.get("git_revision"), "sessions": sessions,
              "versions": {k: v for k, v in (soft.get("versions") or {}).items()
                           if k in ("granflow", "taichi", "numpy")}}
    ngf = res.get("ngf") or {}
    header = {"config": cfg, "mu_s": ngf.get("mu_s"), "b": ngf.get("b"), "A": ngf.get("A")}
    cell = {float(c["size"]): c for c in res.get("ngf_cell") or []}
    prof = {float(p["size"]): p for p in res.get("profiles") or []}
    curves = {float(c["size"]): c for c in res.get("flow_curves") or []}
    out = []
    for t in res.get("thresholds") or []:
        size = float(t["size"])
        pts = [p for p in res.get("points") or [] if float(p["size"]) == size
               and not p.get("superseded_by")]
        points = []
        for p in sorted(pts, key=lambda p: p.get("value", 0.0)):
            row = {k: p.get(k) for k in POINT_KEYS if k in p}
            row["v_first_over_v_wall"] = _first_layer(p)
            points.append(row)
        c = cell.get(size) or {}
        pr = dict(prof.get(size) or {})
        if pr and c.get("profile"):
            pr["ngf_x"], pr["ngf_v"] = c["profile"].get("x"), c["profile"].get("v")
        if pr:
            p = next((q for q in pts if q.get("id") == pr.get("point")), {})
            pr["v_first"], pr["ngf_v_first"] = _first_layer(p), p.get(
                "ngf_cell_v_first_over_v_wall")
        out.append({
            "size": size,
            "threshold": {k: v for k, v in t.items() if not isinstance(v, (list, dict))},
            # (a chute's: each packing's bounds, every target run's outcome, stop and cost)
            **({"packings": t["packings"], "target_runs": t["target_runs"]}
               if "target_runs" in t else {}),
            "ngf_cell": {"mu_wall": c.get("mu_wall_cell", t.get("ngf_mu_wall_cell")),
                         "cell": c.get("cell") or t.get("ngf_cell"),
                         "flow_curve": [q for q in c.get("flow_curve") or []
                                        if q.get("v_tilde")]},
            "ngf_root": t.get("ngf_mu_wall"),
            "flow_curve": curves.get(size),
            "points": points,
            "profile": pr or None,
            "cost": {"grain_steps": sum(float(p.get("grain_steps") or 0) for p in pts),
                     "seconds": sum(float(p.get("seconds") or 0) for p in pts),
                     "points": len(pts)},
            "source": source,
        })
    return header, out


def collect(config: str, runs: list[Path], data: Path = DATA) -> Path:
    data.mkdir(parents=True, exist_ok=True)
    path = data / f"{config}.json"
    doc = json.loads(path.read_text()) if path.exists() else {"config": config, "sizes": []}
    by_size = {float(s["size"]): s for s in doc["sizes"]}
    for run in runs:
        header, sizes = sizes_of_run(Path(run))
        if header["config"] != config:
            sys.exit(f"{run}: a {header['config']} run, not {config}")
        for k in ("mu_s", "b", "A"):
            if doc.get(k) not in (None, header[k]):
                sys.exit(f"{run}: NGF {k} = {header[k]} where the data have {doc[k]}")
            doc[k] = header[k]
        for s in sizes:
            by_size[s["size"]] = s
    doc["sizes"] = [by_size[k] for k in sorted(by_size)]
    path.write_text(json.dumps(doc, indent=1) + "\n")
    _tables(doc, data)
    return path


def _tables(doc: dict, data: Path) -> None:
    cfg = doc["config"]
    with open(data / f"{cfg}_thresholds.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["size", "mu_wall", "mu_wall_err", "mu_wall_lower", "mu_wall_upper",
                    "plateau_reached", "ngf_cell", "ngf_root", "grain_steps", "seconds",
                    "git_revision", "command"])
        for s in doc["sizes"]:
            t = s["threshold"]
            w.writerow([s["size"], t.get("mu_wall"), t.get("mu_wall_err"),
                        t.get("mu_wall_lower"), t.get("mu_wall_upper"),
                        t.get("plateau_reached"), s["ngf_cell"]["mu_wall"], s["ngf_root"],
                        s["cost"]["grain_steps"], s["cost"]["seconds"],
                        s["source"]["git_revision"], s["source"]["command"]])
    with open(data / f"{cfg}_points.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        keys = ["id", "value", "mu_wall", "mu_wall_err", "ngf_cell_mu_wall",
                "v_first_over_v_wall", "ngf_cell_v_first_over_v_wall", "steady",
                "grain_steps", "seconds"]
        w.writerow(["size"] + keys + ["stopped"])
        for s in doc["sizes"]:
            for p in s["points"]:
                st = p.get("stopped")
                w.writerow([s["size"]] + [p.get(k) for k in keys]
                           + [";".join(f"{a}={b}" for a, b in st.items())
                              if isinstance(st, dict) else st])


# ----------------------------------------------------------------------------- verdicts
def verdict(config: str, s: dict, ngf_cell: float | None = None) -> dict:
    """One size's comparison with NGF in the cell (``ngf_cell``: recomputed, else the
    stored value): {"agrees": bool | None, "diff": ..., "allowed": ..., "text": ...}."""
    t = s["threshold"]
    n = s["ngf_cell"]["mu_wall"] if ngf_cell is None else ngf_cell
    if config == "chute":
        # both the cell's NGF threshold and the paper's root within BAND_TOL of the band
        lo, hi = t.get("mu_wall_lower"), t.get("mu_wall_upper")
        root = s.get("ngf_root")
        if lo is None or hi is None or n is None:
            return {"agrees": None, "text": "bounds not measured"}
        offs = [max(lo - x, x - hi, 0.0) for x in (n, root) if x is not None]
        off = max(offs)

        def where(x, o):
            return "inside" if o == 0 else f"{o:.3f} outside"
        text = f"cell's NGF {where(n, offs[0])}" + (
            f", root {where(root, offs[1])}" if len(offs) > 1 else "")
        return {"agrees": off <= BAND_TOL, "diff": off, "allowed": BAND_TOL, "text": text}
    if t.get("mu_wall") is None or n is None:
        return {"agrees": None, "text": "plateau not reached: " + str(t.get("message"))}
    d = t["mu_wall"] - n
    allowed = max(AGREE_ABS, AGREE_SIGMAS * t["mu_wall_err"])
    return {"agrees": abs(d) <= allowed, "diff": d, "allowed": allowed,
            "text": f"{d:+.3f} ({abs(d) / t['mu_wall_err']:.1f} error bars; allowed "
                    f"{allowed:.3f})"}


def gaps(config: str, sizes: list[dict]) -> list[dict]:
    """Each thinner size against the next larger: the DEM gap and NGF's (in the cells)."""
    out = []
    for a, b in zip(sizes, sizes[1:]):
        ta, tb = a["threshold"], b["threshold"]
        na, nb = a["ngf_cell"]["mu_wall"], b["ngf_cell"]["mu_wall"]
        row = {"sizes": (a["size"], b["size"]), "ngf_gap": (na - nb) if None not in (na, nb)
               else None}
        if config == "chute":
            lo, hi = ta.get("mu_wall_lower"), tb.get("mu_wall_upper")
            row["stronger"] = None if None in (lo, hi) else lo > hi
        elif None not in (ta.get("mu_wall"), tb.get("mu_wall")):
            g = ta["mu_wall"] - tb["mu_wall"]
            e = math.hypot(ta["mu_wall_err"], tb["mu_wall_err"])
            row.update(dem_gap=g, dem_gap_err=e, stronger=g > 2 * e)
        out.append(row)
    return out


def table(data: Path = DATA) -> str:
    lines = []
    for cfg in FIGS:
        path = data / f"{cfg}.json"
        if not path.exists():
            continue
        doc = json.loads(path.read_text())
        name = FIGS[cfg][3]
        lines += [f"### {cfg}", "",
                  f"| {name} | DEM | NGF, this cell | NGF, paper's root | first layer / wall "
                  f"(NGF), slowest point | DEM - NGF | verdict | cost (grain-steps, s) |",
                  "|---|---|---|---|---|---|---|---|"]
        for s in doc["sizes"]:
            t, v = s["threshold"], verdict(cfg, s)
            dem = (f"[{t['mu_wall_lower']:.3f} +- {t.get('mu_wall_lower_err') or 0:.3f}, "
                   f"{t['mu_wall_upper']:.3f} +- {t.get('mu_wall_upper_err') or 0:.3f}]"
                   if cfg == "chute"
                   and t.get("mu_wall_lower") is not None and t.get("mu_wall_upper") is not None
                   else f"{t['mu_wall']:.3f} +- {t['mu_wall_err']:.3f}" if t.get("mu_wall")
                   is not None else f"<= {t.get('mu_wall_upper_bound') or float('nan'):.3f} "
                   "(not reached)")
            slow = s["points"][0] if s["points"] else {}
            fl = slow.get("v_first_over_v_wall")
            nfl = slow.get("ngf_cell_v_first_over_v_wall")
            first = (f"{fl:.2f} ({nfl:.2f})" if fl is not None and nfl is not None
                     else "-")
            ok = {True: "agrees", False: "**disagrees**", None: "-"}[v["agrees"]]
            n = s["ngf_cell"]["mu_wall"]
            lines.append(f"| {s['size']:g} | {dem} | {n:.3f} | {s['ngf_root']:.3f} | {first} | "
                         f"{v['text']} | {ok} | {s['cost']['grain_steps']:.2e}, "
                         f"{s['cost']['seconds']:.0f} |")
        lines.append("")
        for g in gaps(cfg, doc["sizes"]):
            a, b = g["sizes"]
            if "dem_gap" in g:
                lines.append(f"- {name} {a:g} vs {b:g}: DEM gap {g['dem_gap']:+.3f} +- "
                             f"{g['dem_gap_err']:.3f}, NGF (cells) {g['ngf_gap']:+.3f}; "
                             f"thinner stronger beyond 2 combined error bars: "
                             f"{'yes' if g['stronger'] else 'no'}")
            elif g.get("stronger") is not None:
                lines.append(f"- {name} {a:g} vs {b:g}: thinner's lower bound above the "
                             f"thicker's upper: {'yes' if g['stronger'] else 'no'}")
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- figures
def figures(data: Path = DATA, out: Path = FIGURES) -> list[Path]:
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from granflow.ngf.thresholds import threshold_locus
    from granflow.plots import dem as P

    written = []
    out.mkdir(parents=True, exist_ok=True)
    for cfg, (fb, fc, fd, _) in FIGS.items():
        path = data / f"{cfg}.json"
        if not path.exists():
            continue
        doc = json.loads(path.read_text())
        sizes = doc["sizes"]
        lo = min(s["size"] for s in sizes) / 2
        hi = max(s["size"] for s in sizes) * 2
        grid = np.geomspace(max(lo, 4.0), hi, 80)
        locus = [{"size": t.size, "mu_wall": t.mu_wall}
                 for t in threshold_locus(cfg, grid, mu_s=doc["mu_s"], A=doc["A"])]
        ngf = {"locus": locus, "mu_s": doc["mu_s"], "A": doc["A"]}
        thresholds = [dict(s["threshold"], size=s["size"],
                           ngf_mu_wall_cell=s["ngf_cell"]["mu_wall"]) for s in sizes]
        f = out / f"size_series_{cfg}_fig{fc}.png"
        P.plot_dem_locus(cfg, thresholds, ngf, f)
        written.append(f)
        if fb:
            curves = [s["flow_curve"] for s in sizes if s.get("flow_curve")]
            cell = [{"size": s["size"], "flow_curve": s["ngf_cell"]["flow_curve"]}
                    for s in sizes]
            f = out / f"size_series_{cfg}_fig{fb}.png"
            P.plot_dem_flowcurves(cfg, curves, None, f, cell)
            written.append(f)
        if fd:
            prof = [s["profile"] for s in sizes if s.get("profile")]
            if prof:
                f = out / f"size_series_{cfg}_fig{fd}.png"
                P.plot_dem_profiles(cfg, prof, f)
                written.append(f)
    return written


# ----------------------------------------------------------------------------- one A
def fit_points(data: Path = DATA) -> list[dict]:
    """The reached thresholds of the committed data as granflow.analysis.fit.fit_A points
    (each with its cell as simulated; a chute width with both bounds: the band's middle and
    half-width, as granflow fit takes it)."""
    pts = []
    for cfg in FIGS:
        path = data / f"{cfg}.json"
        if not path.exists():
            continue
        for s in json.loads(path.read_text())["sizes"]:
            t = s["threshold"]
            mu, e = t.get("mu_wall"), t.get("mu_wall_err")
            if cfg == "chute" and None not in (t.get("mu_wall_lower"), t.get("mu_wall_upper")):
                lo, hi = t["mu_wall_lower"], t["mu_wall_upper"]
                mu, e = 0.5 * (lo + hi), max(0.5 * (hi - lo), t.get("mu_wall_lower_err") or 0.0,
                                             t.get("mu_wall_upper_err") or 0.0)
            if mu is None or not e:
                continue
            pt = {"config": cfg, "size": s["size"], "mu_wall": mu, "err": e}
            if isinstance(s["ngf_cell"].get("cell"), dict):
                pt["cell"] = dict(s["ngf_cell"]["cell"])
            pts.append(pt)
    return pts


def fit(data: Path = DATA, mu_s: float = 0.272) -> list[str]:
    """One A over every reached threshold of the data, and each configuration's own
    (granflow.analysis.fit.fit_A, mu_s fixed): lines as docs/validation.md quotes them."""
    sys.path.insert(0, str(ROOT))
    from granflow.analysis.fit import fit_A

    pts = fit_points(data)
    groups = [("all", pts)] + [(c, [p for p in pts if p["config"] == c]) for c in FIGS]
    out = []
    for name, g in groups:
        if not g:
            continue
        r = fit_A(g, mu_s=mu_s)
        A, sc = r["A"], r.get("A_scaled")
        lo, hi = A["ci95"]
        out.append(f"{name}: n = {len(g)}, A = {A['value']:.3f} +- {A['err']:.3f}, 95 % CI "
                   f"{lo:.3f} .. {hi:.3f}, chi^2/dof = {r['chi2']:.3g}/{r['dof']}"
                   + (f", scaled {sc['ci95'][0]:.3f} .. {sc['ci95'][1]:.3f}" if sc else ""))
    return out


VALIDATION = ROOT / "docs" / "validation.md"
BEGIN = "<!-- size-series tables: written by `python tools/size_series.py table` -->"
END = "<!-- end of the size-series tables -->"


def write_docs(data: Path = DATA, out: Path = FIGURES, page: Path = VALIDATION) -> list[Path]:
    """The figures, and the tables into docs/validation.md between its markers."""
    figs = figures(data, out)
    text = page.read_text()
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    page.write_text(text[:a] + "\n" + table(data).rstrip() + "\n" + text[b:])
    return figs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="add finished runs' sizes to the committed data")
    c.add_argument("config", choices=sorted(FIGS))
    c.add_argument("runs", nargs="+", type=Path)
    c.add_argument("--data", type=Path, default=DATA)
    f = sub.add_parser("figures", help="draw the paper's figures from the committed data")
    f.add_argument("--data", type=Path, default=DATA)
    f.add_argument("--out", type=Path, default=FIGURES)
    t = sub.add_parser("table", help="print the verdict table (markdown)")
    t.add_argument("--data", type=Path, default=DATA)
    ft = sub.add_parser("fit", help="one A over the committed thresholds, and per configuration")
    ft.add_argument("--data", type=Path, default=DATA)
    d = sub.add_parser("docs", help="the figures and docs/validation.md's tables, redrawn")
    d.add_argument("--data", type=Path, default=DATA)
    a = ap.parse_args(argv)
    if a.cmd == "collect":
        for r in a.runs:
            if not (r / "results.json").exists():
                sys.exit(f"{r}: no results.json (not a finished run folder)")
        print(collect(a.config, a.runs, a.data))
    elif a.cmd == "figures":
        for p in figures(a.data, a.out):
            print(p)
    elif a.cmd == "fit":
        for line in fit(a.data):
            print(line)
    elif a.cmd == "docs":
        for p in write_docs(a.data):
            print(p)
        print(VALIDATION)
    else:
        print(table(a.data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
