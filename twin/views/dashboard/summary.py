"""The dashboard's summary panel: a finished test's summary as markdown (no Rerun calls)."""

from __future__ import annotations

import math
from typing import Any

from twin.analysis.testrun import TestRun


def _fmt(x: Any, spec: str = ".4g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, (int, float)):
        return format(x, spec)
    return str(x)


def summary_markdown(run: TestRun) -> str:
    """Markdown text of ``run.summary()``: test, set-up, calibration and the key metrics."""
    s = run.summary()
    setup: dict[str, Any] = s.get("setup") or {}
    comp = run.comparison
    out = [f"# Test {s['test_id']} — {s['experiment']}", "",
           f"- source: `{s['source']}`", f"- model: `{s['model']}`",
           f"- samples: {s['samples']}"]
    masses = setup.get("masses_kg") or [setup.get("mass_left_kg"), setup.get("mass_right_kg")]
    if any(m is not None for m in masses):
        out.append(f"- masses: left {_fmt(masses[0])} kg, right {_fmt(masses[-1])} kg")
    release = setup.get("release")
    if isinstance(release, dict) and release.get("method"):
        unc = release.get("uncertainty_ms")
        out.append(f"- release instant: {release['method']}"
                   + (f" (±{_fmt(unc, '.2f')} ms)" if unc is not None else ""))
    for key in ("arm_length_m", "mean_load_torque_nm", "solver"):
        if key in setup:
            out.append(f"- {key}: {_fmt(setup[key])}")
    cal = s.get("calibration") or {}
    cal_rows = cal.get("channels", cal) if isinstance(cal, dict) else {}
    info = cal.get("info") if isinstance(cal, dict) else None
    if isinstance(cal, dict) and cal.get("source"):
        dep = isinstance(info, dict) and info.get("model_dependent")
        out.append(f"- calibration: {cal['source']}"
                   + (" — **model-dependent** (load-step gains divide by the twin's own "
                      "static twist)" if dep else ""))
    if isinstance(cal_rows, dict) and cal_rows:
        out += ["", "## Calibration", "", "| channel | offset (mV) | gain (mV/rad) | source |",
                "|---|---|---|---|"]
        for ch, c in cal_rows.items():
            if isinstance(c, dict):
                out.append(f"| {ch} | {_fmt(c.get('offset_mv'))} | "
                           f"{_fmt(c.get('gain_mv_per_rad'))} | {c.get('source', '')} |")
    # the JSON summary's key for a window (metrics' "1.0"), as the NRMSE mappings hold it
    windows = [f"{w:.1f}" for w in comp.windows_s] if comp else []
    if comp and comp.channels:
        out += ["", "## NRMSE", "", "| channel | " + " | ".join(f"{w} s" for w in windows) + " |",
                "|---|" + "---|" * len(windows)]
        for ch, m in comp.channels.items():
            out.append(f"| {ch} | " + " | ".join(_fmt(m.nrmse.get(w), ".3f") for w in windows)
                       + " |")
    fm = comp.first_mode if comp else None
    if fm:
        out += ["", f"## First mode ({fm.signal})", "", f"- model: {_fmt(fm.model_hz)} Hz"]
        for side, fit in (("measured", fm.measured), ("simulated", fm.simulated)):
            if fit and fit.invalid_reasons:  # flagged, never a plain result
                out.append(f"- {side}: **INVALID**: " + "; ".join(fit.invalid_reasons))
                continue
            out.append(f"- {side}: {_fmt(fit.mean_hz if fit else None)} Hz, damping ratio "
                       f"{_fmt(fit.mean_damping_ratio if fit else None, '.3f')}")
    if comp and comp.axle_mode:
        out += ["", "## Axle modes", "", "| channel | model (Hz) | measured (Hz, ζ) | "
                "simulated (Hz, ζ) |", "|---|---|---|---|"]
        for ch, d in comp.axle_mode.items():
            me, si = d.measured, d.simulated
            out.append(f"| {ch} | {_fmt(d.model_hz)} | {_fmt(me.hz if me else None)}, "
                       f"{_fmt(me.damping_ratio if me else None, '.3f')} | "
                       f"{_fmt(si.hz if si else None)}, "
                       f"{_fmt(si.damping_ratio if si else None, '.3f')} |")
    if comp and comp.lash:
        out += ["", "## Lash crossings", ""]
        for side, p in (("measured", comp.lash.measured), ("simulated", comp.lash.simulated)):
            counts = ", ".join(f"{k} {v}" for k, v in (p.count if p else {}).items())
            out.append(f"- {side}: {counts or 'none'}; first separation "
                       f"{_fmt(p.first_separation_t_s if p else None, '.4f')} s; double-sided "
                       f"{p.double_sided if p else 'n/a'}")
            if p and any(p.durations_s.values()):
                out.append(f"  - {side} flat stretches (ms): " + "; ".join(
                    f"{k} " + ", ".join(f"{1e3 * d:.0f}" for d in v)
                    for k, v in p.durations_s.items() if v))
    imps = s.get("simulated_impacts") or []
    out += ["", f"Simulated impacts: {len(imps)}"]
    return "\n".join(out) + "\n"
