"""PNG report of a driving clunk run, after the paper's figures 9-15 (matplotlib, Agg backend).

Panels: the inputs (throttle, engine, brake and gradient torques), component speeds (fig. 9), the
input-shaft twist (fig. 10), the axle twists (fig. 11) and the two mesh displacements with their
lash bands and the impacts marked (figs. 12-15). The only I/O is writing the PNG.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from twin.experiments.clunk import ClunkResult
from twin.views.report.png import save_png

_MESH_LABEL = {"trans_mesh": "transmission mesh (3-4)", "fd_mesh": "final drive mesh (6-7)"}
_EVENT_WINDOW_S = (3.9, 5.2)
_MESH_WINDOW_S = (4.45, 4.85)


def _window(t: np.ndarray, span: tuple[float, float]) -> np.ndarray:
    return (t >= span[0]) & (t <= span[1])


def _events(ax: Axes, r: ClunkResult) -> None:
    """Thin vertical marks at the throttle lift, brake tap, release and hold."""
    ev = r.setup.event
    marks = [(ev.throttle.t_start_s, "throttle lift")]
    if ev.brake.enabled:
        marks += [(ev.brake.t_release_s, "brake release"), (ev.brake.t_hold_s, "brake hold")]
    lo, hi = ax.get_xlim()
    for t, label in marks:
        if lo <= t <= hi:
            ax.axvline(t, color="0.55", lw=0.8, ls=":")
            ax.annotate(label, (t, 1.0), xycoords=("data", "axes fraction"), rotation=90,
                        va="top", ha="right", fontsize=7, color="0.35")


def _inputs(ax: Axes, r: ClunkResult) -> None:
    t, p = r.sim.t_s, r.inputs
    ax.plot(t, p["engine_torque_nm"], lw=0.3, color="C0", alpha=0.25,
            label="engine torque incl. pulsations")
    ax.plot(t, p["engine_mean_torque_nm"], lw=1.2, color="C0", label="engine mean torque $T_m$")
    ax.plot(t, 0.1 * p["brake_torque_nm"], lw=1.2, color="C3", label="brake $T_b$ / 10")
    ax.plot(t, 0.1 * p["gradient_torque_nm"], lw=1.2, color="C2",
            label="gradient $T_{grad}$ / 10 (at tyre)")
    ax.set_ylabel("torque (N m)")
    ax.set_xlim(0.0, t[-1])
    ax2 = ax.twinx()
    ax2.plot(t, p["throttle"], color="k", lw=1.0, ls="--", label="throttle $\\eta$")
    ax2.set_ylabel("throttle (-)")
    ax2.set_ylim(0.0, 0.2)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower left", ncol=2)
    ax.set_title("inputs (paper 5.5): throttle lift, brake tap and hold, hill", fontsize=9)
    _events(ax, r)


def _speeds(ax: Axes, r: ClunkResult) -> None:
    t, om, s = r.sim.t_s, r.sim.omega_rad_per_s, r.setup.system
    v = s.require_vehicle()
    n_t, n_f = v.trans_ratio, v.fd_ratio
    ax.plot(t, n_t * om[s.dof("trans_driven")], lw=0.4, color="C1", alpha=0.6,
            label="transmission output x $n_T$")
    ax.plot(t, om[s.dof("turbine")], lw=0.8, color="C0", label="turbine / engine")
    ax.plot(t, n_t * n_f * om[s.dof("tyre_vehicle")], lw=1.6, color="C2",
            label="tyre / vehicle x $n_T n_F$")
    ax2 = ax.twinx()
    ax2.plot(t, r.inputs["position_m"], color="0.5", lw=0.8, ls="--", label="position on hill")
    ax2.set_ylabel("x (m)", color="0.4")
    ax.set_ylabel("speed referred to turbine (rad/s)")
    ax.set_xlim(0.0, t[-1])
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower left")
    ax.set_title("component speeds (fig. 9)", fontsize=9)
    _events(ax, r)


def _twists(ax: Axes, r: ClunkResult, names: tuple[str, ...], title: str) -> None:
    t = r.sim.t_s
    sel = _window(t, _EVENT_WINDOW_S)
    for name in names:
        ax.plot(t[sel], 1e3 * r.sim.channels[name][sel], lw=0.9,
                label=name.removeprefix("twist_").replace("_", " "))
    ax.set_xlim(*_EVENT_WINDOW_S)
    ax.set_ylabel("twist (mrad)")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(title, fontsize=9)
    _events(ax, r)


def _mesh(ax: Axes, r: ClunkResult, mesh: str) -> None:
    t = r.sim.t_s
    sel = _window(t, _MESH_WINDOW_S)
    lash = r.setup.system.clearance(mesh).lash_m
    half_mm = 0.5e3 * lash
    ax.axhspan(-half_mm, half_mm, color="0.9", zorder=0, label=f"lash band ({1e3 * lash:.1f} mm)")
    ax.axhline(half_mm, color="0.3", lw=0.8)
    ax.axhline(-half_mm, color="0.3", lw=0.8)
    ax.plot(t[sel], 1e3 * r.sim.gap(mesh)[sel], lw=0.9, color="C0", label="mesh displacement")
    imp = [i for i in r.sim.impacts if i.element == mesh
           and _MESH_WINDOW_S[0] <= i.t_s <= _MESH_WINDOW_S[1]]
    if imp:
        ax.scatter([i.t_s for i in imp], [i.side * half_mm for i in imp], marker="v", s=18,
                   color="C3", zorder=3, label=f"impacts ({len(imp)})")
    ax.set_xlim(*_MESH_WINDOW_S)
    span = max(float(np.abs(1e3 * r.sim.gap(mesh)[sel]).max()), half_mm)
    ax.set_ylim(-1.15 * span, 1.15 * span)
    ax.text(0.01, half_mm, " drive flank (+1)", transform=ax.get_yaxis_transform(), fontsize=7,
            va="bottom", color="0.3")
    ax.text(0.01, -half_mm, " coast flank (-1)", transform=ax.get_yaxis_transform(), fontsize=7,
            va="top", color="0.3")
    ax.set_ylabel("x (mm)")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"{_MESH_LABEL.get(mesh, mesh)} (figs. 12-15)", fontsize=9)
    _events(ax, r)


def write_clunk_report(path: Path | str, result: ClunkResult) -> Path:
    """Write the six-panel PNG of one run; returns the path."""
    out = Path(path)
    fig, axes = plt.subplots(3, 2, figsize=(14.0, 11.0), constrained_layout=True)
    try:
        _inputs(axes[0, 0], result)
        _speeds(axes[0, 1], result)
        _twists(axes[1, 0], result, ("twist_input_shaft",), "input shaft twist (fig. 10)")
        _twists(axes[1, 1], result, ("twist_axle_left", "twist_axle_right"),
                "axle (driveshaft) twist (fig. 11)")
        _mesh(axes[2, 0], result, "trans_mesh")
        _mesh(axes[2, 1], result, "fd_mesh")
        for ax in axes[1:, :].ravel():
            ax.set_xlabel("time (s)")
        for ax in axes[0, :]:
            ax.set_xlabel("time (s)")
        v = result.setup.variant
        d1 = result.setup.system.require_vehicle().turbine_drag_nms_per_rad
        n_imp = {m: len(result.impacts_in(m, 0.0, 1e9)) for m in _MESH_LABEL}
        fig.suptitle(
            f"at-clunk, variant {v.name}: {v.description}\n"
            f"turbine drag d1 = {d1:.2f} N m s/rad; impacts: transmission "
            f"{n_imp['trans_mesh']}, final drive {n_imp['fd_mesh']}; "
            f"{result.sim.t_s[-1]:.0f} s simulated in {result.wall_s:.2f} s",
            fontsize=11,
        )
        save_png(fig, out, dpi=110, what="report")
    finally:
        plt.close(fig)
    return out
