"""SPH smoothing kernels: cubic spline (M4) and Wendland C2 in 1, 2 and 3 dimensions.

Both kernels have compact support of radius ``SUPPORT * h`` with ``SUPPORT = 2``. They
are written as ``W(r, h) = sigma_d / h**d * w(q)`` with ``q = r / h``. Kernel values are
clipped powers without branches on ``q``; the cubic spline's gradient has one branch (the
Wendland kernel none).

Sources:
    Cubic spline: Monaghan & Lattanzio, "A refined particle method for astrophysical
    problems", A&A 149 (1985) 135; normalisations 2/3, 10/(7 pi), 1/pi.
    Wendland C2: Wendland, "Piecewise polynomial, positive definite and compactly
    supported radial functions of minimal degree", Adv. Comput. Math. 4 (1995) 389;
    normalisations for support 2h from Dehnen & Aly, MNRAS 425 (2012) 1068, table 1:
    5/8 (1-D), 7/(4 pi) (2-D), 21/(16 pi) (3-D).
"""

import math

import numpy as np
from numba import njit

#: Kernel code of the cubic spline (M4 B-spline).
CUBIC_SPLINE = 0
#: Kernel code of the Wendland C2 kernel.
WENDLAND_C2 = 1
#: Kernel support radius in units of the smoothing length h (both kernels).
SUPPORT = 2.0

KERNEL_NAMES = {"cubic_spline": CUBIC_SPLINE, "wendland_c2": WENDLAND_C2}


def build_tag(kind, dim):
    """The tag of the passes compiled for kernel code ``kind`` in ``dim`` dimensions
    ("wendland_c2_3d"), for :func:`dolfinx_sph._jit.specialisation`."""
    name = next(name for name, code in KERNEL_NAMES.items() if code == kind)
    return f"{name}_{dim}d"

_CUBIC_NORM = np.array([2.0 / 3.0, 10.0 / (7.0 * math.pi), 1.0 / math.pi])
_WENDLAND_NORM = np.array([5.0 / 8.0, 7.0 / (4.0 * math.pi), 21.0 / (16.0 * math.pi)])


def kernel_code(kernel):
    """Kernel code of a kernel name ('cubic_spline' or 'wendland_c2') or code.

    Raises:
        ValueError: for an unknown kernel.
    """
    if isinstance(kernel, str):
        if kernel not in KERNEL_NAMES:
            raise ValueError(
                f"unknown SPH kernel {kernel!r}; use one of {sorted(KERNEL_NAMES)}"
            )
        return KERNEL_NAMES[kernel]
    if kernel not in (CUBIC_SPLINE, WENDLAND_C2):
        raise ValueError(f"unknown SPH kernel code {kernel!r}; use CUBIC_SPLINE or WENDLAND_C2")
    return int(kernel)


@njit(cache=True)
def kernel_norm(kind, dim):
    """Normalisation sigma_d of the kernel (W = sigma_d / h**d * w(q))."""
    if kind == CUBIC_SPLINE:
        return _CUBIC_NORM[dim - 1]
    return _WENDLAND_NORM[dim - 1]


@njit(cache=True)
def shape(kind, dim, q):
    """Dimensionless kernel shape w(q), zero for q >= 2."""
    if kind == CUBIC_SPLINE:
        a = max(2.0 - q, 0.0)
        b = max(1.0 - q, 0.0)
        return 0.25 * a * a * a - b * b * b
    a = max(1.0 - 0.5 * q, 0.0)
    if dim == 1:
        return a * a * a * (1.5 * q + 1.0)
    a2 = a * a
    return a2 * a2 * (2.0 * q + 1.0)


@njit(cache=True)
def dshape_over_q(kind, dim, q, inv_q):
    """(1/q) dw/dq, finite at q = 0; zero for q >= 2.

    The gradient is ``grad_i W_ij = sigma_d / h**(d+2) * dshape_over_q(q) * (x_i - x_j)``.
    ``inv_q`` is 1/q where q >= 1 (any value below): the caller forms it off the square
    root's path (:func:`.equations._pair_kernel`).
    """
    if kind == CUBIC_SPLINE:
        # dw/dq = -3/4 (2-q)_+^2 + 3 (1-q)_+^2, which is q (-3 + 9/4 q) for q < 1. Both
        # branches are evaluated and one selected: no mispredicted jump in the pair loops.
        a = max(2.0 - q, 0.0)
        inner = -3.0 + 2.25 * q
        outer = -0.75 * a * a * inv_q
        return inner if q < 1.0 else outer
    a = max(1.0 - 0.5 * q, 0.0)
    if dim == 1:
        return -3.0 * a * a
    return -5.0 * a * a * a


@njit(cache=True)
def kernel_value(kind, dim, r, h):
    """W(r, h)."""
    return kernel_norm(kind, dim) / h**dim * shape(kind, dim, r / h)


@njit(cache=True)
def kernel_gradient_factor(kind, dim, r, h):
    """F with grad_i W_ij = F (x_i - x_j) for |x_i - x_j| = r."""
    q = r / h
    return kernel_norm(kind, dim) / h ** (dim + 2) * dshape_over_q(kind, dim, q,
                                                                   1.0 / max(q, 1.0))
