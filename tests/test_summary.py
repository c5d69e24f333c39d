"""The end of a run and report.md's tables (granflow.runner.summary) say what was found."""

from granflow.runner.summary import end_of_run, point_table, report_table, threshold_rows

NGF = {"mu_s": 0.272, "A": 0.9, "thresholds": [{"size": 11.75, "mu_wall": 0.3483}]}


def _boundary(mu, err, cell=0.3483, reached=True):
    t = {"size": 11.75, "mu_wall": mu if reached else None, "mu_wall_err": err if reached else None,
         "ngf_mu_wall_cell": cell, "ngf_mu_wall": 0.3483, "plateau_reached": reached,
         "message": "plateau reached" if reached else "still on the rate-dependent branch",
         "mu_wall_upper_bound": 0.36}
    return {"config": "planar_gravity", "ngf": NGF, "thresholds": [t], "points": [{}]}


def test_agreement_is_not_flagged_and_labels_dem_and_ngf():
    lines = end_of_run(_boundary(0.345, 0.004), "runs/x", ["dem_locus.png", "a.csv"])
    text = "\n".join(lines)
    assert "DEM" in text and "NGF this cell" in text and "NGF paper" in text
    assert "0.345 +- 0.004" in text and "-0.003 (0.8 error bars): agrees" in text
    assert "<-- !" not in text
    assert "runs/x/report.md" in text and "runs/x/store.zarr" in text
    assert "dem_locus.png" in text and "a.csv" not in text


def test_a_gap_beyond_the_acceptance_is_flagged():
    """Flagged beyond max(0.02, 2 error bars), docs/validation.md's acceptance."""
    (row,) = threshold_rows(_boundary(0.300, 0.004))
    assert row["flag"] and "12.1 error bars): differs" in row["gap"]
    (row,) = threshold_rows(_boundary(0.3483 - 0.019, 0.004))   # 4.8 error bars, < 0.02
    assert not row["flag"] and row["gap"].endswith("agrees")
    (row,) = threshold_rows(_boundary(0.3483 + 0.025, 0.015))   # > 0.02, < 2 error bars
    assert not row["flag"]
    (row,) = threshold_rows(_boundary(0.3483 + 0.031, 0.015))   # beyond both
    assert row["flag"]
    table = "\n".join(report_table(_boundary(0.300, 0.004)))
    assert "**(!)**" in table and "ell/d = 11.75" in table


def test_an_unreached_plateau_is_a_bound_and_a_message():
    (row,) = threshold_rows(_boundary(None, None, reached=False))
    assert row["dem"] == "not reached (<= 0.360)" and row["flag"]
    assert "rate-dependent" in row["gap"]


def test_chute_bracket_against_ngf():
    res = {"config": "chute", "ngf": NGF, "points": [{}],
           "thresholds": [{"size": 10.0, "mu_wall_lower": 0.40, "mu_wall_upper": 0.46,
                           "ngf_mu_wall_cell": 0.448, "ngf_mu_wall": 0.451, "consistent": True},
                          {"size": 20.0, "mu_wall_lower": 0.40, "mu_wall_upper": 0.46,
                           "ngf_mu_wall_cell": 0.375, "ngf_mu_wall": 0.379, "consistent": True}]}
    a, b = threshold_rows(res)
    assert a["gap"] == "NGF inside the bracket" and not a["flag"]
    assert b["gap"].startswith("NGF below the bracket by 0.025: differs") and b["flag"]
    # within 0.02 of the band agrees (issue rule for the chute); pooled bounds show their errors
    res["thresholds"][1].update(ngf_mu_wall_cell=0.385, packings=[{}, {}, {}],
                                mu_wall_lower_err=0.006, mu_wall_upper_err=0.004)
    _, c = threshold_rows(res)
    assert c["gap"].startswith("NGF below the bracket by 0.015: agrees") and not c["flag"]
    assert c["dem"] == "[0.400 +- 0.006, 0.460 +- 0.004]"


def test_point_table_compares_with_ngf_at_the_same_speed():
    res = {"config": "planar_gravity", "points": [
        {"id": "s0-0.001", "size": 11.75, "value": 1e-3, "v_tilde": 1e-3, "mu_wall": 0.3426,
         "mu_wall_err": 0.0025, "ngf_cell_mu_wall": 0.3507, "steady": True,
         "ngf_cell_v_first_over_v_wall": 0.887, "walls": {"v_first_top_over_v_wall": 0.796}}]}
    (line,) = [ln for ln in point_table(res) if ln.startswith("| s0")]
    assert line == "| s0-0.001 | 0.001 | 0.3426 +- 0.0025 | 0.3507 | 0.80 (0.89) | True |"


def test_point_table_marks_a_superseded_warm_run():
    """A warm chute target replaced by its run from the flowing start stays listed, marked."""
    pt = {"size": 10.0, "value": 0.46, "mu_wall": 0.46, "mu_wall_err": 0.0, "ekin": 2e-11,
          "steady": True, "walls": {"v_first_over_v_centre": [0.1, 0.2]}}
    res = {"config": "chute", "points": [
        dict(pt, id="s0-0.46", superseded_by="s0-0.46-flowing-start"),
        dict(pt, id="s0-0.46-flowing-start", ekin=0.015, confirms="s0-0.46")]}
    rows = [ln for ln in point_table(res) if ln.startswith("| s0")]
    assert [r.split(" | ")[0] for r in rows] == ["| s0-0.46 (warm; superseded)",
                                                 "| s0-0.46-flowing-start"]


def _two_sizes(mu_a, err_a, mu_b, err_b):
    res = _boundary(mu_a, err_a, cell=0.351)
    res["config"] = "annular"
    b = dict(res["thresholds"][0], size=51.0, mu_wall=mu_b, mu_wall_err=err_b,
             ngf_mu_wall_cell=0.321)
    res["thresholds"] = [dict(res["thresholds"][0], size=26.0), b]
    return res


def test_the_size_effect_line_says_whether_the_thinner_is_stronger():
    text = "\n".join(end_of_run(_two_sizes(0.358, 0.003, 0.324, 0.004), "runs/x", []))
    assert ("size effect, R/d 26 vs 51: DEM +0.034 +- 0.005 (thinner stronger beyond 2 "
            "combined error bars); NGF in the cells: +0.030") in text
    # a zero gap, and one inside the error bars, are not a size effect
    for mu_b in (0.358, 0.352):
        text = "\n".join(end_of_run(_two_sizes(0.358, 0.003, mu_b, 0.004), "runs/x", []))
        assert "not resolved within 2 combined error bars" in text, text


def test_the_end_of_a_run_prints_the_fixed_protocols_cost_and_the_ratio():
    res = {"config": "chute", "points": [{}], "thresholds": [],
           "cost": {"points": 3, "grain_steps": 2.0e9, "wall_s": 10.0,
                    "fixed_grain_steps": 7.0e9}}
    text = "\n".join(end_of_run(res, "runs/x", []))
    assert "cost: 3 points, 2e+09 grain-steps" in text
    assert "fixed protocol" in text and "7e+09 grain-steps, 3.50x" in text
