"""Figures of merit from histories: smoothness, rates, energy drift."""

import numpy as np
import pytest

from dolfinx_sph.analysis import energy_error, high_frequency_fraction, rate


def test_high_frequency_fraction_separates_a_smooth_and_a_ringing_signal():
    t = np.linspace(0.0, 10e-6, 2001)
    smooth = np.sin(np.pi * t / 10e-6)                 # 50 kHz half wave
    ringing = smooth + 0.1 * np.sin(2 * np.pi * 20e6 * t)
    assert high_frequency_fraction(t, smooth, 2e6) < 1e-3
    # a 10 % ripple at 20 MHz on a unit half sine: energy ratio 0.005 / (0.5 * 0.19 + 0.005)
    frac = high_frequency_fraction(t, ringing, 2e6)
    assert 0.03 < frac < 0.07
    # a ramp is all trend: nothing left once the end-to-end line is removed
    assert high_frequency_fraction(t, 3.0 * t, 2e6) == 0.0


def test_rate_and_energy_error():
    t = np.linspace(0.0, 1.0, 11)
    tm, d = rate(t, t**2)
    assert np.allclose(d, 2.0 * tm)
    assert energy_error([10.0, 10.5, 9.0], 20.0) == pytest.approx(0.05)
    with pytest.raises(ValueError, match="increase strictly"):
        high_frequency_fraction([0, 1, 1, 2], [0, 1, 2, 3], 1.0)
