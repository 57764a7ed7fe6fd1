"""Material-point driver: homogeneous deformation at a constant velocity gradient.

It plays the part of the discretisation for checks of the constitutive models: it
advances the density exactly (``rho <- rho exp(-tr L dt)``) and adds the volumetric work
``-p tr(D) dt / rho`` before each point update, as FE and SPH do. It calls the serial
kernel: its batches are small.
"""

import numpy as np

from .kernel import update_points_serial

#: Fields :func:`drive` can record after every step.
RECORDABLE = ("sigma", "S", "p", "c", "rho", "e", "eps_p", "T", "damage")


def drive(table, state, L, dt, nsteps, record=("sigma",)):
    """Apply the velocity gradient ``L`` to every point of ``state`` for ``nsteps`` steps.

    Args:
        table: MaterialTable.
        state: MaterialState, advanced in place.
        L: (3, 3) velocity gradient applied to all points, or (N, 3, 3), 1/s.
        dt: time step, s.
        nsteps: number of steps.
        record: names from RECORDABLE; "sigma" is the Cauchy stress -p I + S.

    Returns:
        dict name -> array of shape (nsteps + 1, ...) holding the initial value and the
        value after each step.
    """
    unknown = [r for r in record if r not in RECORDABLE]
    if unknown:
        raise ValueError(f"drive: cannot record {', '.join(unknown)}; choose from "
                         f"{', '.join(RECORDABLE)}")
    n = len(state)
    Lb = np.empty((n, 3, 3))
    Lb[:] = L
    trd = np.trace(Lb, axis1=1, axis2=2)
    growth = np.exp(-trd * dt)
    history = {name: [_value(state, name)] for name in record}
    for _ in range(nsteps):
        state.rho *= growth
        state.e -= state.p * trd * dt / state.rho
        update_points_serial(table.params, table.kinds, state.mat, Lb, dt, state.rho, state.e,
                             state.S, state.p, state.c, state.eps_p, state.T, state.damage,
                             state.burn)
        for name in record:
            history[name].append(_value(state, name))
    return {name: np.array(values) for name, values in history.items()}


def _value(state, name):
    if name == "sigma":
        return state.S - state.p[:, None, None] * np.eye(3)
    return getattr(state, name).copy()

