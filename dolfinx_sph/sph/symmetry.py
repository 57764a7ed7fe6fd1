"""Symmetry planes by mirror (image) particles.

A symmetry plane ``x[axis] = position`` is represented by the mirror images of the
particles within one kernel support of it: position and velocity reflected, the same mass,
density, h, energy, pressure and sound speed, the stress tensors reflected
(``T'_ab = s_a s_b T_ab`` with ``s = -1`` on the plane's axis). Images are neighbours of
the real particles in every pass and get no rates of their own. With several planes the
images of images (corners, edges) are made too, for the particles within reach of all
the planes involved.

The pair forces between a particle and the images are those of the full, symmetric problem,
so half a symmetric problem with a plane equals the full one (test: Noh and a block
hitting a plane against the two-body problem).
"""

import itertools

import numpy as np

from .equations import symmetric_entries

#: Largest number of symmetry planes (one per axis in 3-D).
MAX_PLANES = 3


class SymmetryPlane:
    """A plane ``x[axis] = position`` across which the problem is mirror symmetric.

    Args:
        axis: coordinate normal to the plane (0, 1 or 2).
        position: the plane's coordinate, m.
    """

    def __init__(self, *, axis, position=0.0):
        if int(axis) != axis or not 0 <= axis < 3:
            raise ValueError(f"SymmetryPlane: axis must be 0, 1 or 2, got {axis!r}")
        self.axis = int(axis)
        self.position = float(position)


def check_planes(planes, dim):
    """The planes as a tuple, checked against the dimension.

    Raises:
        ValueError: for an axis beyond dim, two planes on one axis or too many planes.
    """
    planes = tuple(planes or ())
    axes = [p.axis for p in planes]
    if len(planes) > MAX_PLANES or len(set(axes)) != len(axes) or any(a >= dim for a in axes):
        raise ValueError(f"SPHSolver: symmetry planes need distinct axes below dim = {dim}, "
                         f"got axes {axes}")
    return planes


class Images:
    """Mirror images of the particles near the symmetry planes at one state.

    Attributes:
        src: (Ni,) index of each image's particle.
        sign: (Ni, dim) +1/-1 per axis; offset: (Ni, dim): ``x' = sign x + offset``.
        x, v, m, rho, h, c, e, p: image arrays; P, R: (Ni, n_sym) reflected tensors,
            packed.
    """

    def __init__(self, planes, x, h, reach):
        n, dim = x.shape
        src, sign, offset = [], [], []
        for k in range(1, len(planes) + 1):
            for subset in itertools.combinations(planes, k):
                near = np.ones(n, dtype=bool)
                s = np.ones(dim)
                o = np.zeros(dim)
                for p in subset:
                    near &= np.abs(x[:, p.axis] - p.position) < reach
                    s[p.axis] = -1.0
                    o[p.axis] = 2.0 * p.position
                idx = np.nonzero(near)[0]
                src.append(idx)
                sign.append(np.broadcast_to(s, (idx.shape[0], dim)))
                offset.append(np.broadcast_to(o, (idx.shape[0], dim)))
        self.src = np.concatenate(src) if src else np.zeros(0, dtype=np.int64)
        self.sign = np.ascontiguousarray(np.concatenate(sign)) if sign else np.zeros((0, dim))
        self.offset = (np.ascontiguousarray(np.concatenate(offset)) if offset
                       else np.zeros((0, dim)))

    def __len__(self):
        return self.src.shape[0]

    def positions(self, x):
        """Reflected positions of the images' particles at positions x."""
        return self.sign * x[self.src] + self.offset

    def velocities(self, v):
        """Reflected velocities of the images' particles at velocities v."""
        return self.sign * v[self.src]

    def tensors(self, T):
        """Reflected symmetric tensors ``s_a s_b T_ab`` of the images' particles, from and
        to the packed entries (:func:`.equations.pack_symmetric`)."""
        rows, cols = symmetric_entries(self.sign.shape[1])
        return self.sign[:, rows] * self.sign[:, cols] * T[self.src]

    def set_state(self, x, v, ps, P, R):
        """Image arrays from positions x, velocities v, the scalars of ps and P, R."""
        self.x = self.positions(x)
        self.v = self.velocities(v)
        for name in ("m", "rho", "h", "c", "e", "p"):
            setattr(self, name, np.ascontiguousarray(getattr(ps, name)[self.src]))
        self.P = np.ascontiguousarray(self.tensors(P))
        self.R = np.ascontiguousarray(self.tensors(R)) if R.shape[0] == ps.n else R
