"""What stops a run: the engine's error codes and :class:`EngineError`.

A kernel that finds a failure sets a flag (the code, the grain, the step) instead of raising;
the host reads it after every launch and raises :class:`EngineError` naming the grain and
the step, with the text of :data:`ERR_TEXT`.
"""

ERR_NONE, ERR_OVERFLOW, ERR_NONFINITE, ERR_LOST, ERR_OVERLAP, ERR_CELLS, ERR_CELL_FULL = range(7)
ERR_TEXT = {
    ERR_OVERFLOW: "neighbour list overflow at grain {grain} (more than {cap} pairs); "
                  "raise max_pairs_per_grain",
    ERR_NONFINITE: "non-finite position, velocity or spin of grain {grain}",
    ERR_LOST: "grain {grain} left the domain bounds",
    ERR_OVERLAP: "overlap of grain {grain} exceeds half its radius (bad packing or dt too large)",
    ERR_CELLS: "cell grid too large for the domain bounds (grain {grain} far outside)",
    ERR_CELL_FULL: "the neighbour-list cell of grain {grain} holds more grains than "
                   "granflow.dem.parallel.CELL_CAPACITY (closely overlapping wall grains?)",
}


class EngineError(RuntimeError):
    """A run stopped by a physical or numerical failure (which grain, which step)."""
