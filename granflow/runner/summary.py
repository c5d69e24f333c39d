"""What a finished run found, in words and a table: the end of ``granflow run`` and report.md.

Per size: the DEM threshold with its error (the plateau of a boundary-driven flow curve, the
chute's or inclined plane's bracket), the NGF threshold of the cell as simulated and the
paper's root (A of the spec), and how far apart they are in error bars; a size beyond the
acceptance max(:data:`AGREE_ABS`, :data:`AGREE_SIGMA` error bars) is flagged.  And the size
effect itself: each thinner system against the next larger.  Pure formatting of results.json dicts: no physics here.
"""

from __future__ import annotations

import math

from granflow.scenes.registry import configuration

#: DEM and NGF (in the cell) agree when |DEM - NGF| <= max(AGREE_ABS, AGREE_SIGMA error bars)
#: (docs/validation.md's acceptance); a size that does not is flagged
AGREE_ABS = 0.02
AGREE_SIGMA = 2.0



def _configuration(cfg):
    """The registered configuration of a results dict's ``config`` (None: not registered)."""
    try:
        return configuration(cfg)
    except ValueError:
        return None


def size_name(cfg) -> str:
    """What a configuration's size is, in plain text ("H/d", "R/d", ...; "size" if unknown)."""
    c = _configuration(cfg)
    return c.labels.size_name if c is not None else "size"


def _gravity_driven(cfg) -> bool:
    c = _configuration(cfg)
    return bool(c is not None and c.gravity_driven)


def _f(x, spec: str = ".3f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def threshold_rows(results: dict) -> list[dict]:
    """One row per size: DEM threshold or bracket, NGF cell and paper values, the gap."""
    cfg = results.get("config")
    rows = []
    for t in results.get("thresholds") or []:
        cell, paper = t.get("ngf_mu_wall_cell"), t.get("ngf_mu_wall")
        ref = cell if cell is not None else paper
        row = {"size": t["size"], "ngf_cell": cell, "ngf_paper": paper, "flag": False}
        if _gravity_driven(cfg):
            lo, hi = t.get("mu_wall_lower"), t.get("mu_wall_upper")
            if len(t.get("packings") or []) > 1:
                # (bounds pooled over packings: each with its error)
                row["dem"] = (f"[{_f(lo)} +- {_f(t.get('mu_wall_lower_err'))}, "
                              f"{_f(hi)} +- {_f(t.get('mu_wall_upper_err'))}]")
            else:
                row["dem"] = f"[{_f(lo)}, {_f(hi)}]"
            if ref is None or lo is None and hi is None:
                row["gap"] = "n/a"
            elif (lo is None or lo <= ref) and (hi is None or ref <= hi):
                row["gap"] = "NGF inside the bracket"
            else:
                side = "below" if lo is not None and ref < lo else "above"
                off = (lo - ref) if side == "below" else (ref - hi)
                # a chute agrees when NGF lies within AGREE_ABS of the band [lower, upper]
                row["flag"] = off > AGREE_ABS
                row["gap"] = (f"NGF {side} the bracket by {off:.3f}: "
                              f"{'differs' if row['flag'] else 'agrees'} (within {AGREE_ABS:g})")
            if t.get("consistent") is False:
                row["gap"] += "; " + t.get("message", "inconsistent targets")
                row["flag"] = True
        elif t.get("mu_wall") is None:
            ub = t.get("mu_wall_upper_bound")
            row["dem"] = f"not reached (<= {_f(ub)})"
            row["gap"] = t.get("message", "")
            row["flag"] = True
        else:
            mu, err = t["mu_wall"], t.get("mu_wall_err")
            row["dem"] = f"{_f(mu)} +- {_f(err)}"
            if ref is None:
                row["gap"] = "n/a"
            else:
                d = mu - ref
                n = abs(d) / err if err else math.inf
                ok = abs(d) <= max(AGREE_ABS, AGREE_SIGMA * (err or math.inf))
                row["gap"] = f"{d:+.3f} ({n:.1f} error bars): {'agrees' if ok else 'differs'}"
                row["flag"] = not ok
        rows.append(row)
    return rows


def end_of_run(results: dict, out_dir, files: list[str]) -> list[str]:
    """Lines printed when ``granflow run`` ends: the thresholds, mu(I), where things are."""
    cfg = results.get("config")
    ngf = results.get("ngf") or {}
    lines = []
    rows = threshold_rows(results)
    if rows:
        size = size_name(cfg)
        lines.append(f"flow thresholds (mu_wall; NGF with mu_s = {ngf.get('mu_s')}, "
                     f"A = {ngf.get('A')}):")
        lines.append(f"  {size:>7}  {'DEM':<24} {'NGF this cell':>13} {'NGF paper':>10}  "
                     "DEM - NGF (this cell)")
        for r in rows:
            lines.append(f"  {r['size']:>7g}  {r['dem']:<24} {_f(r['ngf_cell']):>13} "
                         f"{_f(r['ngf_paper']):>10}  {r['gap']}{'  <-- !' if r['flag'] else ''}")
    elif results.get("ngf", {}).get("thresholds") and "points" not in results:
        lines.append("NGF flow thresholds (no DEM run):")
        for t in ngf["thresholds"]:
            lines.append(f"  {t['size']:>7g}  {t['mu_wall']:.4f}")
    if results.get("mu_I"):
        mu_s, b = ngf.get("mu_s", 0.272), ngf.get("b", 1.168)
        lines.append(f"mu(I) (planar shear; the paper's fit mu_s + b I = {mu_s} + {b} I):")
        lines.append(f"  {'I':>7}  {'mu':<16} {'fit':>6}  DEM - fit")
        for p in results["mu_I"]:
            fit = mu_s + b * p["I"]
            n = abs(p["mu"] - fit) / p["mu_err"] if p.get("mu_err") else math.inf
            lines.append(f"  {p['I']:>7.4f}  {p['mu']:.4f} +- {p['mu_err']:.4f}  {fit:>6.4f}  "
                         f"{p['mu'] - fit:+.4f} ({n:.1f} error bars)")
    lines += size_effect_lines(results)
    cost = results.get("cost")
    if cost and cost.get("points"):
        lines.append(f"cost: {cost['points']} points, {cost['grain_steps']:.3g} grain-steps, "
                     f"{cost['wall_s']:.0f} s of point wall time")
        fixed = cost.get("fixed_grain_steps")
        if fixed and cost.get("grain_steps"):
            lines.append(f"      the fixed protocol (the same windows, no adaptive stops): "
                         f"{fixed:.3g} grain-steps, {fixed / cost['grain_steps']:.2f}x this run's")
    flagged = [r for r in rows if r["flag"]]
    if flagged:
        lines.append(f"{len(flagged)} size(s) marked <-- ! : DEM and NGF differ by more than "
                     f"max({AGREE_ABS:g}, {AGREE_SIGMA:g} error bars), or no threshold could be "
                     f"given (report.md says why)")
    lines.append(f"results: {out_dir}/results.json")
    if (results.get("points") or []):
        lines.append(f"report:  {out_dir}/report.md")
        lines.append(f"store:   {out_dir}/store.zarr   (granflow info / render / export)")
    pngs = sorted(f for f in files if f.endswith(".png"))
    if pngs:
        lines.append(f"figures: {out_dir}/ " + ", ".join(pngs))
    return lines


def size_effect_lines(results: dict) -> list[str]:
    """The paper's subject in one line per pair of neighbouring sizes: is the thinner system
    the stronger, beyond 2 combined error bars (boundary-driven), or with its lower bound above
    the thicker's upper bound (gravity-driven), and by how much NGF in the cells says."""
    ts = sorted((t for t in results.get("thresholds") or []), key=lambda t: t["size"])
    if len(ts) < 2:
        return []
    name = size_name(results.get("config"))
    out = []
    for a, b in zip(ts, ts[1:]):
        na, nb = a.get("ngf_mu_wall_cell"), b.get("ngf_mu_wall_cell")
        ngf = f"NGF in the cells: {na - nb:+.3f}" if None not in (na, nb) else "NGF: n/a"
        head = f"size effect, {name} {a['size']:g} vs {b['size']:g}:"
        if _gravity_driven(results.get("config")):
            lo, hi = a.get("mu_wall_lower"), b.get("mu_wall_upper")
            if None in (lo, hi):
                out.append(f"{head} not resolved (a bound is missing); {ngf}")
            else:
                word = "stronger" if lo > hi else "not resolved"
                out.append(f"{head} thinner {word} (its lower bound {lo:.3f} vs the thicker's "
                           f"upper {hi:.3f}); {ngf}")
            continue
        if a.get("mu_wall") is None or b.get("mu_wall") is None:
            out.append(f"{head} not resolved (a plateau was not reached); {ngf}")
            continue
        g = a["mu_wall"] - b["mu_wall"]
        e = math.hypot(a.get("mu_wall_err") or 0.0, b.get("mu_wall_err") or 0.0)
        verdict = ("thinner stronger beyond 2 combined error bars" if g > 2 * e else
                   "not resolved within 2 combined error bars")
        out.append(f"{head} DEM {g:+.3f} +- {e:.3f} ({verdict}); {ngf}")
    return out


def report_table(results: dict) -> list[str]:
    """The thresholds as a markdown table with the gaps flagged (report.md)."""
    rows = threshold_rows(results)
    if not rows:
        return []
    ngf = results.get("ngf") or {}
    size = size_name(results.get("config"))
    out = [f"Flow thresholds: DEM against NGF (mu_s = {ngf.get('mu_s')}, A = {ngf.get('A')}) "
           "in the cell as simulated (eq. 6 on the finite cell) and the paper's root.", "",
           f"| {size} | DEM | NGF, this cell | NGF, paper | DEM - NGF (this cell) |",
           "|---|---|---|---|---|"]
    for r in rows:
        flag = " **(!)**" if r["flag"] else ""
        out.append(f"| {r['size']:g} | {r['dem']} | {_f(r['ngf_cell'])} | {_f(r['ngf_paper'])} "
                   f"| {r['gap']}{flag} |")
    flagged = [r for r in rows if r["flag"]]
    if flagged:
        out += ["", f"**(!)**: DEM and NGF differ by more than max({AGREE_ABS:g}, "
                f"{AGREE_SIGMA:g} error bars), or no threshold could be given: "
                + "; ".join(f"{size} = {r['size']:g} ({r['gap']})" for r in flagged) + "."]
    effect = size_effect_lines(results)
    if effect:
        out += [""] + [f"- {ln}" for ln in effect]
    return out + [""]


def point_table(results: dict) -> list[str]:
    """Per point (report.md): mu_wall against NGF in the same cell at the same speed, the
    first layer's speed at the moving wall against NGF's (docs/walls.md), steadiness."""
    pts = [p for p in results.get("points") or [] if p.get("walls")]
    if not pts:
        return []
    cfg = results.get("config")
    chute = _gravity_driven(cfg)         # (its walls are fixed: speeds over the centre's)
    head = ("| point | target mu_wall | mu_wall | E_kin | first layers / v_centre | steady |"
            if chute else
            "| point | v_tilde | mu_wall | NGF, same cell and v_tilde | first layer / v_wall "
            "(NGF) | steady |")
    out = ["Points (first layer: the mean speed within 1 d of the wall, docs/walls.md).", "",
           head, "|---|---|---|---|---|---|"]
    for p in sorted(pts, key=lambda p: (p["size"], p["value"])):
        w = p["walls"]
        mu = f"{_f(p.get('mu_wall'), '.4f')} +- {_f(p.get('mu_wall_err'), '.4f')}"
        if chute:
            v = w.get("v_first_over_v_centre") or [None, None]
            # (a warm run replaced by its run from the flowing start: listed, not used)
            pid = p.get("id") + (" (warm; superseded)" if p.get("superseded_by") else "")
            out.append(f"| {pid} | {p['value']:g} | {mu} | {_f(p.get('ekin'), '.3g')} | "
                       f"{_f(v[0], '.2f')}, {_f(v[1], '.2f')} | {p.get('steady')} |")
        else:
            first = w.get("v_first_top_over_v_wall", w.get("v_first_over_v_wall"))
            out.append(f"| {p.get('id')} | {_f(p.get('v_tilde'), '.3g')} | {mu} | "
                       f"{_f(p.get('ngf_cell_mu_wall'), '.4f')} | {_f(first, '.2f')} "
                       f"({_f(p.get('ngf_cell_v_first_over_v_wall'), '.2f')}) | "
                       f"{p.get('steady')} |")
    return out + [""]
