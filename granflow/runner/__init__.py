"""Experiment runner: a spec in, a run folder out (results.json, CSV, figures).

Until the DEM engine lands, a run is the NGF part of the experiment (sections 3-4): the
analytic threshold locus, the thresholds at the spec's sizes and the steady flow curves and
profiles on the paper's DEM cells.  See :mod:`granflow.runner.ngf_job`.
"""

from granflow.runner.ngf_job import NGF_CONFIG, run_ngf
from granflow.runner.output import default_run_dir, write_run

__all__ = ["NGF_CONFIG", "run_ngf", "default_run_dir", "write_run"]
