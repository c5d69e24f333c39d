"""The granflow command line and the run folder (NGF part of `granflow run`)."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from granflow.ngf.thresholds import threshold

ROOT = Path(__file__).resolve().parents[1]


def gf(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT, timeout=600)


def test_threshold_json_matches_api_and_methods_agree():
    r = gf("ngf", "threshold", "annular", "--size", 11, 26, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {"config", "mu_s", "A", "method", "thresholds"}
    assert out["config"] == "annular" and out["method"] == "analytic"
    assert [t["size"] for t in out["thresholds"]] == [11.0, 26.0]
    for t in out["thresholds"]:
        assert t["mu_wall"] == pytest.approx(threshold("annular", t["size"]), rel=1e-14)
    rn = gf("ngf", "threshold", "annular", "--size", 11, 26, "--json", "--method", "numerical")
    num = json.loads(rn.stdout)["thresholds"]
    for a, n in zip(out["thresholds"], num):
        assert abs(a["mu_wall"] - n["mu_wall"]) < 1e-6 * n["mu_wall"]


def test_threshold_inclined_is_eq8_and_params_are_used():
    r = gf("ngf", "threshold", "inclined", "--size", 10, "--mu-s", 0.3, "--A", 0.5, "--json")
    t = json.loads(r.stdout)["thresholds"][0]["mu_wall"]
    # eq. (8): H/d = (pi/2) A / sqrt(tan(theta) - mu_s)
    assert t == pytest.approx(0.3 + (3.141592653589793 * 0.5 / 20) ** 2, rel=1e-12)


def test_flowcurve_json_below_and_above_threshold():
    mu_c = threshold("planar_gravity", 23.5)
    r = gf("ngf", "flowcurve", "planar_gravity", "--size", 23.5, "--mu-wall", mu_c - 0.01,
           0.45, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["config"] == "planar_gravity" and out["size"] == 23.5
    below, above = out["points"]
    assert below["v_tilde"] is None and max(below["v"]) == 0.0
    assert above["v_tilde"] > 0
    # v_tilde = v_wall / ell with the wall at z = 0, fixed wall at z = H = 60
    assert above["x"][0] == 0.0 and above["x"][-1] == pytest.approx(60.0)
    assert above["v"][0] / 23.5 == pytest.approx(above["v_tilde"], rel=1e-12)
    assert above["v"][-1] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("args,needle", [
    (("ngf", "threshold", "chute", "--size", -1), "--size"),
    (("ngf", "threshold", "chute", "--size", "nan"), "--size"),
    (("ngf", "threshold", "annular", "--size", 10, "--A", 0), "--A"),
    (("ngf", "flowcurve", "inclined", "--size", 3, "--mu-wall", 0.4), "CONFIG"),
    (("ngf", "threshold", "bogus", "--size", 3), "invalid choice"),
    (("run", "does-not-exist.toml"), "no such"),
])
def test_bad_input_exits_2_without_traceback(args, needle):
    r = gf(*args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert needle in r.stderr


def test_plot_writes_fig5_png(tmp_path):
    r = gf("ngf", "plot", "--out", tmp_path, "--points", 20)
    assert r.returncode == 0, r.stderr
    png = tmp_path / "fig5_ngf_loci.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loci = json.loads((tmp_path / "fig5_ngf_loci.json").read_text())
    assert set(loci) == {"inclined", "planar_gravity", "annular", "chute"}
    # size-dependent strengthening: thresholds fall as the size grows, in every configuration
    for pts in loci.values():
        mus = [p["mu_wall"] for p in pts]
        assert all(a > b for a, b in zip(mus, mus[1:]))


def test_run_annular_quick_writes_results(tmp_path):
    out = tmp_path / "run"
    r = gf("run", ROOT / "experiments/annular.toml", "--profile", "quick", "--out", out,
           "--ngf-only")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "results.json").read_text())
    ngf = res["ngf"]
    assert res["config"] == "annular" and res["profile"] == "quick"
    sizes = res["spec"]["geometry"]["sizes"]
    assert [t["size"] for t in ngf["thresholds"]] == sizes
    for t in ngf["thresholds"]:
        assert t["mu_wall"] == pytest.approx(threshold("annular", t["size"]), rel=1e-12)
    for d in ngf["thresholds_detail"]:
        assert d["relative_difference"] < 1e-6
    # flow curves: no flow below the cell threshold, then v_tilde increasing with mu_wall
    for cur in ngf["flow_curves"]:
        pts = sorted(cur["points"], key=lambda p: p["mu_wall"])
        for p in pts:
            assert (p["v_tilde"] is None) == (p["mu_wall"] <= cur["mu_wall_cell_threshold"])
        vt = [p["v_tilde"] for p in pts if p["v_tilde"] is not None]
        assert len(vt) > 10 and all(a < b for a, b in zip(vt, vt[1:]))
    for f in ("ngf_locus.png", "ngf_flowcurves.png", "ngf_profiles.png"):
        assert (out / f).read_bytes()[:4] == b"\x89PNG"
    with open(out / "ngf_thresholds.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["size"]) for r in rows] == sizes
    assert (out / "spec.resolved.toml").exists()
    assert not list(tmp_path.glob(".run.*")), "temporary folders left behind"


def test_run_planar_shear_is_local_rheology(tmp_path):
    r = gf("run", ROOT / "experiments/planar_shear.toml", "--profile", "quick", "--out",
           tmp_path / "ps", "--ngf-only")
    assert r.returncode == 0, r.stderr
    ngf = json.loads((tmp_path / "ps/results.json").read_text())["ngf"]
    assert all(t["mu_wall"] == ngf["mu_s"] for t in ngf["thresholds"])
    for p in ngf["mu_I"]:
        assert p["mu"] == pytest.approx(0.272 + 1.168 * p["I"], rel=1e-14)


def test_bad_spec_leaves_nothing_written(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text((ROOT / "experiments/annular.toml").read_text().replace("e = 0.1", "e = 7"))
    out = tmp_path / "out"
    r = gf("run", spec, "--out", out)
    assert r.returncode == 2 and "material.e" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_write_run_is_atomic(tmp_path):
    from granflow.runner import write_run

    out = tmp_path / "r"
    write_run(out, {"a": 1}, {"t": [{"x": 1}]}, [])
    assert json.loads((out / "results.json").read_text())["a"] == 1

    def boom(path):
        raise RuntimeError("figure failed")

    with pytest.raises(RuntimeError):
        write_run(out, {"a": 2}, {"t": [{"x": 2}]}, [("f.png", boom)])
    # the previous complete run survives, no temporary folder is left
    assert json.loads((out / "results.json").read_text())["a"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_readme_top_has_exactly_two_make_commands():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```sh\n(.*?)```", text, re.S).group(1)
    cmds = [ln.split("#")[0].strip() for ln in block.strip().splitlines()]
    assert cmds == ["make demo", "make test"]
    mk = (ROOT / "Makefile").read_text()
    assert re.search(r"^demo:", mk, re.M) and re.search(r"^test:", mk, re.M)
    assert "make test" in (ROOT / ".ci/run").read_text()


def _has_cuda() -> bool:
    p = subprocess.run([sys.executable, "-c", "import taichi as ti; ti.init(arch=ti.cuda); "
                        "print(ti.lang.impl.current_cfg().arch == ti.cuda)"],
                       capture_output=True, text=True, timeout=120)
    return p.stdout.strip().endswith("True")


def test_a_backend_the_machine_lacks_is_named_before_anything_runs(tmp_path):
    """`[run] backend = "cuda"` on a machine without CUDA: one line naming the key, exit 2,
    no run folder (it used to fail the first point, with a traceback); `granflow bench
    --arch cuda` names its option."""
    if _has_cuda():
        pytest.skip("needs a machine without a CUDA device (this one has one)")
    spec = ROOT / "experiments" / "planar_shear.toml"
    text = spec.read_text().replace('backend = "cpu"', 'backend = "cuda"')
    assert 'backend = "cuda"' in text
    p = tmp_path / "cuda.toml"
    p.write_text(text)
    out = tmp_path / "run"
    r = gf("run", p, "--profile", "quick", "--out", out, "--workers", 1)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert 'run.backend = "cuda"' in r.stderr and "not available on this machine" in r.stderr
    assert not out.exists()
    r = gf("bench", "--arch", "cuda", "--grains", 100, "--steps", 10)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "--arch cuda" in r.stderr and "not available" in r.stderr


def test_a_failed_point_is_one_line_with_the_way_on(tmp_path, monkeypatch, capsys):
    """A sweep point that fails (the engine's EngineError, wrapped by the executor) ends
    `granflow run` with exit status 1 and one line: which point, why, and --resume."""
    from granflow import cli
    from granflow.runner import dem_job
    from granflow.runner.executors import TaskError

    def failing_sweep(*args, **kwargs):
        raise TaskError("s0-0.04", "task 's0-0.04' failed: EngineError: step 812: grain 17 "
                                   "left the domain bounds")

    monkeypatch.setattr(dem_job, "run_dem", failing_sweep)
    code = cli.main(["run", str(ROOT / "experiments" / "planar_shear.toml"), "--profile",
                     "quick", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("granflow: error: task 's0-0.04' failed: EngineError: step 812")
    assert "--resume" in last and "Traceback" not in err
    monkeypatch.setenv("GRANFLOW_DEBUG", "1")
    with pytest.raises(TaskError):
        cli.main(["run", str(ROOT / "experiments" / "planar_shear.toml"), "--profile", "quick",
                  "--out", str(tmp_path / "run2")])
