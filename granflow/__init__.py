"""granflow: 2D DEM of stiff frictional disks and the nonlocal granular fluidity (NGF) model.

Reproduces Liu & Henann, "Size-dependence of the flow threshold in dense granular
materials", Soft Matter 14, 5294 (2018).
"""

import os as _os

__version__ = "0.1.0"

# Taichi prints "[Taichi] version ..., llvm ..., commit ..." on stdout when it is imported,
# which breaks `--json` output and anything that reads granflow's stdout.  Off unless the
# user asks for it (ENABLE_TAICHI_HEADER_PRINT=1); set here, before any granflow module can
# import taichi.  (ti.init's "[Taichi] Starting on arch=..." line has no switch:
# granflow.dem.backend swallows it.)
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
del _os
