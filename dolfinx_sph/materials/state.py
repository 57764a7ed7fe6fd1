"""MaterialState: the structure of arrays for a batch of material points."""

from dataclasses import dataclass

import numpy as np

from .eos import eos_update
from .kernel import update_points


@dataclass
class MaterialState:
    """State of N material points (see the table in docs/architecture.md).

    Attributes:
        rho: (N,) density, kg/m^3.
        e: (N,) specific internal energy, J/kg.
        S: (N, 3, 3) deviatoric Cauchy stress, Pa.
        p: (N,) pressure, Pa (positive in compression).
        c: (N,) bulk sound speed, m/s.
        eps_p: (N,) equivalent plastic strain.
        T: (N,) temperature, K.
        damage: (N,) Johnson-Cook damage.
        burn: (N,) burn fraction scaling the JWL pressure.
        mat: (N,) int32 material id.
    """

    rho: np.ndarray
    e: np.ndarray
    S: np.ndarray
    p: np.ndarray
    c: np.ndarray
    eps_p: np.ndarray
    T: np.ndarray
    damage: np.ndarray
    burn: np.ndarray
    mat: np.ndarray

    @classmethod
    def create(cls, table, mat_ids, *, e=None, T=None, burn=None):
        """Initial state: rho = rho0, S = 0, eps_p = 0, damage = 0, p and c from the EOS.

        Args:
            table: MaterialTable.
            mat_ids: (N,) material id per point.
            e: specific energy, J/kg (scalar or (N,)); default 0, or e0/rho0 for JWL.
            T: temperature, K (scalar or (N,)); default the material's T_room.
            burn: burn fraction (scalar or (N,)); default 1 (a programmed burn sets 0).

        Raises:
            ValueError: for an id outside the table.
        """
        mat = np.ascontiguousarray(mat_ids, dtype=np.int32).reshape(-1)
        n = mat.shape[0]
        if n and (mat.min() < 0 or mat.max() >= len(table)):
            bad = mat[(mat < 0) | (mat >= len(table))][0]
            raise ValueError(f"MaterialState.create: material id {bad} is outside the table "
                             f"of {len(table)} materials (ids 0..{len(table) - 1})")
        rho = np.array([m.rho0 for m in table.materials])[mat]
        e0 = np.array([m.e_initial for m in table.materials])[mat] if e is None else e
        T0 = np.array([m.T_room for m in table.materials])[mat] if T is None else T
        state = cls(rho=rho,
                    e=_full(n, e0),
                    S=np.zeros((n, 3, 3)),
                    p=np.zeros(n),
                    c=np.zeros(n),
                    eps_p=np.zeros(n),
                    T=_full(n, T0),
                    damage=np.zeros(n),
                    burn=_full(n, 1.0 if burn is None else burn),
                    mat=mat)
        eos_update(table.params, table.kinds, mat, state.rho, state.e, state.burn, state.p,
                   state.c)
        return state

    def __len__(self):
        return self.mat.shape[0]

    def update(self, table, L, dt):
        """Advance every point by one step with :func:`update_points` (in place).

        Args:
            table: the MaterialTable the ids refer to.
            L: (N, 3, 3) mid-step velocity gradient, 1/s.
            dt: time step, s.
        """
        update_points(table.params, table.kinds, self.mat, L, dt, self.rho, self.e, self.S,
                      self.p, self.c, self.eps_p, self.T, self.damage, self.burn)


def _full(n, value):
    """(n,) float64 copy of a scalar or an (n,) array."""
    out = np.empty(n)
    out[:] = value
    return out
