"""Figures of merit computed from time histories (demos, benchmarks and the report).

``high_frequency_fraction`` makes "smooth and non-oscillatory" a number: the fraction of
a signal's energy above a cut-off frequency, after the straight line through its end
values is removed (otherwise the jump of the periodic extension that the discrete Fourier
transform assumes would put energy at every frequency).
"""

import numpy as np


def _uniform(t, signal, samples):
    t = np.asarray(t, dtype=np.float64)
    signal = np.asarray(signal, dtype=np.float64)
    if t.ndim != 1 or t.shape != signal.shape or len(t) < 4:
        raise ValueError("need matching 1-D arrays t and signal with at least 4 samples")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("t must increase strictly (one sample per instant)")
    grid = np.linspace(t[0], t[-1], samples or len(t))
    return grid, np.interp(grid, t, signal)


def high_frequency_fraction(t, signal, cutoff, *, samples=None):
    """Fraction of the energy of ``signal(t)`` above ``cutoff`` (Hz), in [0, 1].

    The signal is resampled on a uniform grid (``samples`` points, default len(t)); the
    line through its first and last values is subtracted; the fraction is
    sum |S_k|^2 over f_k > cutoff divided by sum |S_k|^2 over f_k > 0.

    0 means all the signal's variation is slower than the cut-off; a signal with
    oscillations at the time step's scale gives a large value.
    """
    if not cutoff > 0.0:
        raise ValueError(f"cutoff = {cutoff} Hz must be > 0")
    grid, s = _uniform(t, signal, samples)
    scale = np.max(np.abs(s))
    s = s - (s[0] + (s[-1] - s[0]) * (grid - grid[0]) / (grid[-1] - grid[0]))
    if np.max(np.abs(s)) <= 1e-12 * scale:
        return 0.0  # a straight line: what is left is round-off
    spectrum = np.abs(np.fft.rfft(s)) ** 2
    freq = np.fft.rfftfreq(len(s), d=grid[1] - grid[0])
    total = spectrum[freq > 0.0].sum()
    if total == 0.0:
        return 0.0
    return float(spectrum[freq > cutoff].sum() / total)


def rate(t, value):
    """Centred rate of change of value(t) at the midpoints: (t_mid, d value / dt)."""
    t = np.asarray(t, dtype=np.float64)
    value = np.asarray(value, dtype=np.float64)
    dt = np.diff(t)
    keep = dt > 0.0
    return (0.5 * (t[1:] + t[:-1]))[keep], (np.diff(value, axis=0)[keep].T / dt[keep]).T


def energy_error(total, reference):
    """Largest drift of the total energy from its first value, over ``reference`` (J)."""
    total = np.asarray(total, dtype=np.float64)
    if not reference > 0.0:
        raise ValueError(f"reference energy {reference} must be > 0")
    return float(np.max(np.abs(total - total[0])) / reference)
