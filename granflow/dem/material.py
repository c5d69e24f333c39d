"""The contact parameters of section 2.1 as a record."""

from dataclasses import dataclass

from granflow import units


@dataclass(frozen=True)
class Material:
    """Contact parameters {k_n, k_t, e, mu_surf} (section 2.1), in units d = rho_s = P = 1."""

    kn: float = 1e4
    kt_over_kn: float = 0.5
    e: float = 0.1
    mu_surf: float = 0.4

    @property
    def kt(self) -> float:
        return self.kt_over_kn * self.kn

    def tau_c(self, m: float = units.GRAIN_MASS) -> float:
        """The paper's binary collision time of section 2.1 (:func:`granflow.units.tau_c`)."""
        return units.tau_c(self.kn, self.e, m)

    def dt(self, dt_over_tau_c: float) -> float:
        """The time step ``dt_over_tau_c`` tau_c in engine time units (a spec's
        ``run.dt_over_tau_c``)."""
        return float(dt_over_tau_c) * self.tau_c()
