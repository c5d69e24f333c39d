"""mu-fields and domains of the four configurations (sections 3 and 4).

Every mu-field of the paper is mu_wall times a fixed, non-negative shape:

* inclined plane  (section 3):   mu(z) = tan(theta)                       z in [0, H]
* planar + gravity (eq. 9):      mu(z) = mu_wall / (1 + z / ell)           z in [0, inf)
* annular shear   (eq. 13):      mu(r) = mu_wall (R / r)^2                 r in [R, inf)
* vertical chute  (eq. 17):      mu(x) = mu_wall |x| / (W / 2)            x in [-W/2, W/2]

Lengths are in grain diameters d.  Because mu = mu_wall * shape with shape >= 0, the growth
rate lambda of eq. (6) increases strictly with mu_wall (Rayleigh quotient), which is what
makes the flow threshold a unique, well-bracketed root.

A :class:`Problem` bundles the domain, its boundary conditions and the fields; two builders
give the domain of the linear-stability threshold (semi-infinite where the paper's is) and
the finite DEM cell used for steady flow curves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

CONFIGS = ("inclined", "planar_gravity", "annular", "chute")
#: the configurations with a steady NGF solution in a finite cell driven at mu_wall (the
#: flow curves of eqs. (2)+(3)); the inclined plane's layer is solved for its threshold only
STEADY_CONFIGS = ("planar_gravity", "annular", "chute")

#: the quantity a configuration's "size" stands for (in grain diameters)
SIZE_NAME = {"inclined": "H/d", "planar_gravity": "ell/d", "annular": "R/d", "chute": "W/d"}

NEUMANN = "neumann"
DIRICHLET = "dirichlet"

#: paper's DEM cells (section 2.2, 4.1-4.3)
PLANAR_CELL_HEIGHT = 60.0
ANNULAR_OUTER_RATIO = 2.0
ANNULAR_OUTER_RATIO_SMALL = 4.0  # R/d = 11 uses R_o = 4R (section 4.2)


@dataclass(frozen=True)
class Problem:
    """A 1D NGF problem: domain [x0, x1] (x1 may be inf), geometry and boundary conditions.

    ``geometry`` is "cartesian" (Laplacian g'') or "polar" (Laplacian (1/r)(r g')').
    ``shape(x)`` gives mu(x) / mu_wall; ``pressure(x)`` gives P(x) / P_wall, used by the
    g^2 term of eq. (3).  ``wall`` is the coordinate of the driving wall, where mu_wall acts.
    """

    config: str
    size: float
    x0: float
    x1: float
    geometry: str
    bc0: str
    bc1: str
    shape: Callable[[np.ndarray], np.ndarray]
    pressure: Callable[[np.ndarray], np.ndarray]

    def mu(self, x, mu_wall: float) -> np.ndarray:
        return mu_wall * self.shape(np.asarray(x, dtype=float))

    @property
    def semi_infinite(self) -> bool:
        return math.isinf(self.x1)

    def with_end(self, x1: float, bc1: str) -> "Problem":
        """The same problem on [x0, x1] with condition bc1 there (truncation of a far field)."""
        return Problem(self.config, self.size, self.x0, x1, self.geometry, self.bc0, bc1,
                       self.shape, self.pressure)


def _ones(x):
    return np.ones_like(np.asarray(x, dtype=float))


def check_config(config: str) -> str:
    if config not in CONFIGS:
        raise ValueError(f"unknown configuration {config!r}; allowed: {', '.join(CONFIGS)}")
    return config


def check_size(config: str, size: float) -> float:
    size = float(size)
    if not (math.isfinite(size) and size > 0):
        raise ValueError(f"size {SIZE_NAME[config]} must be a finite number > 0, got {size}")
    return size


def threshold_problem(config: str, size: float) -> Problem:
    """The domain on which the paper computes the flow threshold (sections 3, 4.1-4.3).

    inclined: z in [0, H], Neumann at the free surface z = 0, Dirichlet at the base z = H (eq. 8).
    planar_gravity: z in [0, inf), Neumann at the moving wall, g -> 0 far away (eq. 12).
    annular: r in [R, inf), Neumann at the inner wall, g -> 0 far away (eq. 16).
    chute: x in [0, W/2], symmetry (Neumann) at the centre, Neumann at the wall (eq. 19).
    """
    check_config(config)
    s = check_size(config, size)
    if config == "inclined":
        return Problem(config, s, 0.0, s, "cartesian", NEUMANN, DIRICHLET, _ones,
                       lambda z: np.asarray(z, dtype=float) / s)
    if config == "planar_gravity":
        return Problem(config, s, 0.0, math.inf, "cartesian", NEUMANN, DIRICHLET,
                       lambda z: 1.0 / (1.0 + np.asarray(z, dtype=float) / s),
                       lambda z: 1.0 + np.asarray(z, dtype=float) / s)
    if config == "annular":
        return Problem(config, s, s, math.inf, "polar", NEUMANN, DIRICHLET,
                       lambda r: (s / np.asarray(r, dtype=float)) ** 2, _ones)
    return Problem(config, s, 0.0, 0.5 * s, "cartesian", NEUMANN, NEUMANN,
                   lambda x: np.abs(np.asarray(x, dtype=float)) / (0.5 * s), _ones)


def annular_outer_ratio(R: float) -> float:
    """R_o / R of the paper's annular cells: 4 for R/d = 11, 2 otherwise (section 4.2)."""
    return ANNULAR_OUTER_RATIO_SMALL if R <= 11.0 + 1e-9 else ANNULAR_OUTER_RATIO


def cell_problem(config: str, size: float, *, height: float | None = None,
                 outer_ratio: float | None = None) -> Problem:
    """The finite DEM cell of the paper, Neumann fluidity conditions at both walls (section 3).

    planar_gravity: 0 <= z <= H (H = 60 d), moving wall at z = 0, fixed wall at z = H.
    annular: R <= r <= R_o (R_o = 2R; 4R for R/d = 11), inner wall driven, outer wall fixed.
    chute: the full width -W/2 <= x <= W/2, both walls fixed.
    inclined: the layer itself, as in :func:`threshold_problem`.
    """
    check_config(config)
    s = check_size(config, size)
    if config == "planar_gravity":
        H = PLANAR_CELL_HEIGHT if height is None else float(height)
        return threshold_problem(config, s).with_end(H, NEUMANN)
    if config == "annular":
        ratio = annular_outer_ratio(s) if outer_ratio is None else float(outer_ratio)
        if ratio <= 1.0:
            raise ValueError(f"outer radius ratio R_o/R must be > 1, got {ratio}")
        return threshold_problem(config, s).with_end(ratio * s, NEUMANN)
    if config == "chute":
        return Problem(config, s, -0.5 * s, 0.5 * s, "cartesian", NEUMANN, NEUMANN,
                       lambda x: np.abs(np.asarray(x, dtype=float)) / (0.5 * s), _ones)
    return threshold_problem(config, s)
