"""``granflow fit`` (granflow.analysis.fit, granflow.plots.fit) on synthetic run folders.

The synthetic results.json files are built from the NGF model itself (mu = mu_s + b I and the
analytic thresholds of granflow.ngf.thresholds) plus Gaussian noise of known sigma, so the
fits must recover the generating parameters within their intervals.  Real run folders for
the structure (never the numbers): four reduced `granflow run`s made by the test itself
(about 40 s), never the user's runs/ folders.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from granflow.ngf.thresholds import threshold_locus
from granflow.analysis import fit as F

ROOT = Path(__file__).resolve().parents[1]
MU_S0, B0, A0 = 0.27, 1.2, 0.8
MU_S_TH = 0.272                       # mu_s of the synthetic thresholds
SIG = 0.004                           # noise of the synthetic thresholds
SIZES = {"planar_gravity": [11.75, 23.5, 47.0], "annular": [11.0, 26.0, 51.0],
         "chute": [10.0, 20.0, 40.0]}


def _write(folder: Path, config: str, **data) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    res = {"experiment": folder.name, "config": config,
           "spec": {"ngf": {"mu_s": 0.272, "b": 1.168, "A": 0.9}}, **data}
    (folder / "results.json").write_text(json.dumps(res))
    return folder


def _mu_I_points(rng, n, sig=0.005, I_sig=0.0, mu_s=MU_S0, b=B0, reps=1):
    I = np.tile(np.linspace(0.01, 0.3, n), reps)
    I_obs = I + rng.normal(0, I_sig, I.size) if I_sig else I
    mu = mu_s + b * I + rng.normal(0, sig, I.size)
    return [{"I": float(i), "mu": float(m), "mu_err": sig, "I_err": I_sig}
            for i, m in zip(I_obs, mu)]


def _thresholds(rng, config, sizes, A=A0, mu_s=MU_S_TH, sig=SIG):
    T = np.array([t.mu_wall for t in threshold_locus(config, sizes, mu_s=mu_s, A=A)])
    obs = T + rng.normal(0, sig, T.size)
    if config != "chute":
        return [{"size": s, "mu_wall": float(m), "mu_wall_err": sig, "points": 3}
                for s, m in zip(sizes, obs)]
    # chute: a bracket of half-width sig around the noisy value, as chute_bounds writes it
    return [{"size": s, "mu_wall_lower": float(m - sig), "mu_wall_upper": float(m + sig),
             "mu_wall": float(m), "mu_wall_err": sig} for s, m in zip(sizes, obs)]


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """Threshold folders of all three configurations at A = 0.8, with unusable extras."""
    base = tmp_path_factory.mktemp("fit")
    rng = np.random.default_rng(12345)
    dirs = []
    for c, sizes in SIZES.items():
        th = _thresholds(rng, c, sizes)
        if c == "planar_gravity":     # a missing error bar: skipped with a note
            th.append({"size": 93.5, "mu_wall": 0.29, "mu_wall_err": None})
        if c == "chute":              # one bound only: skipped; bounds without midpoint: used
            th.append({"size": 60.0, "mu_wall_lower": None, "mu_wall_upper": 0.35,
                       "mu_wall": None, "mu_wall_err": None})
            th[0] = {k: v for k, v in th[0].items() if k not in ("mu_wall", "mu_wall_err")}
        dirs.append(_write(base / f"{c}-synth", c, thresholds=th))
    result = F.fit_runs(dirs, mu_s=MU_S_TH)
    return {"dirs": dirs, "result": result, "base": base}


# --------------------------------------------------------------------------- mu(I)
def test_mu_I_recovers_truth_and_ci_scales_with_n():
    rng = np.random.default_rng(7)
    pts = _mu_I_points(rng, 10, I_sig=0.002)
    small = F.fit_mu_I(pts)
    big = F.fit_mu_I(_mu_I_points(rng, 10, I_sig=0.002, reps=4))
    for fit in (small, big):
        for name, true in (("mu_s", MU_S0), ("b", B0)):
            lo, hi = fit[name]["ci95"]
            assert lo < true < hi, (name, fit[name])
        assert 0.2 < fit["chi2_dof"] < 2.5
    for name in ("mu_s", "b"):
        assert big[name]["err"] / small[name]["err"] == pytest.approx(0.5, rel=0.03)
    # the errors are the analytic WLS ones: sigma_mu_s for sig = 0.005, I_err small
    x = np.array([p["I"] for p in pts])
    S, Sx, Sxx = 10.0, x.sum(), (x**2).sum()
    sig_eff = math.sqrt(0.005**2 + (small["b"]["value"] * 0.002) ** 2)
    assert small["mu_s"]["err"] == pytest.approx(sig_eff * math.sqrt(Sxx / (S * Sxx - Sx**2)),
                                                 rel=1e-6)


@pytest.mark.parametrize("effective", [True, False])
def test_mu_I_coverage(effective):
    """95% intervals cover the truth ~95% of the time -- only with the effective variance.

    With b I_err = mu_err, dropping I_err from the weights halves the variance: coverage ~83%.
    """
    rng = np.random.default_rng(2024)
    sig, b = 0.005, B0
    I_sig = sig / b
    hit = {"mu_s": 0, "b": 0}
    trials = 400
    for _ in range(trials):
        pts = _mu_I_points(rng, 8, sig=sig, I_sig=I_sig)
        if not effective:
            pts = [dict(p, I_err=0.0) for p in pts]
        fit = F.fit_mu_I(pts)
        for name, true in (("mu_s", MU_S0), ("b", B0)):
            lo, hi = fit[name]["ci95"]
            hit[name] += lo < true < hi
    cover = {k: v / trials for k, v in hit.items()}
    if effective:
        assert all(0.92 <= c <= 0.98 for c in cover.values()), cover
    else:
        assert all(c < 0.9 for c in cover.values()), cover


def test_mu_I_run_folder_and_paper_comparison(tmp_path):
    rng = np.random.default_rng(3)
    d = _write(tmp_path / "ps", "planar_shear", mu_I=_mu_I_points(rng, 6, sig=0.004)
               + [{"I": 0.1, "mu": 0.4, "mu_err": float("inf"), "I_err": 0.001}])
    res = F.fit_runs([d])
    m = res["mu_I"]
    assert m["n"] == 6 and res["thresholds"] is None
    assert any("not finite: skipped" in n for n in res["notes"])
    # truth b = 1.2, paper 1.168: chi2 at the paper values is larger than at the fit
    assert m["chi2_paper"] > m["chi2"]
    txt = F.format_fit(res)
    assert f"{m['mu_s']['value']:.4f}" in txt and "paper 0.272" in txt
    assert "planar_shear" in txt and "nonlocal amplitude" not in txt


# --------------------------------------------------------------------------- A
def test_scaling_evaluation_matches_threshold_locus():
    """The batched evaluation (T depends on size / A only) equals direct threshold_locus."""
    pts = [{"config": c, "size": s, "mu_wall": 0.3, "err": 0.01}
           for c, ss in SIZES.items() for s in ss]
    model = F._Model(pts)
    got = model.predict_many([0.55, 1.3], 0.28)
    for row, A in zip(got, (0.55, 1.3)):
        direct = np.concatenate([[t.mu_wall for t in threshold_locus(c, ss, mu_s=0.28, A=A)]
                                 for c, ss in SIZES.items()])
        assert np.allclose(row, direct, rtol=0, atol=1e-10)


def test_A_recovered_within_ci(synth):
    t = synth["result"]["thresholds"]
    lo, hi = t["A"]["ci95"]
    assert lo < A0 < hi, t["A"]
    assert abs(t["A"]["value"] - A0) < 0.1
    assert t["mu_s"]["value"] == MU_S_TH and t["mu_s"]["source"].startswith("given")
    assert t["n_per_config"] == {"annular": 3, "chute": 3, "planar_gravity": 3}
    assert t["dof"] == 8 and 0.2 < t["chi2_dof"] < 2.5
    # the profile likelihood agrees with the Jacobian interval (the model is nearly linear in A)
    plo, phi = t["profile"]["ci95"]
    half = hi - t["A"]["value"]
    assert not any(t["profile"]["open"])
    assert abs(plo - lo) < 0.15 * half and abs(phi - hi) < 0.15 * half
    # the paper's A = 0.90 describes this A = 0.8 data worse
    assert t["chi2_paper"] > t["chi2"] + 3.84
    # residual statistics per configuration, in mu units and in sigma
    for c, r in t["residuals"].items():
        assert r["n"] == 3 and r["rms"] == pytest.approx(r["rms_sigma"] * SIG, rel=1e-9)


def test_skipped_points_are_noted(synth):
    res = synth["result"]
    notes = "\n".join(res["notes"])
    assert "planar_gravity size 93.5: mu_wall_err = None" in notes
    assert "chute size 60: only one bound (mu_wall <= 0.35): skipped" in notes
    assert res["bounds_only"] == [{"run": str(synth["dirs"][2]), "config": "chute",
                                   "size": 60.0, "lower": None, "upper": 0.35}]
    used = [p for p in res["thresholds"]["points"] if p["config"] == "chute"]
    assert used[0]["err"] == pytest.approx(SIG)          # half-width of the bracket


def test_inconsistent_thresholds_give_large_chi2(tmp_path):
    """planar_gravity made with A = 0.4 and annular with A = 1.6: no single A fits them."""
    rng = np.random.default_rng(11)
    d1 = _write(tmp_path / "pg", "planar_gravity",
                thresholds=_thresholds(rng, "planar_gravity", [11.75, 47.0], A=0.4))
    d2 = _write(tmp_path / "an", "annular",
                thresholds=_thresholds(rng, "annular", [11.0, 51.0], A=1.6))
    t = F.fit_runs([d1, d2], mu_s=MU_S_TH, profile=False)["thresholds"]
    assert t["chi2_dof"] > 20
    r = t["residuals"]
    assert r["planar_gravity"]["mean_sigma"] < -2 and r["annular"]["mean_sigma"] > 2


def test_scaled_interval_covers_the_truth_when_the_errors_are_understated():
    """Three measurements whose true scatter is 4x the error they state (the weighted mean,
    a fit linear in its parameter): the errors-as-known interval covers the truth ~38 % of
    the time; the one scaled by the Birge ratio with Student's t (2 dof) covers it 95 %."""
    rng = np.random.default_rng(2024)
    truth, sig, n = 0.9, 0.01, 4000
    hit_known = hit_scaled = 0
    for _ in range(n):
        y = truth + rng.normal(0, 4 * sig, 3)
        m, err = y.mean(), sig / math.sqrt(3)
        chi2 = float(np.sum(((y - m) / sig) ** 2))
        lo, hi = F._interval(m, err)["ci95"]
        hit_known += lo < truth < hi
        sc = F._scaled_interval(m, err, chi2, 2) or F._interval(m, err)
        hit_scaled += sc["ci95"][0] < truth < sc["ci95"][1]
    assert 0.33 < hit_known / n < 0.43
    assert 0.935 < hit_scaled / n < 0.965
    assert F._scaled_interval(0.9, 0.01, chi2=1.5, dof=2) is None     # errors cover the scatter


def test_fit_A_reports_the_scaled_interval_for_inconsistent_thresholds():
    sizes = [11.75, 23.5, 47.0]
    T = [t.mu_wall for t in threshold_locus("planar_gravity", sizes, mu_s=MU_S_TH, A=A0)]
    pts = [{"config": "planar_gravity", "size": s, "mu_wall": m + d, "err": SIG}
           for s, m, d in zip(sizes, T, (0.012, -0.012, 0.012))]
    t = F.fit_A(pts, mu_s=MU_S_TH, profile=False)
    sc = t["A_scaled"]
    assert t["chi2_dof"] > 4
    assert sc["birge_ratio"] == pytest.approx(math.sqrt(t["chi2_dof"]))
    assert sc["t95"] == pytest.approx(4.303, abs=1e-3)                # t(0.975, 2 dof)
    assert sc["err"] == pytest.approx(sc["birge_ratio"] * t["A"]["err"])
    assert sc["ci95"][0] < t["A"]["ci95"][0] and sc["ci95"][1] > t["A"]["ci95"][1]
    text = F.format_fit({"runs": [], "notes": [], "bounds_only": [], "mu_I": None,
                         "thresholds": dict(t, mu_s={"value": MU_S_TH, "source": "given"}),
                         "paper": F.PAPER})
    assert "scaled, Student t (2 dof): 95% CI" in text


def test_joint_mu_s_and_A(tmp_path):
    rng = np.random.default_rng(5)
    sizes = [5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0]
    d = _write(tmp_path / "ch", "chute",
               thresholds=_thresholds(rng, "chute", sizes, A=0.8, mu_s=0.29, sig=0.002))
    t = F.fit_runs([d], fit_mu_s_with_A=True)["thresholds"]
    assert t["fit_mu_s"] and t["dof"] == len(sizes) - 2
    for name, true in (("A", 0.8), ("mu_s", 0.29)):
        lo, hi = t[name]["ci95"]
        assert lo < true < hi, (name, t[name])
    assert -1 < t["corr_A_mu_s"] < 0          # a larger A raises T: mu_s compensates


def test_planar_shear_mu_s_feeds_threshold_fit(tmp_path):
    rng = np.random.default_rng(9)
    ps = _write(tmp_path / "ps", "planar_shear", mu_I=_mu_I_points(rng, 6, mu_s=0.272))
    ch = _write(tmp_path / "ch", "chute",
                thresholds=_thresholds(rng, "chute", [10.0, 20.0, 40.0, 80.0]))
    res = F.fit_runs([ps, ch])
    t = res["thresholds"]
    assert t["mu_s"]["value"] == res["mu_I"]["mu_s"]["value"]
    assert t["mu_s"]["source"] == "planar-shear fit"
    # mu_s's own uncertainty widens A's interval; dA/dmu_s < 0 (T rises with both)
    assert t["dA_dmu_s"] < 0 and t["A_total"]["err"] > t["A"]["err"]
    fixed = F.fit_runs([ps, ch], mu_s=0.3, profile=False)["thresholds"]
    assert fixed["mu_s"]["value"] == 0.3 and "A_total" not in fixed
    assert fixed["A"]["value"] < t["A"]["value"]       # a larger mu_s needs a smaller A
    assert "mu_s = 0.3000 fixed (given (--mu-s))" in F.format_fit(
        F.fit_runs([ps, ch], mu_s=0.3, profile=False))


# --------------------------------------------------------------------------- output
def test_format_and_write_fit(synth, tmp_path):
    res = synth["result"]
    txt = F.format_fit(res)
    t = res["thresholds"]
    assert f"A    = {t['A']['value']:.3f}" in txt and "paper 0.90" in txt
    assert "profile chi2_min + 3.84" in txt
    for c in SIZES:
        assert c in txt
    out = F.write_fit(res, tmp_path / "out")
    assert sorted(p.name for p in out.iterdir()) == ["fit.json", "fit.png"]   # no temp files
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    js = json.loads((out / "fit.json").read_text())
    assert js["thresholds"]["A"]["value"] == pytest.approx(t["A"]["value"])
    for c in SIZES:
        cur = js["curves"][c]
        assert len(cur["size"]) == len(cur["fit"]) == len(cur["paper"])
        assert all(np.isfinite(cur["fit"])) and all(np.isfinite(cur["paper"]))
        # the drawn loci are the model: at A_fit, mu_s, and the paper's A above it (A < 0.9)
        assert all(p > f for p, f in zip(cur["paper"], cur["fit"]))


def test_write_fit_mu_I_only(tmp_path):
    rng = np.random.default_rng(1)
    d = _write(tmp_path / "ps", "planar_shear", mu_I=_mu_I_points(rng, 4))
    out = F.write_fit(F.fit_runs([d]), tmp_path / "out")
    assert (out / "fit.png").stat().st_size > 1000
    assert json.loads((out / "fit.json").read_text())["curves"] == {}


# --------------------------------------------------------------------------- errors
def test_bad_folders_give_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="no run folders"):
        F.fit_runs([])
    with pytest.raises(ValueError, match="nope: no such run folder"):
        F.fit_runs([str(tmp_path / "nope")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty: no results.json"):
        F.fit_runs([tmp_path / "empty"])
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "results.json").write_text("{not json")
    with pytest.raises(ValueError, match="broken/results.json: cannot read"):
        F.fit_runs([tmp_path / "broken"])
    _write(tmp_path / "noconf", "")
    with pytest.raises(ValueError, match="has no \"config\""):
        F.fit_runs([tmp_path / "noconf"])
    # nothing usable: a chute with only bounds, a planar run whose error is NaN, one mu(I) point
    ch = _write(tmp_path / "ch", "chute", thresholds=[
        {"size": 10.0, "mu_wall_lower": None, "mu_wall_upper": 0.35, "mu_wall": None,
         "mu_wall_err": None}])
    pg = _write(tmp_path / "pg", "planar_gravity",
                thresholds=[{"size": 11.75, "mu_wall": 0.3, "mu_wall_err": float("nan")}])
    ps = _write(tmp_path / "ps", "planar_shear",
                mu_I=[{"I": 0.1, "mu": 0.4, "mu_err": 0.01, "I_err": 0.0}])
    with pytest.raises(ValueError, match=r"no usable data for any parameter in .*ch \(chute: "
                                         r"0 mu\(I\) points, 0 thresholds, 1 skipped\)"):
        F.fit_runs([ch, pg, ps])
    with pytest.raises(ValueError, match="mutually exclusive"):
        F.fit_runs([pg], mu_s=0.27, fit_mu_s_with_A=True)
    with pytest.raises(ValueError, match="needs >= 2 points"):
        F.fit_mu_I([{"I": 0.1, "mu": 0.4, "mu_err": 0.01, "I_err": 0.0}])


# --------------------------------------------------------------------------- real runs
#: reduced `granflow run`s of the four fitted configurations (each a few 1e7 grain-steps,
#: on the cells other tests use, so the session's packing cache has most of them): real
#: results.json files as `granflow fit` gets them, for structure, never numbers
REDUCED = {
    "planar_shear": {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0,
                     "sweep.v_tilde": [0.05, 0.1], "run.dt_over_tau_c": 0.05,
                     "run.steady_displacement_over_d": 10.0,
                     "run.average_displacement_over_d": 10.0, "run.snapshots": 10},
    "planar_gravity": {"geometry.sizes": [11.75], "geometry.length_over_d": 20.0,
                       "geometry.height_over_d": 20.0, "sweep.v_tilde": [0.01, 0.03],
                       "run.dt_over_tau_c": 0.1, "run.steady_displacement_over_d": 4.0,
                       "run.average_displacement_over_d": 4.0, "run.snapshots": 10},
    "annular": {"geometry.sizes": [6.0], "geometry.outer_radius_over_R": [2.0],
                "sweep.v_tilde": [0.003, 0.01], "run.dt_over_tau_c": 0.1,
                "run.steady_displacement_over_d": 2.0, "run.average_displacement_over_d": 2.0,
                "run.snapshots": 10},
    "chute": {"geometry.sizes": [10.0], "geometry.length_over_d": 12.0,
              "sweep.mu_wall": [0.3, 0.6], "sweep.refine_bounds": False,
              "run.dt_over_tau_c": 0.09, "run.steady_time": 5.0, "run.average_time": 5.0,
              "run.snapshots": 10, "run.median_filter_width": 3},
}
NGF_LIGHT = {"ngf.locus_points": 10, "output.figures": False}


@pytest.fixture(scope="module")
def real_runs(tmp_path_factory):
    """The four reduced runs, through `granflow run` (spec file + profile, as a user runs
    them), each in its own folder."""
    from granflow.cli import main

    base = tmp_path_factory.mktemp("real-runs")
    dirs = []
    for cfg, ov in REDUCED.items():
        spec = base / f"{cfg}.toml"
        table = "\n".join(f'"{k}" = {json.dumps(v)}' for k, v in {**ov, **NGF_LIGHT}.items())
        spec.write_text((ROOT / "experiments" / f"{cfg}.toml").read_text()
                        + f"\n[profiles.fit]\n{table}\n")
        out = base / f"{cfg}-fit"
        quiet = os.environ.get("GRANFLOW_QUIET")
        assert main(["run", str(spec), "--profile", "fit", "--out", str(out), "--workers", "1",
                     "--quiet"]) == 0
        # --quiet is for that run only (it once leaked into later tests' subprocesses)
        assert os.environ.get("GRANFLOW_QUIET") == quiet
        dirs.append(out)
    return dirs


def _usable(cfg: str, t: dict) -> bool:
    """Whether a written threshold has what the fit of A needs: a chute's two bounds, another
    configuration's mu_wall with a finite, positive error bar."""
    def num(v):
        return v is not None and math.isfinite(v)

    if cfg == "chute":
        return num(t.get("mu_wall_lower")) and num(t.get("mu_wall_upper"))
    return num(t.get("mu_wall")) and num(t.get("mu_wall_err")) and t["mu_wall_err"] > 0


def _chi2(points: list[dict], A: float, mu_s: float) -> float:
    """chi^2 of threshold points against the NGF thresholds, computed here from the NGF
    functions (a point's cell as simulated, else the paper's root), not by the fit's model."""
    from granflow.analysis.ngf_cell import cell_problem_as_simulated, cell_threshold

    s = 0.0
    for p in points:
        if p.get("cell"):
            T = cell_threshold(cell_problem_as_simulated(p["config"], p["size"], p["cell"]),
                               mu_s, A, F.CELL_GRID)
        else:
            T = threshold_locus(p["config"], [p["size"]], mu_s=mu_s, A=A)[0].mu_wall
        s += ((p["mu_wall"] - T) / p["err"]) ** 2
    return s


def test_real_runs_structure(real_runs):
    """`granflow fit` reads what `granflow run` writes: every configuration's points are
    found, counted and reported, and A is the least-squares A of the thresholds used (what
    the thresholds of runs this short are is not tested)."""
    res = F.fit_runs(real_runs, profile=False)
    assert [r["config"] for r in res["runs"]] == list(REDUCED)
    runs = {r["config"]: r for r in res["runs"]}
    assert runs["planar_shear"]["n_mu_I"] == 2
    assert res["mu_I"] is not None and res["mu_I"]["n"] == 2
    n_used = 0
    for cfg in ("planar_gravity", "annular", "chute"):
        written = json.loads((real_runs[list(REDUCED).index(cfg)] / "results.json")
                             .read_text())["thresholds"]
        assert len(written) == 1                         # one size
        (t,) = written
        r = runs[cfg]
        used = _usable(cfg, t)
        assert (r["n_thresholds"], r["n_skipped"]) == (int(used), int(not used)), (r, t)
        # a skipped threshold is named (run and size) in a note; a used one is not
        said = [n for n in res["notes"] if n.startswith(f"{r['dir']}: {cfg} size {t['size']:g}")]
        assert len(said) == r["n_skipped"], res["notes"]
        n_used += used
    txt = F.format_fit(res)
    assert txt.startswith("granflow fit: 4 run folder(s)")
    assert "local rheology" in txt
    # the two-speed flow curves of the reduced planar_gravity and annular runs give plateaus:
    # without a usable threshold this test would not exercise the fit of A on real output
    th = res["thresholds"]
    assert n_used >= 1 and th is not None and th["n"] == n_used, res["notes"]
    used = th["points"]
    assert all(p.get("cell") for p in used if p["config"] != "chute")  # the cell as run
    # (these thresholds have no known A: test_A_recovered_within_ci checks a known one)
    # A minimises chi^2 of the used points, and its error bar is where chi^2 rises by ~1
    A, err, mu_s = th["A"]["value"], th["A"]["err"], th["mu_s"]["value"]
    c0 = _chi2(used, A, mu_s)
    assert c0 == pytest.approx(th["chi2"], rel=1e-9, abs=1e-12)
    assert _chi2(used, 0.95 * A, mu_s) > c0 and _chi2(used, 1.05 * A, mu_s) > c0, th["A"]
    for a in (A - err, A + err):
        assert 0.5 < _chi2(used, a, mu_s) - c0 < 2.0, (a, th["A"])
