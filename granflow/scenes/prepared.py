"""What every prepared packing and every scene share (one place instead of one copy each).

* :class:`PreparedGrains` -- a prepared packing's arrays in the engine's order (free grains,
  then wall grains by wall), its counts, material and crash-safe npz persistence.  A subclass
  is a dataclass with the array fields ``x, radius, kind, v, omega``, its geometry scalars
  (``SCALARS``), ``params`` (a dataclass of ``PARAMS``) and ``info``, and sets ``VERSION``.
* :class:`SceneGrains` -- the counts and bulk numbers a scene reads from its packing.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np


class PreparedGrains:
    """Mixin of the prepared packings (:class:`~granflow.scenes.channel.packing.Packing`,
    :class:`~granflow.scenes.annular.packing.AnnularPacking`)."""

    #: geometry scalars stored next to the arrays (set by the subclass)
    SCALARS: tuple[str, ...] = ()
    #: the parameters' dataclass, and the preparation version stored in the file
    PARAMS: type = object
    VERSION: int = 0

    @property
    def n_free(self) -> int:
        return int(np.sum(self.kind == 0))

    @property
    def n_total(self) -> int:
        return int(self.kind.size)

    @property
    def free_mass(self) -> float:
        """Total mass of the free grains (rho_s = 1: their area)."""
        r = self.radius[self.kind == 0]
        return float(np.sum(np.pi * r * r))

    def material(self, mu_surf: float | None = None):
        """The contact parameters the packing was prepared with (``mu_surf`` overridden)."""
        from granflow.dem import Material

        p = self.params
        return Material(kn=p.kn, kt_over_kn=p.kt_over_kn, e=p.e,
                        mu_surf=p.mu_surf if mu_surf is None else mu_surf)

    def save(self, path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        with open(tmp, "wb") as fh:
            np.savez(fh, x=self.x, radius=self.radius, kind=self.kind, v=self.v,
                     omega=self.omega, **{k: getattr(self, k) for k in self.SCALARS},
                     params=json.dumps(asdict(self.params)), info=json.dumps(self.info),
                     version=self.VERSION)
        os.replace(tmp, path)  # atomic: a concurrent reader never sees half a file

    @classmethod
    def load(cls, path):
        with np.load(path) as z:
            params = cls.PARAMS(**json.loads(str(z["params"])))
            return cls(x=z["x"], radius=z["radius"], kind=z["kind"], v=z["v"],
                       omega=z["omega"], **{k: float(z[k]) for k in cls.SCALARS},
                       params=params, info=json.loads(str(z["info"])))


class SceneGrains:
    """Mixin of the scenes: counts and bulk numbers of their ``packing``."""

    @property
    def n_free(self) -> int:
        return self.packing.n_free

    @property
    def free_mass(self) -> float:
        return self.packing.free_mass

    @property
    def phi(self) -> float:
        """The packing's bulk packing fraction (each packing says where it is measured)."""
        return float(self.packing.phi)
