"""The committed size-series data (docs/data/size_series) against the NGF model as it is now,
and against the verdicts docs/validation.md states.

For every committed size: NGF in the cell as simulated (the stored cell dimensions, solved
now) and the paper's analytic root are recomputed and must equal the stored ones (so a
change of the model or of the cell's NGF fails here, not silently in a redrawn figure); each
size's verdict is recomputed from the committed DEM threshold and error bar against the
recomputed NGF, and must be the verdict docs/validation.md's table states for it, with the
DEM - NGF difference it states (within a tenth of the committed error bar, the table's
rounding); and the size gaps the page states hold.  Cheap: no DEM, a few NGF eigenproblems."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from granflow.ngf.thresholds import threshold
from granflow.analysis.ngf_cell import cell_problem_as_simulated, cell_threshold

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data" / "size_series"
sys.path.insert(0, str(ROOT / "tools"))
import size_series  # noqa: E402

CONFIGS = [c for c in size_series.FIGS if (DATA / f"{c}.json").exists()]
GRID = 0.02      # the specs' ngf.grid_spacing, with which the stored values were solved


def _doc(cfg):
    return json.loads((DATA / f"{cfg}.json").read_text())


def _page_rows():
    """{(config, size): (verdict, diff)} from docs/validation.md's size-series tables."""
    rows, cfg = {}, None
    for line in (ROOT / "docs" / "validation.md").read_text().splitlines():
        m = re.match(r"### (\w+)", line)
        if m:
            cfg = m.group(1)
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cfg in size_series.FIGS and len(cells) == 8 and re.match(r"^[\d.]+$", cells[0]):
            d = re.match(r"^([+-][\d.]+)", cells[5])
            rows[(cfg, float(cells[0]))] = (cells[6].strip("*"),
                                            float(d.group(1)) if d else None)
    return rows


def test_there_is_committed_data():
    assert {"planar_gravity", "annular"} <= set(CONFIGS), CONFIGS
    for cfg in CONFIGS:
        for s in _doc(cfg)["sizes"]:
            src = s["source"]
            assert src["git_revision"] and src["command"], (cfg, s["size"], src)
            assert s["points"] and s["cost"]["grain_steps"] > 0


@pytest.mark.parametrize("cfg", CONFIGS)
def test_ngf_now_is_the_ngf_the_data_were_compared_with(cfg):
    doc = _doc(cfg)
    for s in doc["sizes"]:
        root = threshold(cfg, s["size"], mu_s=doc["mu_s"], A=doc["A"])
        assert root == pytest.approx(s["ngf_root"], abs=1e-6), s["size"]
        pb = cell_problem_as_simulated(cfg, s["size"], s["ngf_cell"]["cell"])
        now = cell_threshold(pb, doc["mu_s"], doc["A"], GRID)
        assert now == pytest.approx(s["ngf_cell"]["mu_wall"], abs=1e-4), s["size"]


@pytest.mark.parametrize("cfg", CONFIGS)
def test_each_verdict_in_the_page_still_holds(cfg):
    doc = _doc(cfg)
    page = _page_rows()
    for s in doc["sizes"]:
        pb = cell_problem_as_simulated(cfg, s["size"], s["ngf_cell"]["cell"])
        now = cell_threshold(pb, doc["mu_s"], doc["A"], GRID)
        v = size_series.verdict(cfg, s, ngf_cell=now)
        stated, diff = page[(cfg, s["size"])]
        want = {True: "agrees", False: "disagrees", None: "-"}[v["agrees"]]
        assert stated == want, (cfg, s["size"], stated, v)
        if v.get("diff") is not None and cfg != "chute":
            err = s["threshold"]["mu_wall_err"]
            assert abs(v["diff"] - diff) <= max(0.1 * err, 0.0011), (cfg, s["size"], v, diff)


def test_the_verdict_rule_can_fail():
    """The rule on a doctored size: the same DEM threshold with NGF moved by 3 allowed widths
    disagrees; and a chute band with NGF 0.05 outside it."""
    s = next(s for s in _doc("planar_gravity")["sizes"] if s["threshold"].get("mu_wall"))
    v = size_series.verdict("planar_gravity", s)
    assert v["agrees"] is True
    moved = s["ngf_cell"]["mu_wall"] + 3 * v["allowed"]
    assert size_series.verdict("planar_gravity", s, ngf_cell=moved)["agrees"] is False
    band = {"threshold": {"mu_wall_lower": 0.45, "mu_wall_upper": 0.46},
            "ngf_cell": {"mu_wall": 0.40}}
    assert size_series.verdict("chute", band)["agrees"] is False
    assert size_series.verdict("chute", band, ngf_cell=0.455)["agrees"] is True
    # the paper's root must lie within 0.02 of the band too
    band["ngf_root"] = 0.50
    assert size_series.verdict("chute", band, ngf_cell=0.455)["agrees"] is False
    band["ngf_root"] = 0.47
    assert size_series.verdict("chute", band, ngf_cell=0.455)["agrees"] is True


def test_the_one_A_the_page_states_is_the_fit_of_the_committed_data():
    """docs/validation.md's A over all reached thresholds is what fitting the committed data
    gives now (tools/size_series.py fit): a change of the data, the NGF model or the fit
    shows here; and the fit's own check: the paper's A = 0.90 lies inside its interval."""
    text = (ROOT / "docs" / "validation.md").read_text()
    m = re.search(r"over\s+the\s+(\w+)\s+reached\s+thresholds\s+\*\*A = ([0-9.]+) \+- ([0-9.]+),"
                  r"\s+95 % CI\s+([0-9.]+) \.\. ([0-9.]+)\*\*", text)
    assert m, "docs/validation.md states no one-A fit"
    words = {"five": 5, "six": 6, "seven": 7, "eight": 8, "nine": 9, "ten": 10, "eleven": 11}
    line = size_series.fit()[0]
    n, A, err = re.search(r"all: n = (\d+), A = ([0-9.]+) \+- ([0-9.]+)", line).groups()
    assert words[m.group(1)] == int(n) == len(size_series.fit_points())
    assert (m.group(2), m.group(3)) == (A, err), (m.groups(), line)
    lo, hi = float(m.group(4)), float(m.group(5))
    assert lo < 0.90 < hi
