"""The assembled piecewise-linear torsional system: the contract between models and solvers.

A model (``twin.model.rig``) assembles elements into a :class:`System`; solvers
(``twin.solvers.integrate``), modal analysis (``twin.model.modal``), experiments and the JSON export
consume it. Nothing here does I/O.

Equations of motion, with theta the generalised coordinates (rad)::

    I theta'' + C theta' + K theta = T(t) - sum_c a_c * F_c(x_c, x_c')

where for each clearance element c the relative displacement at the contact radius is
``x_c = a_i theta_i + a_j theta_j`` (metres; ``a_j`` is 0 and the dof ``None`` when the element goes
to ground) and the contact force is a dead zone of width ``lash_m``::

    F = k (x - lash/2)   for x >  lash/2      (side +1 in contact)
    F = 0                for |x| <= lash/2    (teeth apart)
    F = k (x + lash/2)   for x < -lash/2      (side -1 in contact)

An optional contact damping ``c_contact`` adds ``c_contact * x'`` only while in contact; the sum is
clipped so that it never pulls the flanks together (Modelica ElastoBacklash lesson).

Dry friction elements (:class:`Friction`) act on ``v_f = theta_i' - theta_j'`` (``j`` None: to
ground) with a torque ``-F sign(v_f)`` while sliding; at ``v_f = 0`` the element sticks (the two
coordinates move together) as long as the torque needed to hold it stays within ``F_s`` (stiction).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from twin.errors import ModelError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Clearance:
    """A contact with a dead zone (gear mesh with backlash, parking pawl in its notch)."""

    name: str
    dofs: tuple[int, int | None]
    coefficients_m: tuple[float, float]
    stiffness_n_per_m: float
    lash_m: float
    contact_damping_ns_per_m: float = 0.0
    counts_impacts: bool = True  # False: a stiffness kink (stiffening tyre), not a clunk

    def displacement_m(self, theta_rad: FloatArray) -> FloatArray:
        """Relative displacement x at the contact radius.

        Parameters
        ----------
        theta_rad : array, shape (n_dof,) or (n_dof, n)

        Returns
        -------
        array, shape () or (n,)
        """
        i, j = self.dofs
        x = self.coefficients_m[0] * theta_rad[i]
        if j is not None:
            x = x + self.coefficients_m[1] * theta_rad[j]
        return np.asarray(x, dtype=float)

    def gap_vector(self, n_dof: int) -> FloatArray:
        """Row vector g with x = g @ theta, shape (n_dof,)."""
        g = np.zeros(n_dof)
        i, j = self.dofs
        g[i] += self.coefficients_m[0]
        if j is not None:
            g[j] += self.coefficients_m[1]
        return g


@dataclass(frozen=True)
class Friction:
    """Coulomb friction with stiction on ``theta_i - theta_j`` (``j`` None: to ground).

    Sliding (``v = omega_i - omega_j != 0``) it applies ``-torque_nm * sign(v)`` to ``i`` and the
    reaction to ``j``; stuck (``v = 0``) it holds as long as the torque needed stays within
    ``stiction_torque_nm`` (>= ``torque_nm``).
    """

    name: str
    dofs: tuple[int, int | None]
    torque_nm: float
    stiction_torque_nm: float

    def row(self, n_dof: int) -> FloatArray:
        """Row vector c with v = c @ omega, shape (n_dof,)."""
        c = np.zeros(n_dof)
        i, j = self.dofs
        c[i] += 1.0
        if j is not None:
            c[j] -= 1.0
        return c


@dataclass(frozen=True)
class Channel:
    """A derived output that is a linear combination of coordinates (e.g. an axle twist)."""

    name: str
    dofs: tuple[int, ...]
    coefficients: tuple[float, ...]
    unit: str = "rad"

    def evaluate(self, theta_rad: FloatArray) -> FloatArray:
        """Channel value; theta shape (n_dof,) or (n_dof, n) -> shape () or (n,)."""
        out = np.zeros(np.shape(theta_rad)[1:])
        for d, c in zip(self.dofs, self.coefficients, strict=True):
            out = out + c * theta_rad[d]
        return np.asarray(out, dtype=float)


@dataclass(frozen=True)
class RigLoad:
    """The rig's hanging-mass load: the hubs it acts on and the mean load of the torsion bars.

    A mass m on a bar adds ``torque_sign * m * g * arm`` to its hub on top of the mean load.
    """

    dofs: tuple[int, int]  # left, right hub
    torque_sign: float
    arm_length_m: float
    mean_load_torque_nm: float
    g_m_per_s2: float
    with_bar: bool


@dataclass(frozen=True)
class Vehicle:
    """The vehicle side of a powertrain model (ratios, tyre, mass) read by the driving events."""

    trans_ratio: float
    fd_ratio: float
    turbine_drag_nms_per_rad: float
    tyre_radius_m: float
    vehicle_mass_kg: float
    g_m_per_s2: float
    engine_dof: int
    tyre_dof: int
    brake_dofs: tuple[int, ...]


@dataclass(frozen=True)
class Reduction:
    """How a constrained system's coordinates q map back to the full ones: ``theta = T q``."""

    transform: FloatArray  # T, shape (n_full, n_reduced)
    full_dof_names: tuple[str, ...]
    state: str  # the constraint state's name


@dataclass(frozen=True)
class System:
    """Linear part (I, C, K without clearance elements), clearances and derived channels.

    The typed extras: ``params_path`` the parameter file it was built from; ``mode_groups`` (mode
    name -> coordinates, None: one group per coordinate) and ``mode_pairs`` name the modes
    (``twin.model.modal``); ``load`` the rig's hanging masses, ``vehicle`` a powertrain's vehicle
    side, ``gear`` the gear engaged, ``reduction`` set on a constrained system.
    """

    name: str
    dof_names: tuple[str, ...]
    inertia_kgm2: FloatArray
    damping_nms_per_rad: FloatArray
    stiffness_nm_per_rad: FloatArray
    clearances: tuple[Clearance, ...] = ()
    channels: tuple[Channel, ...] = ()
    frictions: tuple[Friction, ...] = ()
    params_path: str = ""
    mode_groups: Mapping[str, tuple[int, ...]] | None = None
    mode_pairs: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    load: RigLoad | None = None
    vehicle: Vehicle | None = None
    gear: int | None = None
    reduction: Reduction | None = None

    def __post_init__(self) -> None:
        n = len(self.dof_names)
        for label, m in (
            ("inertia_kgm2", self.inertia_kgm2),
            ("damping_nms_per_rad", self.damping_nms_per_rad),
            ("stiffness_nm_per_rad", self.stiffness_nm_per_rad),
        ):
            if np.shape(m) != (n, n):
                raise ModelError(f"{self.name}: {label} has shape {np.shape(m)}, expected {(n, n)}")
            if not np.allclose(m, np.transpose(m), rtol=1e-12, atol=1e-9 * (np.abs(m).max() + 1)):
                raise ModelError(f"{self.name}: {label} is not symmetric")
        for c in self.clearances:
            for d in c.dofs:
                if d is not None and not 0 <= d < n:
                    raise ModelError(f"{self.name}: clearance {c.name!r} names dof {d} of {n}")
        for f in self.frictions:
            if not all(d is None or 0 <= d < n for d in f.dofs) or f.dofs[0] == f.dofs[1]:
                raise ModelError(f"{self.name}: friction {f.name!r} names dofs {f.dofs} of {n}")
            if not (0.0 <= f.torque_nm <= f.stiction_torque_nm
                    and 0.0 < f.stiction_torque_nm < np.inf):
                raise ModelError(
                    f"{self.name}: friction {f.name!r} needs 0 <= torque_nm "
                    f"({f.torque_nm}) <= stiction_torque_nm ({f.stiction_torque_nm}), "
                    "stiction positive and finite"
                )

    @property
    def n_dof(self) -> int:
        return len(self.dof_names)

    @property
    def stiffness_kinks(self) -> frozenset[str]:
        """The clearances that are stiffness kinks (``counts_impacts`` False, e.g. a stiffening
        tyre), not lashes: no impacts, no lash passages."""
        return frozenset(c.name for c in self.clearances if not c.counts_impacts)

    @property
    def full_dof_names(self) -> tuple[str, ...]:
        """The unconstrained coordinate names (``dof_names`` unless constrained)."""
        return self.reduction.full_dof_names if self.reduction is not None else self.dof_names

    def require_vehicle(self) -> Vehicle:
        """The vehicle side; a model without one (the rig) is refused."""
        if self.vehicle is None:
            raise ModelError(f"{self.name}: not a powertrain model (no vehicle data)")
        return self.vehicle

    def dof(self, name: str) -> int:
        """Index of a coordinate by name."""
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise ModelError(f"{self.name}: no coordinate named {name!r}") from None

    def clearance(self, name: str) -> Clearance:
        for c in self.clearances:
            if c.name == name:
                return c
        raise ModelError(f"{self.name}: no clearance named {name!r}")

    def channel(self, name: str) -> Channel:
        for c in self.channels:
            if c.name == name:
                return c
        raise ModelError(f"{self.name}: no channel named {name!r}")

    def contact_stiffness(self, state: tuple[int, ...]) -> FloatArray:
        """Stiffness matrix of a contact state: K plus k g g^T for every closed clearance.

        Parameters
        ----------
        state : one entry per clearance, +1 / -1 for the flank in contact, 0 for open.
        """
        k = np.array(self.stiffness_nm_per_rad, dtype=float, copy=True)
        for c, s in zip(self.clearances, state, strict=True):
            if s != 0:
                g = c.gap_vector(self.n_dof)
                k += c.stiffness_n_per_m * np.outer(g, g)
        return k

    def contact_offset_torque(self, state: tuple[int, ...]) -> FloatArray:
        """Constant generalised torque of the closed clearances' lash offsets, shape (n_dof,).

        For side s the contact force is k (x - s lash/2), so the constant part enters the right
        side as + a * k * s * lash/2 (cf. the paper's eq. 12).
        """
        t = np.zeros(self.n_dof)
        for c, s in zip(self.clearances, state, strict=True):
            if s != 0:
                t += c.gap_vector(self.n_dof) * c.stiffness_n_per_m * s * 0.5 * c.lash_m
        return t


@dataclass(frozen=True)
class Impact:
    """A clearance closing on one flank (``side`` +1: the flank the load presses), at ``t_s``.

    Shared by the twin's solvers and the emulator's plant, which both report impacts.
    """

    t_s: float
    element: str
    side: int
    rel_velocity_m_per_s: float
