"""The contact parameters of section 2.1 as a record."""

import math
from dataclasses import dataclass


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

    def tau_c(self, m: float = math.pi / 4) -> float:
        """tau_c = sqrt(m (pi^2 + ln^2 e) / (4 k_n)) as printed in section 2.1."""
        return math.sqrt(m * (math.pi**2 + math.log(self.e) ** 2) / (4.0 * self.kn))
