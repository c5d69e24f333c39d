"""The run store's group of a point or ramp, as a writer attached to its run.

:func:`open_point` opens (or creates) the task's group; a :class:`StoreWriter` attached to the
task's :class:`granflow.runner.simulation.Simulation` restores the run from the group's newest
usable checkpoint (a damaged one is skipped for the one before it), writes a checkpoint when
the loop asks, and at the end the series and the done mark with the result.  A point's
(:class:`PointStoreWriter`) also writes its grains and box, its snapshots (a chunk of frames
at a time, and before every checkpoint, so that a checkpoint's count is what the store
holds), its time-averaged profiles as fields and, for a warm-start chain, its final state.
"""

from __future__ import annotations

import sys

import numpy as np

from granflow.runner.output import jsonable
from granflow.runner.resume import dependency_record, same_record
from granflow.runner.simulation import Writer
from granflow.runner.task import check_lock, flatten_state, process_name, unflatten_state
from granflow.store import RunStore
from granflow.store.contacts import append_contacts, sync_contacts
from granflow.store.runstore import SNAPSHOT_CHUNK


def open_point(task: dict, spec, attrs: dict):
    """The run store's group of ``task`` (None for a task without a store), opened for
    writing once the task's lock is checked; its dependency record (the spec and engine it is
    computed from) is stored with it (granflow.runner.resume)."""
    if not task.get("store"):
        return None
    check_lock(task)
    return RunStore.open(task["store"], mode="a").point(
        task["id"], attrs=attrs, depends=dependency_record(spec.to_dict(), task),
        same=same_record)


class StoreWriter(Writer):
    """Checkpoints, series and the done mark of one task's group (``point``)."""

    def __init__(self, point, task: dict):
        self.point = point
        self.task = task

    def restore(self, sim) -> dict | None:
        ck = self.point.latest_good_checkpoint(self._say_skip)
        if ck is None:
            return None
        state, extra = ck
        sim.run.restore(unflatten_state(state))
        return extra

    def _say_skip(self, name, where, reason) -> None:
        print(f"granflow: {self.task['id']}: checkpoint {name} is damaged ({where}: {reason}); "
              f"trying the one before it", file=sys.stderr, flush=True)

    def extra(self) -> dict:
        """What a checkpoint records besides the run's state and step."""
        return {}

    def checkpoint(self, sim) -> None:
        check_lock(self.task)
        self.point.write_checkpoint(flatten_state(sim.run.state()),
                                    {**self.extra(), "step": int(sim.run.eng.step),
                                     "by": process_name()})

    def finish(self, sim, result: dict) -> None:
        check_lock(self.task)
        self.flush()
        self.point.write_series("series", sim.run.series())
        self.write_more(sim, result)
        self.point.mark_done(jsonable(result))

    def flush(self) -> None:
        """Write what waits in memory (a point's frames)."""

    def write_more(self, sim, result: dict) -> None:
        """What a kind of run stores besides its series (before the done mark)."""


class PointStoreWriter(StoreWriter):
    """A DEM point's group: :class:`StoreWriter`'s, and its grains, box, snapshots (with
    ``output.snapshot_stresses``, ``snapshot_contacts``), profiles and, with ``keep_final``,
    its final state as a checkpoint (a warm-start chain's next point starts from it)."""

    def __init__(self, point, task: dict, output, *, keep_final: bool = False):
        super().__init__(point, task)
        self.output = output
        self.keep_final = keep_final
        self.n_snapshots = 0
        self.buffer: list[dict] = []

    def start(self, sim) -> None:
        if sim.resumed is not None:
            self.n_snapshots = int(sim.resumed["snapshots"])
            self.point.truncate(n_snapshots=self.n_snapshots)
        elif self.point.n_snapshots:
            self.point.truncate(n_snapshots=0)
        sync_contacts(self.point)
        pk = sim.run.scene.packing
        self.point.write_grains(pk.radius, pk.kind)
        eng = sim.run.eng
        self.point.write_field("box", np.asarray(eng.bounds, dtype=float), dims=("axis", "bound"))
        self.point.write_field("periodic", np.asarray(eng.effects.periodic, dtype=np.int8),
                               dims=("axis",))

    def snapshot(self, sim, snap: dict) -> None:
        # every grain, wall grains included (they move: servo, rotation), for rendering
        st = sim.run.eng.snapshot(("x", "v"))
        frame = {"x": st["x"], "v": st["v"], "t": np.float64(st["t"])}
        if self.output.snapshot_stresses:
            # per-grain Appendix A stresses (zero for wall grains, which carry none)
            st = np.zeros((frame["x"].shape[0], 2, 2))
            st[: snap["stress"].shape[0]] = snap["stress"]
            frame["stress"] = st
        if self.output.snapshot_contacts:
            frame["contacts_end"] = np.int64(append_contacts(self.point, snap["contacts"]))
        self.buffer.append(frame)
        if len(self.buffer) >= SNAPSHOT_CHUNK:
            self.flush()
        self.n_snapshots += 1

    def flush(self) -> None:
        if self.buffer:
            self.point.append_snapshots(self.buffer)
            self.buffer.clear()

    def extra(self) -> dict:
        self.flush()
        return {"snapshots": self.n_snapshots}

    def write_more(self, sim, result: dict) -> None:
        pr = sim.run
        prof = pr.sampler.averages()
        coord = prof.pop("coord")
        frames = prof.pop("frames")
        pos = "r" if pr.scene.polar else "z"        # the profile position, named so
        for name, arr in prof.items():
            self.point.write_field(name, np.asarray(arr), dims=(pos,), coords={pos: coord})
        result["profile_frames"] = frames
        if self.keep_final:
            self.point.write_checkpoint(flatten_state(pr.state()),
                                        {"snapshots": self.n_snapshots,
                                         "step": int(pr.eng.step), "final": True})
