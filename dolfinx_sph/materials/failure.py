"""Johnson-Cook cumulative damage (Johnson & Cook, Eng. Fract. Mech. 21 (1985) 31-48).

``D += d eps_p / eps_f`` with
``eps_f = (D1 + D2 exp(D3 sigma*)) (1 + D4 ln epsdot*) (1 + D5 T*)``, triaxiality
``sigma* = -p / sigma_eq``, ``epsdot* = max(epsdot_p / epsdot0, 1)``. A point with
D >= 1 has failed: from then on it carries no deviatoric stress and no tension (p >= 0).
"""

import math
from dataclasses import dataclass, field
from typing import ClassVar

from numba import njit

from . import _checks
from ..constants import JC_REFERENCE_STRAIN_RATE
from .layout import FAILURE_JOHNSON_COOK, JCD_D1, JCD_D2, JCD_D3, JCD_D4, JCD_D5, JCD_EPSDOT0

#: Smallest failure strain used in the damage increment. A constant set can give
#: eps_f <= 0 at high triaxiality (D1 < 0); that point then fails in the step instead of
#: dividing by zero.
FAILURE_STRAIN_MIN = 1.0e-9


@dataclass(frozen=True)
class JohnsonCookDamage:
    """Johnson-Cook damage constants D1..D5.

    Args:
        D1, D2, D3, D4, D5: the five constants (D3 is usually negative).
        epsdot0: reference plastic strain rate of the rate term, 1/s (keyword only).
    """

    D1: float
    D2: float
    D3: float
    D4: float
    D5: float
    epsdot0: float = field(default=JC_REFERENCE_STRAIN_RATE, kw_only=True)
    kind: ClassVar[int] = FAILURE_JOHNSON_COOK

    def __post_init__(self):
        owner = "JohnsonCookDamage"
        for name in ("D1", "D2", "D3", "D4", "D5"):
            object.__setattr__(self, name, _checks.number(owner, name, getattr(self, name)))
        object.__setattr__(self, "epsdot0",
                           _checks.positive(owner, "epsdot0", self.epsdot0, "1/s"))
        if self.D1 + self.D2 <= 0.0:
            raise ValueError(f"{owner}: D1 + D2 (failure strain at zero triaxiality) must "
                             f"be > 0, got {self.D1 + self.D2:g}")

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[JCD_D1] = self.D1
        row[JCD_D2] = self.D2
        row[JCD_D3] = self.D3
        row[JCD_D4] = self.D4
        row[JCD_D5] = self.D5
        row[JCD_EPSDOT0] = self.epsdot0

    def failure_strain(self, triaxiality, epsdot_p=0.0, T_star=0.0):
        """Failure strain of the formula (Python, for checks and tests).

        Args:
            triaxiality: sigma* = -p / sigma_eq.
            epsdot_p: plastic strain rate, 1/s.
            T_star: homologous temperature in [0, 1].
        """
        rate = max(epsdot_p / self.epsdot0, 1.0)
        return ((self.D1 + self.D2 * math.exp(self.D3 * triaxiality))
                * (1.0 + self.D4 * math.log(rate)) * (1.0 + self.D5 * T_star))


@njit
def jc_failure_strain(params, m, triaxiality, deps, dt, T_star):
    """Johnson-Cook failure strain of material ``m`` (floored at FAILURE_STRAIN_MIN).

    Args:
        params: parameter table.
        m: material index.
        triaxiality: sigma* = -p / sigma_eq.
        deps: plastic strain increment of the step (its rate enters the D4 term).
        dt: time step, s.
        T_star: homologous temperature in [0, 1] (0 for materials without one).
    """
    rate = max(deps / (dt * params[m, JCD_EPSDOT0]), 1.0)
    ef = ((params[m, JCD_D1] + params[m, JCD_D2] * math.exp(params[m, JCD_D3] * triaxiality))
          * (1.0 + params[m, JCD_D4] * math.log(rate)) * (1.0 + params[m, JCD_D5] * T_star))
    return max(ef, FAILURE_STRAIN_MIN)
