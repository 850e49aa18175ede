"""A generic lumped torsional network: inertias joined by linear springs, dead-zone clearances,
stiffening (piecewise-linear) springs, and dry friction to ground.

This is the emulator's own description of a driveline, independent of the twin's model: every
element acts on a *relative coordinate* ``x = sum(coeff * theta[dof])`` (an angle for shafts and
splines, a contact displacement in metres for gear meshes and the pawl) and puts the reaction
``-coeff * f(x, x_dot)`` back on each of its coordinates. Between kinks every force law is affine
in the state, so the network is an affine linear system per *regime* (which side every clearance
touches, which segment every stiffening spring is on, whether every friction coordinate sticks or
slides which way): :meth:`Driveline.regime_matrix` gives that system, and
:mod:`emulator.physics.stepper` integrates it exactly. Nothing here does I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from daq.errors import ConfigError

FloatArray = NDArray[np.float64]

#: a regime: (clearance sides -1/0/+1..., spring segments -1/0/+1..., friction 0 stick/+-1 slide)
Regime = tuple[int, ...]


@dataclass(frozen=True)
class Terms:
    """``x = sum(c * theta[d] for d, c in pairs)``; ``to_m`` converts x to metres (reports)."""

    pairs: tuple[tuple[int, float], ...]
    to_m: float = 1.0

    def vector(self, n: int) -> FloatArray:
        g = np.zeros(n)
        for d, c in self.pairs:
            g[d] += c
        return g


@dataclass(frozen=True)
class Spring:
    """Linear spring and viscous damper on a relative coordinate."""

    name: str
    terms: Terms
    stiffness: float
    damping: float = 0.0


@dataclass(frozen=True)
class Clearance:
    """Dead zone of width ``lash`` centred on x = 0; in contact a spring (and a damper that never
    pulls the flanks together: contact ends when the total force would change sign)."""

    name: str
    terms: Terms
    stiffness: float
    lash: float
    damping: float = 0.0

    @property
    def half(self) -> float:
        return 0.5 * self.lash


@dataclass(frozen=True)
class StiffeningSpring:
    """Symmetric piecewise-linear spring: ``stiffness`` for ``|x| <= knee``, ``stiffness *
    ratio`` beyond (the force is continuous at the knee), plus a viscous damper."""

    name: str
    terms: Terms
    stiffness: float
    knee: float
    ratio: float
    damping: float = 0.0

    def force(self, x: FloatArray | float) -> FloatArray | float:
        k0, k1, d = self.stiffness, self.stiffness * self.ratio, self.knee
        ax = np.abs(x)
        out: FloatArray = np.sign(x) * np.where(ax <= d, k0 * ax, k0 * d + k1 * (ax - d))
        return out


@dataclass(frozen=True)
class DryFriction:
    """Coulomb friction of coordinate ``dof`` against ground: ``kinetic_nm`` while it slides,
    held still while the torque needed to hold it stays within ``static_nm`` (stiction)."""

    name: str
    dof: int
    kinetic_nm: float
    static_nm: float


Element = Spring | Clearance | StiffeningSpring


@dataclass(frozen=True)
class Driveline:
    """The network. ``load_dofs`` take the hub torque; ``hand_dofs`` the rocking torque."""

    dof_names: tuple[str, ...]
    inertia_kgm2: tuple[float, ...]
    springs: tuple[Spring, ...] = ()
    clearances: tuple[Clearance, ...] = ()
    stiffening: tuple[StiffeningSpring, ...] = ()
    friction: tuple[DryFriction, ...] = ()
    ground_damping: tuple[tuple[int, float], ...] = ()  # (dof, N m s/rad) to ground
    load_dofs: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.dof_names)
        if len(self.inertia_kgm2) != n or not all(j > 0 for j in self.inertia_kgm2):
            raise ConfigError("driveline: one positive inertia per coordinate")
        for e in self.elements:
            if not all(0 <= d < n for d, _ in e.terms.pairs):
                raise ConfigError(f"driveline element {e.name!r}: coordinate out of range")
            if not e.stiffness >= 0:
                raise ConfigError(f"driveline element {e.name!r}: stiffness must be >= 0")
        for c in self.clearances:
            if not c.lash > 0:
                raise ConfigError(f"clearance {c.name!r}: lash must be > 0 (else a Spring)")
        for f in self.friction:
            if not 0 <= f.kinetic_nm <= f.static_nm:
                raise ConfigError(f"friction {f.name!r}: need 0 <= kinetic <= static torque")

    # -- sizes and indices ----------------------------------------------------------------
    @property
    def n_dof(self) -> int:
        return len(self.dof_names)

    @property
    def n_state(self) -> int:
        """theta (n), omega (n), the hand oscillator (sin, cos) and the constant 1."""
        return 2 * self.n_dof + 3

    def dof(self, name: str) -> int:
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise ConfigError(f"driveline: no coordinate {name!r}") from None

    @property
    def elements(self) -> tuple[Element, ...]:
        out: tuple[Element, ...] = (*self.springs, *self.clearances, *self.stiffening)
        return out

    def element(self, name: str) -> Element:
        for e in self.elements:
            if e.name == name:
                return e
        raise ConfigError(f"driveline: no element {name!r}")

    def g(self, terms: Terms) -> FloatArray:
        return terms.vector(self.n_dof)

    # -- regimes --------------------------------------------------------------------------
    def contact_regime(self) -> Regime:
        """Every clearance on side +1, springs on their linear segment, friction sticking."""
        return (1,) * len(self.clearances) + (0,) * (len(self.stiffening) + len(self.friction))

    def stiffness_and_offset(self, regime: Regime) -> tuple[FloatArray, FloatArray]:
        """K (n, n) and the constant torque b (n,) of the elastic forces: tau = -K theta + b."""
        n = self.n_dof
        k = np.zeros((n, n))
        b = np.zeros(n)
        for s in self.springs:
            g = self.g(s.terms)
            k += s.stiffness * np.outer(g, g)
        nc = len(self.clearances)
        for c, side in zip(self.clearances, regime[:nc], strict=True):
            if side:
                g = self.g(c.terms)
                k += c.stiffness * np.outer(g, g)
                b += side * c.stiffness * c.half * g  # f = k (x - side * half)
        segs = regime[nc: nc + len(self.stiffening)]
        for st, seg in zip(self.stiffening, segs, strict=True):
            g = self.g(st.terms)
            k1 = st.stiffness * (st.ratio if seg else 1.0)
            k += k1 * np.outer(g, g)
            # f = k1 x + seg (k0 - k1) knee on the outer segments
            b -= seg * (st.stiffness - k1) * st.knee * g
        return k, b

    def damping_matrix(self, regime: Regime) -> FloatArray:
        n = self.n_dof
        c = np.zeros((n, n))
        damped: tuple[Spring | StiffeningSpring, ...] = (*self.springs, *self.stiffening)
        for e in damped:
            g = self.g(e.terms)
            c += e.damping * np.outer(g, g)
        for cl, side in zip(self.clearances, regime[: len(self.clearances)], strict=True):
            if side:
                g = self.g(cl.terms)
                c += cl.damping * np.outer(g, g)
        for d, cd in self.ground_damping:
            c[d, d] += cd
        return c

    def regime_matrix(self, regime: Regime, hub_torque_nm: float,
                      hand: tuple[float, float]) -> FloatArray:
        """Affine system ``z' = A z`` of the state z = (theta, omega, sin, cos, 1) in a regime.

        ``hand`` is the rocking torque amplitude at the load coordinates and its angular
        frequency (0, 0: none).
        Stuck friction coordinates have zero rows (they keep angle and zero speed).
        """
        n = self.n_dof
        k, b = self.stiffness_and_offset(regime)
        c = self.damping_matrix(regime)
        minv = 1.0 / np.asarray(self.inertia_kgm2)
        fr_states = regime[len(self.clearances) + len(self.stiffening):]
        load = np.zeros(n)
        load[list(self.load_dofs)] = 1.0
        b = b + load * hub_torque_nm
        for f, st in zip(self.friction, fr_states, strict=True):
            if st:
                b[f.dof] -= st * f.kinetic_nm
        amp, w = hand
        a = np.zeros((self.n_state, self.n_state))
        a[:n, n: 2 * n] = np.eye(n)
        a[n: 2 * n, :n] = -minv[:, None] * k
        a[n: 2 * n, n: 2 * n] = -minv[:, None] * c
        a[n: 2 * n, 2 * n] = minv * load * amp  # hand torque amp * sin
        a[n: 2 * n, -1] = minv * b
        a[2 * n, 2 * n + 1] = w  # d sin = w cos
        a[2 * n + 1, 2 * n] = -w  # d cos = -w sin
        for f, st in zip(self.friction, fr_states, strict=True):
            if st == 0:
                a[f.dof, :] = 0.0
                a[n + f.dof, :] = 0.0
        return a

    def holding_torque_rows(self, regime: Regime, phase_torque: float,
                            hand_amp: float) -> FloatArray:
        """Rows (n_friction, n_state): the torque each friction coordinate's neighbours put on it
        (what stiction must hold), as a linear map of the state z."""
        n = self.n_dof
        k, b = self.stiffness_and_offset(regime)
        c = self.damping_matrix(regime)
        load = np.zeros(n)
        load[list(self.load_dofs)] = 1.0
        rows = np.zeros((len(self.friction), self.n_state))
        for i, f in enumerate(self.friction):
            d = f.dof
            rows[i, :n] = -k[d]
            rows[i, n: 2 * n] = -c[d]
            rows[i, 2 * n] = load[d] * hand_amp
            rows[i, -1] = b[d] + load[d] * phase_torque
        return rows

    # -- statics and modes ----------------------------------------------------------------
    def equilibrium(self, hub_torque_nm: float, regime: Regime | None = None) -> FloatArray:
        """theta (n,) with the load on every load coordinate, friction coordinates free (they
        settle where their springs carry nothing), in ``regime`` (default: contact_regime)."""
        regime = regime or self.contact_regime()
        k, b = self.stiffness_and_offset(regime)
        load = np.zeros(self.n_dof)
        load[list(self.load_dofs)] = hub_torque_nm
        try:
            theta = np.linalg.solve(k, b + load)
        except np.linalg.LinAlgError as exc:
            raise ConfigError("driveline: no static equilibrium (not grounded)") from exc
        return np.asarray(theta, dtype=float)

    def natural_frequencies_hz(self, regime: Regime | None = None) -> FloatArray:
        """Undamped natural frequencies (ascending) with friction coordinates free."""
        k, _ = self.stiffness_and_offset(regime or self.contact_regime())
        j = np.asarray(self.inertia_kgm2)
        s = 1.0 / np.sqrt(j)
        lam = np.linalg.eigvalsh(s[:, None] * k * s[None, :])
        return np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * math.pi)


def chain_terms(a: int | None, b: int, ca: float = 1.0, cb: float = 1.0,
                to_m: float = 1.0) -> Terms:
    """x = cb * theta_b - ca * theta_a (a None: grounded)."""
    pairs: Sequence[tuple[int, float]] = ((b, cb),) if a is None else ((b, cb), (a, -ca))
    return Terms(tuple(pairs), to_m)
