"""The rig's free-vibration experiments (paper section 6), registered by name.

The test plan (names, masses, hand rocking, durations) is
:data:`twin.experiments.definitions.RIG_TESTS`, shared with the emulator. Each builder turns a
:class:`~twin.model.system.System` (which must carry the rig's load metadata: ``load_dofs``,
``arm_length_m``, ``mean_load_torque_nm``, ``g_m_per_s2`` and optionally ``load_torque_sign``,
default -1 as in the paper's torque vector) and keyword overrides into an :class:`ExperimentSetup`:

* ``mass-release-1`` -- about 5 kg per side released: the lashes stay closed (no clunk);
* ``mass-release-2`` -- 20 kg per side released: the pawl and final drive separate (clunk);
* ``rocking`` -- experiment III: the driveline is rocked by hand at the torsion bars with
  alternating piecewise-constant hub torques near the first-mode frequency, then left free;
  double-sided impacts recede to single-sided ones;
* ``at-clunk`` -- the driving clunk event of paper section 5 on the at-powertrain model, in the
  parallel registry :data:`DRIVING_EXPERIMENTS` (run by :func:`run_driving_experiment`).

Load torque at each hub: ``sign * (T_M + m g arm)`` before release, ``sign * T_M`` after. The
initial state is the static equilibrium of the piecewise-linear system under the full load, found
in the contact state that is consistent with it (the lashes taken up, cf. the paper's eq. 22-24),
with zero velocity.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from twin.errors import ExperimentError
from twin.experiments.definitions import RIG_TESTS, RigTest
from twin.model.system import System
from twin.solvers import cache
from twin.solvers.integrate import Inputs

if TYPE_CHECKING:
    from twin.experiments.clunk import ClunkResult

FloatArray = NDArray[np.float64]
State = tuple[int, ...]


@dataclass(frozen=True)
class ExperimentSetup:
    """Everything a solver needs for one experiment.

    Attributes
    ----------
    torque_before_nm, torque_after_nm : (n_dof,) applied torque before t = 0 and from t = 0+
    theta0_rad, omega0_rad_per_s : (n_dof,) initial state (static equilibrium, at rest)
    state0 : contact state of the initial equilibrium (one entry per clearance)
    schedule_t_s : (k,) start times of the piecewise-constant torques after release (first 0)
    schedule_torque_nm : (k, n_dof); its last row equals torque_after_nm
    parameters : the values used (masses, arm, T_M, ...), for reports
    """

    name: str
    torque_before_nm: FloatArray
    torque_after_nm: FloatArray
    theta0_rad: FloatArray
    omega0_rad_per_s: FloatArray
    state0: State
    duration_s: float
    schedule_t_s: FloatArray
    schedule_torque_nm: FloatArray
    parameters: dict[str, float] = field(default_factory=dict)

    def to_inputs(self) -> Inputs:
        return Inputs(
            self.theta0_rad, self.omega0_rad_per_s, self.schedule_t_s,
            self.schedule_torque_nm, self.state0,
        )


def static_equilibrium(
    system: System, torque_nm: FloatArray, states: Sequence[State] | None = None,
    hint: State | None = None,
) -> tuple[FloatArray, State]:
    """Static equilibrium of the piecewise-linear system under a constant torque.

    Every contact state is tried: K_s theta = T + T_delta(s) is solved where K_s is regular and
    the solution is kept only if it is consistent (closed clearances compressed on their own
    flank, open ones inside their lash band). ``states`` restricts the search (e.g. to the state
    found for a similar load); all 3**n_clearance states are tried by default.

    ``hint`` (e.g. the state of the previous case of a sweep) is tried alone first: when it is
    consistent with a regular K_s it is the only equilibrium, because the potential energy (K
    symmetric positive semi-definite, contact springs >= 0) is convex and strictly convex
    around that point; otherwise the full search runs. Same answer, one solve instead of 3**n.
    For the same reason a convex model without ``states`` first walks the contact states
    (:func:`_active_set`, a few solves from the hint or the loaded flanks); the full search
    runs only where the walk meets a singular state or a cycle.

    Returns
    -------
    theta_rad : shape (n_dof,)
    state : the consistent contact state
    """
    torque = np.asarray(torque_nm, dtype=float)
    if hint is not None and len(hint) == len(system.clearances) and _convex(system):
        hinted = _equilibrium_in(system, torque, tuple(hint))
        if hinted is not None:
            return hinted, tuple(hint)
    if states is None and _convex(system):  # unique: walk to it (from the hint if any)
        n_c = len(system.clearances)
        start = tuple(hint) if hint is not None and len(hint) == n_c else (1,) * n_c
        walked = _active_set(system, torque, start)
        if walked is not None:
            return walked
    found: list[tuple[FloatArray, State]] = []
    candidates = (itertools.product((1, -1, 0), repeat=len(system.clearances))
                  if states is None else states)
    for state in candidates:
        theta = _equilibrium_in(system, torque, tuple(state))
        if theta is not None:
            found.append((theta, tuple(state)))
    if len(found) != 1:
        states = [s for _, s in found]
        raise ExperimentError(
            f"{system.name}: the load has {len(found)} static equilibria "
            f"(contact states {states}); cannot start at rest"
        )
    return found[0]


ACTIVE_SET_STEPS = 50  # contact-state moves before the full search takes over


@dataclass(frozen=True)
class _StateMatrices:
    """What an equilibrium in one contact state needs beside the torque (memoised)."""

    stiffness: FloatArray  # K_s (n_dof, n_dof)
    offset_torque: FloatArray  # T_delta(s) (n_dof,)
    regular: bool  # K_s of full rank


# Per model (keyed like the solver cache, on everything but metadata; equal models share it):
# its convexity and the matrices of each contact state tried. A sweep builds one experiment per
# case on few models, and these are most of a hinted build's cost.
# experiments may be built on several threads (live twin): the memo is thread-safe
_MATRICES: cache.BoundedMemo[bytes, tuple[bool, dict[State, _StateMatrices]]] = \
    cache.BoundedMemo(64)


def _model_memo(system: System) -> tuple[bool, dict[State, _StateMatrices]]:
    return _MATRICES.get_or_make(cache.system_key(system), lambda: (_convex_now(system), {}))


def _state_matrices(system: System, state: State) -> _StateMatrices:
    per_state = _model_memo(system)[1]
    found = per_state.get(state)
    if found is None:
        k = system.contact_stiffness(state)
        found = per_state.setdefault(state, _StateMatrices(
            k, system.contact_offset_torque(state),
            bool(np.linalg.matrix_rank(k) >= system.n_dof)))
    return found


def _equilibrium_in(system: System, torque: FloatArray, state: State) -> FloatArray | None:
    """The unique equilibrium of one contact state if it is consistent with it, else None."""
    mats = _state_matrices(system, state)
    k = mats.stiffness
    rhs = torque + mats.offset_torque
    sol, *_ = np.linalg.lstsq(k, rhs, rcond=None)
    theta: FloatArray = np.asarray(sol, dtype=np.float64)
    if float(np.linalg.norm(k @ theta - rhs)) > 1e-9 * max(float(np.linalg.norm(rhs)), 1e-12):
        return None  # singular here and the load has no equilibrium in this state
    if not mats.regular:
        return None  # neutral: no unique equilibrium
    if all(_consistent(c.displacement_m(theta), c.lash_m, s)
           for c, s in zip(system.clearances, state, strict=True)):
        return theta
    return None


def _active_set(system: System, torque: FloatArray, start: State
                ) -> tuple[FloatArray, State] | None:
    """The equilibrium of a convex model by walking the contact states: solve in a state, move
    every clearance to the side its displacement is on, repeat until the state holds (the unique
    equilibrium: see :func:`static_equilibrium`). A few solves where the full search takes
    3**n_clearance; None (the caller searches them all) when a state is singular or it cycles."""
    state, seen = start, set()
    for _ in range(ACTIVE_SET_STEPS):
        seen.add(state)
        mats = _state_matrices(system, state)
        if not mats.regular:
            return None
        theta = np.asarray(np.linalg.solve(mats.stiffness, torque + mats.offset_torque),
                           dtype=np.float64)
        new = tuple(_side(float(c.displacement_m(theta)), c.lash_m) for c in system.clearances)
        if new == state:
            checked = _equilibrium_in(system, torque, state)
            return None if checked is None else (checked, state)
        if new in seen:
            return None
        state = new
    return None


def _side(x: float, lash_m: float) -> int:
    return 1 if x > 0.5 * lash_m else (-1 if x < -0.5 * lash_m else 0)


def _convex(system: System) -> bool:
    """Whether the potential energy is convex (the premise of ``hint``; memoised)."""
    return _model_memo(system)[0]


def _convex_now(system: System) -> bool:
    k = np.asarray(system.stiffness_nm_per_rad, dtype=float)
    if not np.allclose(k, k.T, rtol=1e-12, atol=0.0):
        return False
    w = np.linalg.eigvalsh(k)
    return (bool(w.min() >= -1e-9 * max(float(np.abs(w).max()), 1e-300))
            and all(c.stiffness_n_per_m >= 0.0 for c in system.clearances))


def _consistent(x: FloatArray, lash_m: float, side: int) -> bool:
    xv = float(x)
    if side == 0:
        return abs(xv) <= 0.5 * lash_m
    return side * xv > 0.5 * lash_m


def _load_float(value: float, key: str, over: dict[str, Any]) -> float:
    return float(over.pop(key)) if key in over else float(value)


@dataclass(frozen=True)
class _Load:
    dofs: tuple[int, int]
    sign: float
    arm_m: float
    mean_nm: float
    g: float

    def torque(self, n: int, m_left: float, m_right: float) -> FloatArray:
        t = np.zeros(n)
        t[self.dofs[0]] = self.sign * (self.mean_nm + m_left * self.g * self.arm_m)
        t[self.dofs[1]] = self.sign * (self.mean_nm + m_right * self.g * self.arm_m)
        return t


def _load(system: System, over: dict[str, Any]) -> _Load:
    rig = system.load
    if rig is None:
        raise ExperimentError(f"{system.name}: model has no rig load (load_dofs: left, right hub)")
    load = _Load(
        (int(rig.dofs[0]), int(rig.dofs[1])), float(rig.torque_sign),
        _load_float(rig.arm_length_m, "arm_length_m", over),
        _load_float(rig.mean_load_torque_nm, "mean_load_torque_nm", over),
        _load_float(rig.g_m_per_s2, "g_m_per_s2", over),
    )
    finite = all(math.isfinite(v) for v in (load.arm_m, load.mean_nm, load.g))
    if not finite or load.arm_m < 0 or load.mean_nm < 0 or load.g <= 0:
        raise ExperimentError(f"{system.name}: arm ({load.arm_m}), mean load ({load.mean_nm}) "
                              f"and g ({load.g}) must be finite and non-negative")
    return load


def _mass(over: dict[str, Any], key: str, default: float) -> float:
    v = float(over.pop(key, default))
    if not 0.0 <= v <= 1000.0:
        raise ExperimentError(f"{key} = {v} kg is outside 0..1000 kg")
    return v


def _duration(over: dict[str, Any], default: float) -> float:
    v = float(over.pop("duration_s", default))
    if not (v > 0 and math.isfinite(v)):
        raise ExperimentError(f"duration_s = {v} must be positive and finite")
    return v


Builder = Callable[[str, System, dict[str, Any], State | None], ExperimentSetup]


def _mass_release(test: RigTest) -> Builder:
    def build(name: str, system: System, over: dict[str, Any], hint: State | None
              ) -> ExperimentSetup:
        load = _load(system, over)
        m_l = _mass(over, "mass_left_kg", test.mass_left_kg)
        m_r = _mass(over, "mass_right_kg", test.mass_right_kg)
        duration = _duration(over, test.duration_s)
        _no_leftovers(name, over)
        before = load.torque(system.n_dof, m_l, m_r)
        after = load.torque(system.n_dof, 0.0, 0.0)
        theta0, state0 = static_equilibrium(system, before, hint=hint)
        params = {"mass_left_kg": m_l, "mass_right_kg": m_r, "arm_length_m": load.arm_m,
                  "mean_load_torque_nm": load.mean_nm, "g_m_per_s2": load.g}
        return ExperimentSetup(
            name, before, after, theta0, np.zeros(system.n_dof), state0, duration,
            np.array([0.0]), after[None, :], params,
        )

    return build


def first_mode_hz(system: System, state: State) -> float:
    """Lowest non-zero undamped natural frequency of a contact state (Hz)."""
    import scipy.linalg

    w2 = scipy.linalg.eigh(system.contact_stiffness(state), system.inertia_kgm2,
                           eigvals_only=True)
    w2 = w2[w2 > 1e-9 * max(float(w2.max()), 1.0)]
    if w2.size == 0:
        raise ExperimentError(f"{system.name}: contact state {state} has no elastic mode")
    return float(np.sqrt(w2.min()) / (2 * np.pi))


def _rocking(name: str, system: System, over: dict[str, Any], hint: State | None
             ) -> ExperimentSetup:
    test = RIG_TESTS[name]
    load = _load(system, over)
    m_l = _mass(over, "mass_left_kg", test.mass_left_kg)
    m_r = _mass(over, "mass_right_kg", test.mass_right_kg)
    hand = float(over.pop("hand_torque_nm", test.hand_torque_nm(load.mean_nm)))
    cycles = int(over.pop("rock_cycles", test.rock_cycles))
    duration = _duration(over, test.duration_s)
    freq = over.pop("rock_frequency_hz", None)
    _no_leftovers(name, over)
    if cycles < 1 or not (hand > 0 and math.isfinite(hand)):
        raise ExperimentError(f"{name}: rock_cycles must be >= 1 and hand_torque_nm finite and "
                              f"> 0 (got {cycles}, {hand})")
    rest = load.torque(system.n_dof, m_l, m_r)
    theta0, state0 = static_equilibrium(system, rest, hint=hint)
    f = first_mode_hz(system, state0) if freq is None else float(freq)
    if not (f > 0 and math.isfinite(f)):
        raise ExperimentError(f"{name}: rock_frequency_hz must be positive and finite, got {f}")
    half = 0.5 / f
    push = np.zeros(system.n_dof)
    push[list(load.dofs)] = load.sign * hand  # first push along the load, then against it
    times = [i * half for i in range(2 * cycles + 1)]
    rows = [rest + (push if i % 2 == 0 else -push) for i in range(2 * cycles)] + [rest]
    params = {"mass_left_kg": m_l, "mass_right_kg": m_r, "arm_length_m": load.arm_m,
              "mean_load_torque_nm": load.mean_nm, "g_m_per_s2": load.g,
              "hand_torque_nm": hand, "rock_cycles": float(cycles), "rock_frequency_hz": f}
    return ExperimentSetup(
        name, rest, rest, theta0, np.zeros(system.n_dof), state0, duration,
        np.array(times), np.array(rows), params,
    )


def _no_leftovers(name: str, over: dict[str, Any]) -> None:
    if over:
        raise ExperimentError(f"experiment {name!r}: unknown override(s) {', '.join(sorted(over))}")


# One builder per test of twin.experiments.definitions.RIG_TESTS (its defaults and order).
EXPERIMENTS: dict[str, Builder] = {
    name: _rocking if test.rocking else _mass_release(test) for name, test in RIG_TESTS.items()
}


def _at_clunk(variant: str = "baseline", params_path: Path | None = None,
              **options: Any) -> ClunkResult:
    # lazy: start-up. The driving event pulls in the powertrain model and scipy.integrate
    from twin.experiments import clunk

    return clunk.run(clunk.setup(variant, params_path), **options)


# Driving events (paper section 5): their inputs vary with time and with the state (engine speed,
# tyre angle), which an ExperimentSetup's piecewise-constant torque schedule cannot carry, so each
# runs its own integration: name -> run(variant, params_path, **options) -> result.
DRIVING_EXPERIMENTS: dict[str, Callable[..., ClunkResult]] = {
    "at-clunk": _at_clunk,  # twin.experiments.clunk: throttle lift, brake tap and hold on the hill
}


def run_driving_experiment(name: str, variant: str = "baseline",
                           params_path: Path | None = None, **options: Any) -> ClunkResult:
    """Run a registered driving event (see DRIVING_EXPERIMENTS)."""
    try:
        runner = DRIVING_EXPERIMENTS[name]
    except KeyError:
        raise ExperimentError(
            f"unknown driving experiment {name!r}; known: {', '.join(DRIVING_EXPERIMENTS)}"
        ) from None
    return runner(variant, params_path, **options)


def build_experiment(name: str, system: System, **overrides: Any) -> ExperimentSetup:
    """Build a registered experiment for ``system``; overrides name the parameters to change."""
    return build_experiment_hinted(name, system, None, **overrides)


def build_experiment_hinted(name: str, system: System, equilibrium_hint: State | None,
                            **overrides: Any) -> ExperimentSetup:
    """:func:`build_experiment` trying the contact state ``equilibrium_hint`` first for the
    initial equilibrium (see :func:`static_equilibrium`; a sweep passes its previous case's)."""
    try:
        builder = EXPERIMENTS[name]
    except KeyError:
        if name in DRIVING_EXPERIMENTS:
            raise ExperimentError(
                f"{name!r} is a driving event with state-dependent inputs, not a "
                "piecewise-constant setup; run it with run_driving_experiment()"
            ) from None
        raise ExperimentError(
            f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}"
        ) from None
    return builder(name, system, {k: v for k, v in overrides.items() if v is not None},
                   equilibrium_hint)
