"""The emulator's physical plant: the rig driveline with a hidden, perturbed parameter set.

The plant is the twin's rig model (``twin.model.rig.build_rig``) built from a **seeded random
perturbation** of the shipped parameters (inertias, stiffnesses, damping, lash by a few per cent)
plus what the twin does not model: dry (Coulomb) rolling friction at the tyres, regularised with a
``tanh`` so the equations stay smooth. It is integrated here with scipy's LSODA (``max_step``
1e-4 s as in the paper) with terminal events at every lash crossing, so the integrator never steps
over a kink of the dead-zone force law. It deliberately does not use the twin's own solvers: a
later twin-versus-measurement comparison must not be the twin against itself.

Experiments (:data:`EXPERIMENTS`) are the twin's test plan,
:data:`twin.experiments.definitions.RIG_TESTS`, as the emulated operator runs it:
    ``mass-release-1``  5 kg per side released at t = 0 (no clunk expected)
    ``mass-release-2``  20 kg per side released at t = 0 (clunk: lash crossings)
    ``rocking``         no masses; the bars are rocked by hand (sinusoidal torque at both hubs)
                        for 3 cycles ending at t = 0, then the driveline is free; the hand's
                        torque and rate are the plant's own (:data:`ROCK_HAND_TORQUE_NM`)

Time ``t_s`` is test time: 0 is the release (magnet falling edge) or, for rocking, hands off.
Before the start of any excitation the driveline sits in static equilibrium under the full load
with the lashes taken up. Nothing here does I/O.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import product
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.errors import ConfigError
from twin.experiments.definitions import RIG_TESTS, RigTest
from twin.model.rig import build_rig, load_rig_params
from twin.model.system import Impact, System

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CHUNK_S = 0.5  # integration chunk after the release (see Plant._trajectory)
TEST_STATE_ARMED = 2
TEST_STATE_RELEASED = 3
TEST_STATE_ROCKING = 4


@dataclass(frozen=True)
class EmulatedTest:
    """What happens on the rig in one test (the operator's side, not the plant's parameters)."""

    name: str
    mass_left_kg: float
    mass_right_kg: float
    rocking_torque_nm: float = 0.0
    rocking_frequency_hz: float = 1.2
    rocking_cycles: int = 0
    description: str = ""

    def __post_init__(self) -> None:
        for name in ("mass_left_kg", "mass_right_kg", "rocking_torque_nm",
                     "rocking_frequency_hz"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"experiment {self.name!r}: {name} must be finite")
        if self.mass_left_kg < 0 or self.mass_right_kg < 0:
            raise ConfigError(f"experiment {self.name!r}: masses must be >= 0 kg")
        if self.rocking_cycles < 0 or self.rocking_frequency_hz <= 0:
            raise ConfigError(f"experiment {self.name!r}: bad rocking cycles/frequency")

    @property
    def rocking_duration_s(self) -> float:
        return self.rocking_cycles / self.rocking_frequency_hz

    @property
    def state_before_release(self) -> int:
        return TEST_STATE_ROCKING if self.rocking_cycles else TEST_STATE_ARMED


# What the emulated operator's hand does instead of the test plan: it rocks smoothly (a sine,
# where the plan has alternating pushes) at a steady 1.2 Hz (the plan: the first mode, 1.44 Hz on
# the nominal rig) with 130 N m (the plan: 3 x T_M = 91 N m). A hidden perturbation of the plan,
# as the plant's parameters are of the twin's: the twin's rocking fit must not be handed the truth.
ROCK_HAND_TORQUE_NM = 130.0
ROCK_FREQUENCY_HZ = 1.2


def _emulated(test: RigTest) -> EmulatedTest:
    return EmulatedTest(
        test.name, test.mass_left_kg, test.mass_right_kg,
        rocking_torque_nm=ROCK_HAND_TORQUE_NM if test.rocking else 0.0,
        rocking_frequency_hz=ROCK_FREQUENCY_HZ, rocking_cycles=test.rock_cycles,
        description=test.description,
    )


# The emulator's experiments: the twin's test plan (names, masses, cycles), one registry.
EXPERIMENTS: dict[str, EmulatedTest] = {n: _emulated(t) for n, t in RIG_TESTS.items()}


def get_experiment(name: str) -> EmulatedTest:
    try:
        return EXPERIMENTS[name]
    except KeyError:
        known = ", ".join(sorted(EXPERIMENTS))
        raise ConfigError(f"unknown experiment {name!r}; known: {known}") from None


@dataclass(frozen=True)
class PlantParams:
    """What the twin does not model, and the size of the hidden perturbation."""

    tyre_friction_nm: float = 2.0  # Coulomb rolling friction per tyre (paper 6.2)
    friction_speed_rad_per_s: float = 5e-3  # tanh regularisation speed
    pinion_accel_radius_m: float = 0.040  # pinion-nose accelerometer mounting radius
    sigma_inertia: float = 0.02
    sigma_stiffness: float = 0.04
    sigma_damping: float = 0.10
    sigma_lash: float = 0.03
    max_step_s: float = 1e-4
    rtol: float = 1e-7
    atol_rad: float = 1e-10


@dataclass(frozen=True)
class PlantOutput:
    """Plant response on a time grid; every array has time on its last axis, n samples."""

    t_s: FloatArray  # (n,)
    theta_rad: FloatArray  # (n_dof, n)
    omega_rad_per_s: FloatArray  # (n_dof, n)
    twist_axle_left_rad: FloatArray  # (n,)
    twist_axle_right_rad: FloatArray
    twist_output_shaft_rad: FloatArray
    bar_left_accel_m_per_s2: FloatArray  # tangential at the bar end (arm length)
    bar_right_accel_m_per_s2: FloatArray
    pinion_tangential_accel_m_per_s2: FloatArray
    gaps_m: FloatArray  # (n_clearance, n) contact displacement x of each clearance
    magnet_left: BoolArray  # (n,) True = holding
    magnet_right: BoolArray
    impacts: tuple[Impact, ...] = ()  # every impact of the whole simulated span


def _perturb_params(params: Any, rng: np.random.Generator, pp: PlantParams) -> tuple[Any, dict]:
    """Seeded multiplicative perturbation of the rig parameter set (clipped at +-2.5 sigma)."""
    sigmas = {
        "inertia_": pp.sigma_inertia,
        "stiffness_": pp.sigma_stiffness,
        "damping_": pp.sigma_damping,
        "clearance_": pp.sigma_lash,
    }
    changes: dict[str, float] = {}
    factors: dict[str, float] = {}
    for f in dataclasses.fields(params):
        prefix = next((p for p in sigmas if f.name.startswith(p)), None)
        if prefix is None:
            continue
        factor = 1.0 + sigmas[prefix] * float(np.clip(rng.standard_normal(), -2.5, 2.5))
        factors[f.name] = factor
        changes[f.name] = getattr(params, f.name) * factor
    return dataclasses.replace(params, **changes), factors


def hidden_rig_system(seed: int, pp: PlantParams | None = None) -> tuple[System, dict]:
    """The twin's rig model built from a seeded perturbation of the shipped parameters.

    Returns the hidden System and the perturbation factor of every perturbed parameter.
    """
    pp = pp or PlantParams()
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9A17]))
    params, factors = _perturb_params(load_rig_params(), rng, pp)
    return build_rig(params, with_bar=True), factors


def _named(system: System, names: Sequence[str], fallback: Sequence[int]) -> tuple[int, ...]:
    try:
        return tuple(system.dof(n) for n in names)
    except Exception:
        return tuple(fallback)


class _Dynamics:
    """Equations of motion of a System plus tyre friction and a time-varying hub torque."""

    def __init__(self, system: System, pp: PlantParams, hub_torque: Callable[[float], float]):
        self.sys = system
        self.pp = pp
        self.n = system.n_dof
        self.minv = np.linalg.inv(system.inertia_kgm2)
        self.k = np.asarray(system.stiffness_nm_per_rad, dtype=float)
        self.c = np.asarray(system.damping_nms_per_rad, dtype=float)
        self.g = np.array([c.gap_vector(self.n) for c in system.clearances]).reshape(-1, self.n)
        self.kc = np.array([c.stiffness_n_per_m for c in system.clearances])
        self.cc = np.array([c.contact_damping_ns_per_m for c in system.clearances])
        self.half = np.array([0.5 * c.lash_m for c in system.clearances])
        if system.load is None:
            raise ConfigError(f"system {system.name!r}: no rig load (load_dofs: the two hubs)")
        self.load_dofs = tuple(int(d) for d in system.load.dofs)
        self.tyres = _named(system, ("tyre_left", "tyre_right"), self.load_dofs)
        self.hub_torque = hub_torque
        self.load_vec = np.zeros(self.n)
        self.load_vec[list(self.load_dofs)] = 1.0
        # precomputed for rhs(): acc = -A y + M^-1 (load + contact + friction)
        self._a = self.minv @ np.hstack((self.k, self.c))
        self._ml = self.minv @ self.load_vec
        self._nc = len(system.clearances)
        self._g2 = [np.concatenate((gc, np.zeros(self.n))) for gc in self.g]
        self._gd = [np.concatenate((np.zeros(self.n), gc)) for gc in self.g]
        self._mg = [self.minv @ gc for gc in self.g]
        self._half = [float(h) for h in self.half]
        self._kc = [float(k) for k in self.kc]
        self._cc = [float(c) for c in self.cc]
        self._fric = [(d, self.minv[:, d].copy()) for d in self.tyres]
        self._tf = pp.tyre_friction_nm
        self._w = pp.friction_speed_rad_per_s

    def contact_forces(self, x: FloatArray, xdot: FloatArray) -> FloatArray:
        """Dead-zone force per clearance, damping clipped so it never pulls flanks together.

        x, xdot shape (n_c,) or (n_c, n) -> same shape.
        """
        half = self.half.reshape((-1,) + (1,) * (x.ndim - 1))
        kc = self.kc.reshape(half.shape)
        cc = self.cc.reshape(half.shape)
        pos = x > half
        neg = x < -half
        f = np.where(pos, kc * (x - half), np.where(neg, kc * (x + half), 0.0))
        f = f + np.where(pos | neg, cc * xdot, 0.0)
        return np.where(pos, np.maximum(f, 0.0), np.where(neg, np.minimum(f, 0.0), 0.0))

    def accel(self, t: FloatArray | float, theta: FloatArray, omega: FloatArray) -> FloatArray:
        """theta'' for theta, omega shape (n_dof,) or (n_dof, n); t scalar or (n,)."""
        x = self.g @ theta
        xdot = self.g @ omega
        fc = self.contact_forces(x, xdot)
        th = np.vectorize(self.hub_torque, otypes=[float])(t) if np.ndim(t) else self.hub_torque(
            float(t)
        )
        torque = np.multiply.outer(self.load_vec, th) if np.ndim(t) else self.load_vec * th
        torque = torque - self.c @ omega - self.k @ theta - self.g.T @ fc
        fr = self.pp.tyre_friction_nm * np.tanh(
            omega[list(self.tyres)] / self.pp.friction_speed_rad_per_s
        )
        torque[list(self.tyres)] -= fr
        out: FloatArray = self.minv @ torque
        return out

    def rhs(self, t: float, y: FloatArray) -> FloatArray:
        """Hot path of the integrator: scalar contact laws, one matrix-vector product."""
        n = self.n
        acc = self._ml * self.hub_torque(t) - self._a @ y
        for c in range(self._nc):
            x = float(self._g2[c] @ y)
            h = self._half[c]
            if x > h:
                f = max(self._kc[c] * (x - h) + self._cc[c] * float(self._gd[c] @ y), 0.0)
            elif x < -h:
                f = min(self._kc[c] * (x + h) + self._cc[c] * float(self._gd[c] @ y), 0.0)
            else:
                continue
            acc -= f * self._mg[c]
        for d, col in self._fric:
            acc -= self._tf * math.tanh(y[n + d] / self._w) * col
        out = np.empty(2 * n)
        out[:n] = y[n:]
        out[n:] = acc
        return out

    def jac(self, t: float, y: FloatArray) -> FloatArray:
        n = self.n
        theta, omega = y[:n], y[n:]
        x = self.g @ theta
        closed = np.abs(x) > self.half
        kk = self.k + (self.g[closed].T * self.kc[closed]) @ self.g[closed]
        cm = self.c + (self.g[closed].T * self.cc[closed]) @ self.g[closed]
        cm = np.array(cm, copy=True)
        w = self.pp.friction_speed_rad_per_s
        for d in self.tyres:
            cm[d, d] += self.pp.tyre_friction_nm / w / math.cosh(min(omega[d] / w, 300.0)) ** 2
        jac = np.zeros((2 * n, 2 * n))
        jac[:n, n:] = np.eye(n)
        jac[n:, :n] = -self.minv @ kk
        jac[n:, n:] = -self.minv @ cm
        return jac

    def equilibrium(self, hub_torque_nm: float) -> FloatArray:
        """Static equilibrium theta (n_dof,) under a constant hub torque, lashes taken up."""
        torque = self.load_vec * hub_torque_nm
        n_c = len(self.sys.clearances)
        candidates = [*product((1, -1), repeat=n_c), *product((1, -1, 0), repeat=n_c)]
        for state in candidates:
            ks = self.sys.contact_stiffness(state)
            if np.linalg.cond(ks) > 1e14:
                continue
            theta = np.linalg.solve(ks, torque + self.sys.contact_offset_torque(state))
            x = self.g @ theta
            ok = all(
                (s == 1 and xi >= h) or (s == -1 and xi <= -h) or (s == 0 and abs(xi) <= h)
                for s, xi, h in zip(state, x, self.half, strict=True)
            )
            if ok:
                return np.asarray(theta, dtype=float)
        raise ConfigError(f"system {self.sys.name!r}: no static equilibrium for the load")


@dataclass
class _Trajectory:
    """Dense solution pieces [(t0, t1, OdeSolution)] plus the rest state before t_start."""

    t_start_s: float
    t_end_s: float
    y_rest: FloatArray
    y_end: FloatArray
    pieces: list[tuple[float, float, Any]] = field(default_factory=list)
    impacts: list[Impact] = field(default_factory=list)
    #: allowed crossing direction of each lash event (after a crossing only the reverse)
    allowed: list[float] = field(default_factory=list)

    def state(self, t_s: FloatArray) -> FloatArray:
        """State y (2 n_dof, n) at times t_s (n,); constant rest state before t_start."""
        y = np.repeat(self.y_rest[:, None], len(t_s), axis=1)
        starts = np.array([p[0] for p in self.pieces])
        idx = np.searchsorted(starts, t_s, side="right") - 1
        for k in np.unique(idx[(idx >= 0) & (t_s >= self.t_start_s)]):
            sel = (idx == k) & (t_s >= self.t_start_s)
            t0, t1, sol = self.pieces[k]
            y[:, sel] = sol(np.clip(t_s[sel], t0, t1))
        return y


class Plant:
    """A System driven through an :class:`EmulatedTest`, integrated with LSODA.

    Parameters
    ----------
    system : the (hidden) plant model; its ``load`` names the two hubs, the arm
        and the mean load (without one, defaults here and a ConfigError on simulating).
    params : friction and integration settings.
    """

    def __init__(self, system: System, params: PlantParams | None = None) -> None:
        self.system = system
        self.params = params or PlantParams()
        load = system.load
        self.arm_length_m = load.arm_length_m if load else 0.6
        self.mean_load_torque_nm = load.mean_load_torque_nm if load else 0.0
        self.g_m_per_s2 = load.g_m_per_s2 if load else 9.81
        self.sign = load.torque_sign if load else -1.0
        self.perturbation: dict[str, float] = {}
        self._cache: dict[EmulatedTest, _Trajectory] = {}

    @classmethod
    def hidden(cls, seed: int, params: PlantParams | None = None) -> Plant:
        """The emulator's plant: the twin's rig model with a seeded hidden perturbation."""
        params = params or PlantParams()
        system, factors = hidden_rig_system(seed, params)
        plant = cls(system, params)
        plant.perturbation = factors
        return plant

    # -- loads ----------------------------------------------------------------------------
    def released_torque_nm(self, test: EmulatedTest) -> float:
        """T_L per side (mean of both sides; the emulator uses equal masses per side)."""
        m = 0.5 * (test.mass_left_kg + test.mass_right_kg)
        return m * self.g_m_per_s2 * self.arm_length_m

    def hub_torque_nm(self, test: EmulatedTest, t_s: float) -> float:
        """Torque applied at each hub (signed as the model's load) at test time t_s."""
        t_m = self.mean_load_torque_nm
        if t_s < 0.0:
            torque = t_m + self.released_torque_nm(test)
            t_r = test.rocking_duration_s
            if test.rocking_cycles and t_s >= -t_r:
                phase = 2.0 * math.pi * test.rocking_frequency_hz * (t_s + t_r)
                torque += test.rocking_torque_nm * math.sin(phase)
            return self.sign * torque
        return self.sign * t_m

    # -- simulation -----------------------------------------------------------------------
    def _dynamics(self, test: EmulatedTest) -> _Dynamics:
        return _Dynamics(self.system, self.params, lambda t: self.hub_torque_nm(test, t))

    def _trajectory(self, test: EmulatedTest, t_end_s: float) -> _Trajectory:
        """The cached trajectory of a test, extended to at least ``t_end_s``.

        The span is integrated in fixed chunks (the excitation, then CHUNK_S pieces after the
        release), so the result does not depend on how far the first caller asked for: after a
        clunk the response is sensitive to every step-size choice, and the emulator must be
        reproducible."""
        traj = self._cache.get(test)
        if traj is None:
            dyn = self._dynamics(test)
            t_start = -test.rocking_duration_s if test.rocking_cycles else 0.0
            load = self.sign * (self.mean_load_torque_nm + self.released_torque_nm(test))
            y0 = np.concatenate((dyn.equilibrium(load), np.zeros(self.system.n_dof)))
            traj = _Trajectory(t_start, t_start, y0, y_end=y0)
            if t_start < 0.0:
                traj.y_end = self._integrate(dyn, t_start, 0.0, y0, traj)
                traj.t_end_s = 0.0
            self._cache[test] = traj
        if traj.t_end_s < t_end_s:
            dyn = self._dynamics(test)
            while traj.t_end_s < t_end_s:
                t1 = traj.t_end_s + CHUNK_S
                traj.y_end = self._integrate(dyn, traj.t_end_s, t1, traj.y_end, traj)
                traj.t_end_s = t1
        return traj

    def _integrate(
        self, dyn: _Dynamics, t0: float, t1: float, y0: FloatArray, traj: _Trajectory
    ) -> FloatArray:
        """Integrate [t0, t1] restarting at every lash crossing; returns the end state."""
        # imported here: a cached emulator plan never integrates, and scipy.integrate
        # costs seconds to import inside the TCG-emulated test VM
        from scipy.integrate import solve_ivp

        n = dyn.n
        n_c = len(dyn.half)
        # allowed crossing direction of each event function; after a crossing only the reverse
        if not traj.allowed:
            traj.allowed = [0.0] * (2 * n_c)
        allowed = traj.allowed
        pp = self.params
        atol = np.concatenate((np.full(n, pp.atol_rad), np.full(n, pp.atol_rad * 1e3)))
        t, y = t0, y0
        while t < t1 - 1e-12:
            events = []
            for e in range(2 * n_c):
                c, sgn = divmod(e, 2)
                offset = dyn.half[c] if sgn == 0 else -dyn.half[c]

                def ev(tt: float, yy: FloatArray, c: int = c, off: float = offset) -> float:
                    return float(dyn.g[c] @ yy[:n] - off)

                ev.terminal = True  # type: ignore[attr-defined]
                ev.direction = allowed[e]  # type: ignore[attr-defined]
                events.append(ev)
            sol = solve_ivp(
                dyn.rhs, (t, t1), y, method="LSODA", jac=dyn.jac, events=events,
                max_step=pp.max_step_s, rtol=pp.rtol, atol=atol, dense_output=True,
            )  # fmt: skip
            if sol.status < 0:
                raise ConfigError(f"plant integration failed at t = {t:.6f} s: {sol.message}")
            t_new = float(sol.t[-1])
            traj.pieces.append((t, t_new, sol.sol))
            y = sol.y[:, -1]
            if sol.status == 1:
                for e, te in enumerate(sol.t_events):
                    if len(te) == 0:
                        continue
                    c, sgn = divmod(e, 2)
                    xdot = float(dyn.g[c] @ y[n:])
                    allowed[e] = -1.0 if xdot > 0 else 1.0
                    # crossing outward through +lash/2 (sgn 0) or -lash/2 (sgn 1) closes a contact
                    if (sgn == 0 and xdot > 0) or (sgn == 1 and xdot < 0):
                        traj.impacts.append(Impact(
                            t_new, self.system.clearances[c].name, 1 if sgn == 0 else -1, xdot
                        ))  # fmt: skip
            t = t_new
        return np.asarray(y, dtype=float)

    def simulate(self, test: EmulatedTest, t_s: Sequence[float] | FloatArray) -> PlantOutput:
        """Plant response at test times ``t_s`` (n,), sorted or not.

        The whole span up to ``max(t_s)`` is integrated once and cached per test.
        """
        t = np.asarray(t_s, dtype=float)
        if t.ndim != 1 or t.size == 0:
            raise ConfigError("simulate: t_s must be a non-empty 1-D array")
        traj = self._trajectory(test, max(float(t.max()), 0.0) + 1e-6)
        y = traj.state(t)
        n = self.system.n_dof
        theta, omega = y[:n], y[n:]
        dyn = self._dynamics(test)
        acc = dyn.accel(t, theta, omega)
        hubs = list(dyn.load_dofs)
        pinion = _named(self.system, ("fd_pinion",), (self.system.clearances[-1].dofs[0],))[0]
        ch = {c.name: c.evaluate(theta) for c in self.system.channels}
        zeros = np.zeros_like(t)
        holding = t < 0.0
        return PlantOutput(
            t_s=t,
            theta_rad=theta,
            omega_rad_per_s=omega,
            twist_axle_left_rad=ch.get("twist_axle_left", zeros),
            twist_axle_right_rad=ch.get("twist_axle_right", zeros),
            twist_output_shaft_rad=ch.get("twist_output_shaft", zeros),
            bar_left_accel_m_per_s2=self.arm_length_m * acc[hubs[0]],
            bar_right_accel_m_per_s2=self.arm_length_m * acc[hubs[1]],
            pinion_tangential_accel_m_per_s2=self.params.pinion_accel_radius_m * acc[pinion],
            gaps_m=dyn.g @ theta,
            magnet_left=holding.copy(),
            magnet_right=holding.copy(),
            impacts=tuple(traj.impacts),
        )

    def first_mode_hz(self, state: tuple[int, ...] | None = None) -> float:
        """Lowest undamped natural frequency (Hz) with the clearances closed (default side +1)."""
        state = state or (1,) * len(self.system.clearances)
        k = self.system.contact_stiffness(state)
        lam = np.linalg.eigvals(np.linalg.solve(self.system.inertia_kgm2, k)).real
        lam = np.sort(lam[lam > 1e-6])
        return float(np.sqrt(lam[0]) / (2 * np.pi))
