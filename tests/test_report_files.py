"""What a finished run folder shows a reader: report.md embeds every figure, the flow curves
and profiles first; CSV cells hold plain values."""

from __future__ import annotations

from granflow.runner.run import plain_row


def test_csv_rows_hold_plain_values():
    row = plain_row({"size": 11.75, "ngf_cell": {"H": 61.6, "curve": [1, 2]},
                     "cessation": [0.36, 0.42], "steps": list(range(10)), "ok": True})
    assert row == {"size": 11.75, "ngf_cell_H": 61.6, "cessation_0": 0.36,
                   "cessation_1": 0.42, "ok": True}
    assert not any(isinstance(v, (list, dict, tuple)) for v in row.values())


def test_report_embeds_every_figure_the_main_ones_first():
    from types import SimpleNamespace

    from granflow.runner import dem_job

    spec = SimpleNamespace(experiment=SimpleNamespace(config="annular", name="annular",
                                                      description="d"),
                           profile="quick", geometry=SimpleNamespace(sizes=[26.0]),
                           ngf=SimpleNamespace(mu_s=0.272, b=1.168))
    dem = {"points": [], "thresholds": [{"size": 26.0, "mu_wall": 0.358, "mu_wall_err": 0.003,
                                         "ngf_mu_wall_cell": 0.351, "ngf_mu_wall": 0.351}]}
    figs = ["dem_locus.png", "fields_g.png", "dem_profiles.png", "dem_flowcurves.png",
            "ngf_locus.png", "a.csv"]
    text = dem_job.report(spec, dem, 1.0, figures=figs)
    for f in figs[:-1]:
        assert f"({f})" in text, f
    assert text.index("(dem_flowcurves.png)") < text.index("(dem_profiles.png)") < \
        text.index("(dem_locus.png)") < text.index("(ngf_locus.png)")
    assert "(a.csv)" not in text


def test_check_cost_prints_the_estimate_and_runs_nothing(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, "-m", "granflow.cli", "check",
                        str(root / "experiments" / "annular.toml"), "--profile", "quick",
                        "--cost", "--workers", "2"], capture_output=True, text=True,
                       cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr
    first, second = p.stdout.splitlines()[:2]
    assert first.startswith("2 points, ") and "grain-steps" in first
    assert second.startswith("about ") and second.endswith("with 2 worker processes")
    assert list(tmp_path.iterdir()) == []           # nothing prepared or written
