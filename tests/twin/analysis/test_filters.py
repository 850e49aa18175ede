"""The metrics' own filters against ``scipy.signal`` (the independent reference they follow)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from twin.analysis.filters import butter_sos, medfilt, sosfiltfilt

# order, cut-off(s), type, sample rate: the metrics' (4th-order low-pass at 3.5x the first
# mode, 3rd-order band-pass around it, both at 2 kHz) and odd orders (a first-order section)
DESIGNS = [
    (4, 5.0, "lowpass", 2000.0),
    (3, (0.72, 2.88), "bandpass", 2000.0),
    (3, 40.0, "lowpass", 1000.0),
    (1, 3.0, "lowpass", 500.0),
    (5, 300.0, "lowpass", 2000.0),
    (2, (10.0, 50.0), "bandpass", 400.0),
]


@pytest.mark.parametrize("design", DESIGNS)
def test_butterworth_sections_are_scipys(design: tuple) -> None:
    order, cut, btype, fs = design
    ours = butter_sos(order, cut, btype, fs)
    ref = scipy.signal.butter(order, cut, btype, fs=fs, output="sos")
    # the same poles, zeros, pairing and section order: equal to rounding of the pole maths
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("design", DESIGNS)
def test_zero_phase_filtering_agrees_with_scipy(design: tuple) -> None:
    order, cut, btype, fs = design
    rng = np.random.default_rng(order)
    t = np.arange(6000) / fs
    # a random walk (strong low frequencies, like a twist record) plus a decaying sine
    x = np.cumsum(rng.standard_normal(t.size)) + 5 * np.exp(-t) * np.sin(2 * np.pi * 1.4 * t)
    sos = scipy.signal.butter(order, cut, btype, fs=fs, output="sos")
    ours, ref = sosfiltfilt(sos, x), scipy.signal.sosfiltfilt(sos, x)
    # the recursion runs in another form (direct form I by forward substitution, scipy's
    # transposed direct form II): the same filter, each form's rounding carried on by the
    # recursion, whose impulse response sums to about 1 / (1 - |p|)^2 for the pole nearest the
    # unit circle (4e-10 relative for the narrow band-pass, 6e-12 for the 5 Hz low-pass)
    r = max(float(np.max(np.abs(np.roots(sec[3:])))) for sec in sos)
    eps = np.finfo(float).eps
    bound = max(eps / (1.0 - r) ** 2, 1e3 * eps)
    assert np.max(np.abs(ours - ref)) <= bound * np.max(np.abs(ref))


def test_filtering_a_constant_starts_and_stays_at_its_steady_state() -> None:
    # the steady-state start of both passes: a low-pass passes a constant unchanged
    sos = butter_sos(4, 5.0, "lowpass", 2000.0)
    y = sosfiltfilt(sos, np.full(500, 3.25))
    np.testing.assert_allclose(y, 3.25, rtol=1e-12)


def test_a_signal_shorter_than_the_padding_is_refused() -> None:
    sos = butter_sos(4, 5.0, "lowpass", 2000.0)
    with pytest.raises(ValueError, match="longer than 15 samples"):
        sosfiltfilt(sos, np.zeros(15))
    with pytest.raises(ValueError, match="Nyquist"):
        butter_sos(4, 1500.0, "lowpass", 2000.0)


@pytest.mark.parametrize("width", [1, 3, 11, 21])
def test_running_median_is_scipys(width: int) -> None:
    x = np.random.default_rng(width).standard_normal(1001)
    x[::50] = 40.0  # spikes the median must remove
    np.testing.assert_array_equal(medfilt(x, width), scipy.signal.medfilt(x, width))
    with pytest.raises(ValueError, match="odd"):
        medfilt(x, 4)
