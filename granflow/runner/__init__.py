"""Experiment runner: a spec in, a run folder out (run store, results.json, CSV, figures).

* :mod:`~granflow.runner.dem_job`   -- ``granflow run``: the DEM sweep, reduce, figures, report
* :mod:`~granflow.runner.sweep`     -- plan (points and their costs), one task, chains
* :mod:`~granflow.runner.dem_point` -- one point: steady phase, averaging phase, checkpoints
* :mod:`~granflow.runner.ramp`      -- one stress-controlled ramp (docs/stress.md)
* :mod:`~granflow.runner.simulation` -- a point or ramp (a ``Run``) as a simulation with
  writers attached: the one loop (restore, advance, checkpoint, stop, finish)
* :mod:`~granflow.runner.store_writer` -- the writer of a point's run-store group
* :mod:`~granflow.runner.runlog`    -- run.log, its rows written by ``RowObserver`` (a writer)
* :mod:`~granflow.runner.executors` -- in-process, local worker processes, a Dask cluster
* :mod:`~granflow.runner.progress`  -- progress line with ETA, summary table
* :mod:`~granflow.runner.ngf_job`   -- the NGF overlays of a spec (sections 3-4)

The runner orchestrates: what the points measured is turned into answers by
:mod:`granflow.analysis`, below it.
"""

from granflow.runner.executors import SchedulerUnreachable, TaskError, run_tasks
from granflow.runner.ngf_job import run_ngf
from granflow.runner.output import default_run_dir, write_run
from granflow.runner.progress import Progress, format_table, report

__all__ = ["run_ngf", "default_run_dir", "write_run", "run_tasks", "TaskError",
           "SchedulerUnreachable", "Progress", "format_table", "report"]
