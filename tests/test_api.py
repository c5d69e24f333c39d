"""The worked example of docs/api.md runs as written (the API is the CLI's code)."""

import math
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MU_S, B = 0.272, 1.168                 # the paper's mu(I) fit, eq. (1)


def test_docs_api_example_runs(monkeypatch, capsys):
    text = (ROOT / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "docs/api.md has no python example"
    monkeypatch.chdir(ROOT)
    ns: dict = {}
    exec(compile("\n".join(blocks), "docs/api.md", "exec"), ns)
    out = capsys.readouterr().out
    assert "mu_wall = " in out
    point = ns["point"]
    # mu(I) of section 2.2 at the point's measured bulk I (a 10 d cell slips: its I is below
    # the nominal v_tilde): mu_wall = mu_s + b I within three error bars
    r = point.result
    expected = MU_S + B * r["I"]
    err = math.hypot(r["mu_wall_err"], B * r["I_err"])
    assert abs(r["mu_wall"] - expected) < 3 * err, (r["mu_wall"], r["mu_wall_err"], r["I"],
                                                   r["I_err"])
    assert 0 < err < 0.1
    assert point.series.sizes["t"] > 20 and "z" in point.profiles.coords
    # the in-memory point and the stored sweep point are the same computation
    assert ns["run"].point("s0-0.1").result["mu_wall"] == point.result["mu_wall"]
    assert ns["stored"].snapshot(-1)["x"].shape[1] == 2


def test_api_errors_are_clear():
    import pytest

    import granflow.api as gf

    spec = gf.load(ROOT / "experiments" / "planar_shear.toml")
    with pytest.raises(ValueError, match="size index 3"):
        gf.run_point(spec, size=3)
    with pytest.raises(FileNotFoundError, match="no results.json"):
        gf.open_run(ROOT / "experiments")
