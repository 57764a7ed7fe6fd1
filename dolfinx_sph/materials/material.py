"""Materials (EOS + strength + failure + rho0) and the packed table the kernels read."""

import math

import numpy as np
from numba import njit

from . import _checks
from ..constants import ROOM_TEMPERATURE
from .eos import IdealGasEOS, JWLEOS, LinearEOS, MieGruneisenEOS
from .failure import JohnsonCookDamage
from .layout import (EOS_JWL, FAILURE_NONE, KIND_EOS, KIND_FAILURE, KIND_STRENGTH, NKIND,
                     NPARAM, P_G, P_PMIN, P_RHO0, STRENGTH_NONE)
from .strength import J2, Elastic, JohnsonCook

_EOS_TYPES = (LinearEOS, MieGruneisenEOS, JWLEOS, IdealGasEOS)
_STRENGTH_TYPES = (Elastic, J2, JohnsonCook)
_PLASTIC_TYPES = (J2, JohnsonCook)
_FAILURE_TYPES = (JohnsonCookDamage,)


class Material:
    """A material: equation of state, optional strength and failure, reference density.

    Args:
        name: unique name in a table.
        rho0: reference density, kg/m^3.
        eos: LinearEOS, MieGruneisenEOS, JWLEOS or IdealGasEOS.
        strength: None (fluid), Elastic, J2 or JohnsonCook.
        failure: None or JohnsonCookDamage (needs J2 or JohnsonCook strength).
        source: where the constants come from.
        proxy: True when the material stands in for one without data; its name or
            description must then say "proxy".
        p_min: pressure cutoff, Pa (<= 0): the most tensile pressure the EOS may return
            (spall). None: no cutoff.
        description: free text (what was assumed, what is borrowed).

    Raises:
        ValueError: one line naming the material, the argument and the fix.
    """

    def __init__(self, name, rho0, eos, strength=None, failure=None, *, source="",
                 proxy=False, p_min=None, description=""):
        if not isinstance(name, str) or not name:
            raise ValueError(f"Material: name must be a non-empty string, got {name!r}")
        owner = f"Material {name!r}"
        self.name = name
        self.rho0 = _checks.positive(owner, "rho0", rho0, "kg/m^3")
        if not isinstance(eos, _EOS_TYPES):
            raise ValueError(f"{owner}: eos must be one of "
                             f"{', '.join(t.__name__ for t in _EOS_TYPES)}, got {eos!r}")
        if strength is not None and not isinstance(strength, _STRENGTH_TYPES):
            raise ValueError(f"{owner}: strength must be None or one of "
                             f"{', '.join(t.__name__ for t in _STRENGTH_TYPES)}, "
                             f"got {strength!r}")
        if failure is not None:
            if not isinstance(failure, _FAILURE_TYPES):
                raise ValueError(f"{owner}: failure must be None or JohnsonCookDamage, "
                                 f"got {failure!r}")
            if not isinstance(strength, _PLASTIC_TYPES):
                raise ValueError(f"{owner}: JohnsonCookDamage needs a plastic strength "
                                 f"(J2 or JohnsonCook), got {type(strength).__name__}")
        if p_min is None:
            self.p_min = -math.inf
        else:
            self.p_min = _checks.number(owner, "p_min", p_min)
            if self.p_min > 0.0:
                raise ValueError(f"{owner}: p_min must be <= 0 Pa (the most tensile "
                                 f"pressure allowed), got {self.p_min:g}")
        if proxy and "proxy" not in (name + " " + description).lower():
            raise ValueError(f"{owner}: a proxy material must say 'proxy' in its name or "
                             f"description")
        self.eos = eos
        self.strength = strength
        self.failure = failure
        self.source = source
        self.proxy = bool(proxy)
        self.description = description

    @property
    def G(self):
        """Shear modulus, Pa (0 for a fluid)."""
        return 0.0 if self.strength is None else self.strength.G

    @property
    def T_room(self):
        """Initial (room) temperature, K: Johnson-Cook's T_room, else ROOM_TEMPERATURE."""
        if isinstance(self.strength, JohnsonCook):
            return self.strength.T_room
        return ROOM_TEMPERATURE

    @property
    def e_initial(self):
        """Initial specific internal energy, J/kg: e0/rho0 for JWL, else 0."""
        if isinstance(self.eos, JWLEOS):
            return self.eos.e0 / self.rho0
        return 0.0

    def kinds(self):
        """(EOS kind, strength kind, failure kind) integer codes."""
        return (self.eos.kind,
                STRENGTH_NONE if self.strength is None else self.strength.kind,
                FAILURE_NONE if self.failure is None else self.failure.kind)

    def pack(self, row):
        """Write this material into one row (length NPARAM) of the parameter table."""
        row[P_RHO0] = self.rho0
        row[P_PMIN] = self.p_min
        self.eos.pack(row)
        if self.strength is not None:
            self.strength.pack(row)
        if self.failure is not None:
            self.failure.pack(row)

    def __repr__(self):
        parts = [f"{self.name!r}", f"rho0={self.rho0:g}", repr(self.eos)]
        if self.strength is not None:
            parts.append(repr(self.strength))
        if self.failure is not None:
            parts.append(repr(self.failure))
        if self.proxy:
            parts.append("proxy=True")
        return f"Material({', '.join(parts)})"


class MaterialTable:
    """A list of materials packed into the arrays the kernels read.

    Attributes:
        materials: the materials, in table order (index = material id).
        params: (nmat, NPARAM) float64.
        kinds: (nmat, 3) int64: EOS, strength and failure kind of each material.

    Args:
        materials: non-empty sequence of Material with unique names.
    """

    def __init__(self, materials):
        materials = list(materials)
        if not materials:
            raise ValueError("MaterialTable: give at least one Material")
        for mat in materials:
            if not isinstance(mat, Material):
                raise ValueError(f"MaterialTable: every entry must be a Material, got {mat!r}")
        names = [mat.name for mat in materials]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise ValueError(f"MaterialTable: material names must be unique, repeated: "
                             f"{', '.join(dup)}")
        self.materials = materials
        self.params = np.zeros((len(materials), NPARAM))
        self.kinds = np.zeros((len(materials), NKIND), dtype=np.int64)
        for m, mat in enumerate(materials):
            mat.pack(self.params[m])
            self.kinds[m] = mat.kinds()

    def __len__(self):
        return len(self.materials)

    def __getitem__(self, m):
        return self.materials[m]

    @property
    def names(self):
        """Material names in table order."""
        return [mat.name for mat in self.materials]

    def index(self, name):
        """Material id of ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"MaterialTable: no material named {name!r}; have "
                             f"{', '.join(self.names)}") from None

    def is_explosive(self, m):
        """True if material ``m`` has a JWL EOS (its pressure is scaled by burn)."""
        return self.kinds[m, KIND_EOS] == EOS_JWL

    def has_strength(self, m):
        """True if material ``m`` carries deviatoric stress."""
        return self.kinds[m, KIND_STRENGTH] != STRENGTH_NONE

    def has_failure(self, m):
        """True if material ``m`` has a damage model."""
        return self.kinds[m, KIND_FAILURE] != FAILURE_NONE

    def wave_speed(self, state):
        """Longitudinal wave speed sqrt(c^2 + 4G/(3 rho)) of every point of ``state``."""
        return longitudinal_wave_speed(self.params, self.kinds, state.mat, state.rho,
                                       state.c)


@njit
def shear_modulus(params, m):
    """Shear modulus of material ``m`` (or array of ids), Pa; 0 for fluids."""
    return params[m, P_G]


@njit
def longitudinal_wave_speed(params, kinds, mat, rho, c):
    """Longitudinal wave speed ``sqrt(c^2 + 4 G / (3 rho))`` for the time step.

    Works on one point (scalars) or a batch (arrays). ``G`` is 0 for fluids; failed
    points keep their G, which errs on the safe (smaller) time step.

    Args:
        params: parameter table.
        kinds: kind table (kept for the contract; G = 0 already marks fluids).
        mat: material id(s).
        rho: density, kg/m^3.
        c: bulk sound speed from the EOS, m/s.
    """
    G = params[mat, P_G]
    return np.sqrt(c * c + 4.0 * G / (3.0 * rho))
