"""twin.analysis.metrics on closed-form signals: NRMSE, per-cycle frequency and damping, lash
passages."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twin.analysis.metrics import (
    CompareOptions,
    closed_window,
    compare,
    decay_fit,
    extrema,
    lash_from_signals,
    lash_from_timeline,
    nrmse,
    per_cycle,
)

FS = 2000.0


def _t(t0: float, t1: float) -> np.ndarray:
    return np.arange(round(t0 * FS), round(t1 * FS) + 1) / FS


def _damped(t: np.ndarray, f_hz: float, zeta: float, amp: float = 1.0,
            phase: float = 0.3) -> np.ndarray:
    wn = 2 * math.pi * f_hz
    wd = wn * math.sqrt(1 - zeta**2)
    return amp * np.exp(-zeta * wn * t) * np.cos(wd * t + phase)


def test_nrmse_of_an_offset_sine_is_offset_over_peak_to_peak() -> None:
    t = _t(-0.5, 2.0)
    m = 0.003 * np.sin(2 * math.pi * t)
    s = m + 1e-4
    s[t < 0] = np.nan
    for w in (1.0, 1.4):
        assert nrmse(t, m, s, w) == pytest.approx(1e-4 / 0.006, rel=1e-9)
    assert math.isnan(nrmse(t, np.ones_like(t), s, 1.0))  # constant measured: undefined


@pytest.mark.parametrize(("f_hz", "zeta"), [(1.44, 0.14), (1.2, 0.05), (2.0, 0.3)])
def test_per_cycle_recovers_frequency_and_damping_of_a_damped_sine(f_hz: float,
                                                                   zeta: float) -> None:
    t = _t(-1.0, 5.0)
    x = np.where(t >= 0, 0.002 + 0.003 * _damped(t, f_hz, zeta), np.nan)
    r = per_cycle(t, x, lowpass_hz=None, t_min=0.0)
    f_d = f_hz * math.sqrt(1 - zeta**2)
    assert len(r["half_cycle_hz"]) >= 4
    assert np.allclose(r["half_cycle_hz"], f_d, rtol=1e-5)
    assert np.allclose(r["cycle_damping_ratio"], zeta, atol=1e-6)
    assert r["natural_hz"] == pytest.approx(f_hz, rel=1e-5)
    # half cycles are the spans between the extrema of cos(wd t + phase) e^(-sigma t)
    te = np.array(r["extrema_t_s"])
    assert np.allclose(np.diff(te), 0.5 / f_d, rtol=1e-5)


def test_per_cycle_sees_through_an_axle_mode_ripple_with_the_lowpass() -> None:
    t = _t(-1.0, 5.0)
    first = _damped(t, 1.44, 0.14, 0.003)
    ripple = _damped(t, 17.0, 0.05, 0.001)
    x = np.where(t >= 0, first + ripple, np.nan)
    r = per_cycle(t, x, lowpass_hz=5.0, t_min=0.0)
    f_d = 1.44 * math.sqrt(1 - 0.14**2)
    assert np.allclose(r["half_cycle_hz"][1:-1], f_d, rtol=2e-3)
    assert np.allclose(r["cycle_damping_ratio"][1:-1], 0.14, atol=2e-3)


def test_half_cycles_in_lash_are_flagged_and_left_out_of_the_mean() -> None:
    t = _t(0.0, 4.0)
    x = _damped(t, 1.44, 0.1)
    lash = [(0.1, 0.2)]
    r = per_cycle(t, x, lowpass_hz=None, lash_intervals=lash)
    te = r["extrema_t_s"]
    flags = r["half_cycle_in_lash"]
    assert flags[0] == (te[0] < 0.2)
    assert not any(flags[1:])
    assert r["mean_hz"] == pytest.approx(np.mean(np.array(r["half_cycle_hz"])[~np.array(flags)]))


def test_extrema_hysteresis_ignores_small_wiggles() -> None:
    t = _t(0.0, 2.0)
    x = np.sin(2 * math.pi * t) + 0.01 * np.sin(2 * math.pi * 40 * t)
    te, ve = extrema(t, x, hysteresis=0.05)
    assert np.allclose(te, [0.25, 0.75, 1.25, 1.75], atol=0.01)
    assert np.all(np.abs(ve) > 0.99)
    assert extrema(t, x)[0].size > 10  # without hysteresis the wiggles count


def test_decay_fit_recovers_an_axle_mode() -> None:
    t = _t(0.0, 1.0)
    x = _damped(t, 17.2, 0.05, phase=-math.pi / 2)
    d = decay_fit(t, x, (0.03, 0.4))
    assert d["hz"] == pytest.approx(17.2 * math.sqrt(1 - 0.05**2), rel=1e-5)
    assert d["damping_ratio"] == pytest.approx(0.05, abs=1e-5)


def test_closed_window_skips_lash_passages() -> None:
    assert closed_window([], (0.03, 0.4), 3.0) == (0.03, 0.4)
    assert closed_window([(0.25, 0.5)], (0.03, 0.4), 3.0) == (0.03, 0.25)
    # the window start falls in a passage: start after it (plus settling); too short: next one
    assert closed_window([(-0.1, 0.2), (0.25, 0.5)], (0.03, 0.4), 3.0) == (0.52, 0.89)


# -- lash passages ----------------------------------------------------------------------------

REST = {"axle_left": 0.0025, "axle_right": 0.0025, "output_shaft": 0.0004}


def _humps(t: np.ndarray, flats: list[tuple[float, float]], signs: list[int]) -> np.ndarray:
    """|sin| humps of alternating (given) signs with exact zeros in the flat stretches."""
    x = np.zeros_like(t)
    edges = [0.0] + [v for ab in flats for v in ab] + [float(t[-1])]
    for k, sign in enumerate(signs):
        a, b = edges[2 * k], edges[2 * k + 1]
        sel = (t >= a) & (t <= b)
        x[sel] = sign * np.sin(math.pi * (t[sel] - a) / (b - a)) ** 0.5
    return x


def test_flat_stretches_give_crossings_at_their_ends_with_the_flanks() -> None:
    t = _t(-0.2, 2.0)
    flats = [(0.3, 0.45), (0.9, 1.1), (1.5, 1.6)]
    signs = [1, -1, 1, 1]  # +hump, flat, -hump (double sided), flat, +, flat, + (single)
    shape = _humps(t, flats, signs)
    shape[t < 0] = 1.0
    tw = {ch: REST[ch] * 4 * shape for ch in REST}
    lash = lash_from_signals(t, tw, REST)
    for element in ("parking_pawl", "final_drive"):
        mine = [c for c in lash["crossings"] if c["element"] == element]
        assert [c["kind"] for c in mine] == ["separation", "contact"] * 3
        times = [c["t_s"] for c in mine]
        expect = [v for ab in flats for v in ab]
        # the near-zero band is reached just before / left just after the exact zeros
        assert np.allclose(times, expect, atol=0.02)
        assert [c["side"] for c in mine] == [1, -1, -1, 1, 1, 1]
    assert lash["count"] == {"parking_pawl": 6, "final_drive": 6}
    assert lash["first_separation_t_s"] == pytest.approx(0.3, abs=0.02)
    assert lash["double_sided"]
    assert lash["pattern"] == "double-single"
    # detection must not fire on smooth zero crossings of a closed-lash oscillation
    smooth = {ch: REST[ch] * 4 * np.sin(2 * math.pi * 1.4 * t) for ch in REST}
    assert lash_from_signals(t, smooth, REST)["count"] == {"parking_pawl": 0, "final_drive": 0}


def test_timeline_merges_chatter_and_drops_grazes() -> None:
    st = np.array([0.0, 0.25, 0.30, 0.302, 0.5, 0.9, 0.9005, 1.2, 1.5])
    pawl = [1, 0, 1, 0, -1, 0, 0, 0, 1]
    fd = [1, 1, 1, 1, 1, 0, 1, 1, 1]  # a 0.5 ms graze only
    states = np.array([pawl, fd]).T
    lash = lash_from_timeline(st, states, ("parking_pawl", "final_drive"), 3.0,
                              CompareOptions())
    got = [(c["t_s"], c["element"], c["kind"], c["side"]) for c in lash["crossings"]]
    # 0.25-0.30 and 0.302-0.5 are one passage (2 ms of contact: chatter); 0.9-1.5 another
    assert got == [(0.25, "parking_pawl", "separation", 1),
                   (0.5, "parking_pawl", "contact", -1),
                   (0.9, "parking_pawl", "separation", -1),
                   (1.5, "parking_pawl", "contact", 1)]
    assert lash["count_raw"] == {"parking_pawl": 6, "final_drive": 2}
    assert lash["count"] == {"parking_pawl": 4, "final_drive": 0}
    assert lash["pattern"] == "double"
    assert lash["double_sided"]


def test_compare_to_dict_is_json_with_the_contract_keys() -> None:
    t = _t(-0.5, 3.0)
    base = np.where(t < 0, 0.005, 0.0025 + 0.002 * _damped(np.clip(t, 0, None), 1.44, 0.14))
    meas = {"axle_left": base, "axle_right": base * 1.01, "output_shaft": base * 0.16}
    sim = {k: np.where(t >= 0, v * 0.98, np.nan) for k, v in meas.items()}
    c = compare(t, meas, sim, rest_rad=REST, model_first_mode_hz=1.44,
                model_axle_mode_hz={"axle_left": 17.1, "axle_right": 17.6},
                sim_state_t_s=np.array([0.0]), sim_states=np.array([[1, 1]]),
                clearance_names=("parking_pawl", "final_drive"))
    d = c.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["windows_s"] == [1.0, 1.4]
    assert set(d["channels"]["axle_left"]["nrmse"]) == {"1.0", "1.4"}
    for side in ("measured", "simulated"):
        fm = d["first_mode"][side]
        for k in ("half_cycle_t_s", "half_cycle_hz", "cycle_t_s", "cycle_damping_ratio",
                  "mean_hz", "mean_damping_ratio"):
            assert k in fm
        assert fm["mean_hz"] == pytest.approx(1.44 * math.sqrt(1 - 0.14**2), rel=1e-3)
        lash = d["lash"][side]
        assert lash["count"] == {"parking_pawl": 0, "final_drive": 0}
        assert lash["first_separation_t_s"] is None and lash["double_sided"] is False
    assert d["axle_mode"]["axle_left"]["model_hz"] == 17.1
    # no axle mode in these signals (the band-pass rings at its edge only): NaN -> null
    assert d["axle_mode"]["axle_left"]["measured"]["hz"] is None
    assert d["first_mode"]["signal"] == "axle_left" and d["first_mode"]["model_hz"] == 1.44


def test_simulated_first_separation_is_of_the_clearances_the_gauges_show() -> None:
    """A twin's spline separates first, inside the gauged axle's load path, where the measured
    side cannot see it: the separation compared is the pawl's or the final drive's."""
    t = _t(-0.5, 3.0)
    base = np.where(t < 0, 0.005, 0.0025 + 0.002 * _damped(np.clip(t, 0, None), 1.44, 0.14))
    meas = {"axle_left": base, "axle_right": base * 1.01, "output_shaft": base * 0.16}
    sim = {k: np.where(t >= 0, v * 0.98, np.nan) for k, v in meas.items()}
    st = np.array([0.0, 0.04, 0.2, 0.6, 0.9, 1.2])
    spline = [1, 0, 0, 1, 1, 1]
    pawl = [1, 1, 0, 0, 1, 1]
    fd = [1, 1, 1, 0, 0, 1]
    c = compare(t, meas, sim, rest_rad=REST, model_first_mode_hz=1.44,
                model_axle_mode_hz={"axle_left": 17.1, "axle_right": 17.6},
                sim_state_t_s=st, sim_states=np.array([pawl, fd, spline]).T,
                clearance_names=("parking_pawl", "final_drive", "spline_left"))
    assert c.lash.simulated is not None
    assert c.lash.simulated.count["spline_left"] == 2  # still counted and shown
    assert c.lash.simulated.first_separation_t_s == pytest.approx(0.2)
