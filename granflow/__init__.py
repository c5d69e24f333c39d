"""granflow: 2D DEM of stiff frictional disks and the nonlocal granular fluidity (NGF) model.

Reproduces Liu & Henann, "Size-dependence of the flow threshold in dense granular
materials", Soft Matter 14, 5294 (2018).
"""

__version__ = "0.1.0"
