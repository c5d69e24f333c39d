"""What turns measured series into answers: pure functions of series and result dicts.

* :mod:`~granflow.analysis.stopping`   -- when a point (a sweep) has learned what it was run for
* :mod:`~granflow.analysis.steadiness` -- whether a point's averaging window was steady
* :mod:`~granflow.analysis.thresholds` -- plateau (boundary-driven), chute bounds, ramp bounds
* :mod:`~granflow.analysis.fields`     -- the NGF fields of a point and of a run (section 3)
* :mod:`~granflow.analysis.ngf_cell`   -- the NGF model in each DEM cell as simulated
* :mod:`~granflow.analysis.reduce`     -- a sweep's points to mu(I), flow curves, thresholds,
  profiles, cost (results.json's DEM part)
* :mod:`~granflow.analysis.fit`        -- ``granflow fit``: mu_s, b, A fitted to run folders

The package sits below the runner: it imports neither :mod:`granflow.runner` nor
:mod:`granflow.cli` (tests/test_structure.py checks it), so what a run measured can be
analysed again without running anything.
"""
