"""Torsional lumped elements and their assembly into a :class:`twin.model.system.System`.

Each element knows the coordinates it connects and stamps its contribution into the global inertia
(I), damping (C) and stiffness (K) matrices, like the element matrices of the paper's eq. 13-14.
Coordinates are numbered by the model; the :class:`Assembler` only adds into the matrices, so later
powertrain models (planetary sets, differentials) can bring their own elements with a ``stamp``
method without touching this module.

Contacts are described by a relative displacement at the contact radius, ``x = g @ theta`` in
metres, with coefficient vector ``g`` (``twin.model.system`` convention). A linear contact of
stiffness ``k`` (N/m) adds ``k g g^T`` to K. A :class:`ClearanceElement` wraps such a contact into a
dead zone of width ``lash_m``; it contributes nothing to the linear matrices and becomes a
:class:`twin.model.system.Clearance` handled by the solvers (inside the gap it transmits no force,
and its optional contact damping is clipped by the solvers so that it never pulls the flanks
together).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from twin.errors import ModelError
from twin.model.system import (
    Channel,
    Clearance,
    FloatArray,
    Friction,
    RigLoad,
    System,
    Vehicle,
)


class Element(Protocol):
    """Anything that can add itself into the assembled matrices."""

    def stamp(self, asm: Assembler) -> None: ...


def _pair(i: int, j: int | None) -> list[tuple[int, float]]:
    """Relative rotation theta_i - theta_j as (dof, coefficient) terms; j None means ground."""
    return [(i, 1.0)] if j is None else [(i, 1.0), (j, -1.0)]


@dataclass(frozen=True)
class Inertia:
    """A rotating inertia lumped on one coordinate."""

    dof: int
    inertia_kgm2: float

    def stamp(self, asm: Assembler) -> None:
        if not self.inertia_kgm2 > 0.0:
            raise ModelError(
                f"inertia on coordinate {asm.dof_label(self.dof)} must be positive, "
                f"got {self.inertia_kgm2!r} kg m^2"
            )
        asm.add_inertia(self.dof, self.inertia_kgm2)


@dataclass(frozen=True)
class ShaftSpring:
    """Torsional spring between two coordinates (``j=None``: to ground), N m/rad."""

    i: int
    j: int | None
    stiffness_nm_per_rad: float

    def stamp(self, asm: Assembler) -> None:
        if not self.stiffness_nm_per_rad >= 0.0:
            raise ModelError(f"shaft spring {asm.dof_label(self.i)}: negative stiffness")
        asm.add_quadratic("K", _pair(self.i, self.j), self.stiffness_nm_per_rad)


@dataclass(frozen=True)
class ShaftDamper:
    """Viscous damper in parallel with a shaft (relative velocity), N m s/rad."""

    i: int
    j: int | None
    damping_nms_per_rad: float

    def stamp(self, asm: Assembler) -> None:
        if not self.damping_nms_per_rad >= 0.0:
            raise ModelError(f"shaft damper {asm.dof_label(self.i)}: negative damping")
        asm.add_quadratic("C", _pair(self.i, self.j), self.damping_nms_per_rad)


@dataclass(frozen=True)
class InertialDamper:
    """Damping to ground on one coordinate (diagonal only, the paper's 'inertial damping')."""

    dof: int
    damping_nms_per_rad: float

    def stamp(self, asm: Assembler) -> None:
        if not self.damping_nms_per_rad >= 0.0:
            raise ModelError(f"inertial damper {asm.dof_label(self.dof)}: negative damping")
        asm.add_quadratic("C", [(self.dof, 1.0)], self.damping_nms_per_rad)


@dataclass(frozen=True)
class Shaft:
    """A shaft element as in the paper's eq. 13: spring, parallel damper, own inertia split 50/50.

    ``j=None`` grounds the far end (its half of the inertia then goes to ground, i.e. is dropped).
    """

    i: int
    j: int | None
    stiffness_nm_per_rad: float
    damping_nms_per_rad: float = 0.0
    inertia_kgm2: float = 0.0

    def stamp(self, asm: Assembler) -> None:
        if self.inertia_kgm2 < 0.0:
            raise ModelError(f"shaft {asm.dof_label(self.i)}: negative inertia")
        asm.add(
            ShaftSpring(self.i, self.j, self.stiffness_nm_per_rad),
            ShaftDamper(self.i, self.j, self.damping_nms_per_rad),
        )
        for d in (self.i, self.j):
            if d is not None and self.inertia_kgm2 > 0.0:
                asm.add_inertia(d, 0.5 * self.inertia_kgm2)


@dataclass(frozen=True)
class LinearContact:
    """A linear contact spring (N/m) acting on ``x = sum_k a_k theta_k`` (m).

    The general form behind gear meshes and grounded contacts. Any number of coordinates may take
    part (a planetary mesh moves with sun, planet and carrier, paper eq. 7); a ``None`` dof is
    ground and contributes nothing. Only one- and two-coordinate contacts can become clearances
    (the :class:`twin.model.system.Clearance` contract).
    """

    dofs: tuple[int | None, ...]
    coefficients_m: tuple[float, ...]
    stiffness_n_per_m: float
    damping_ns_per_m: float = 0.0

    def terms(self) -> list[tuple[int, float]]:
        if len(self.dofs) != len(self.coefficients_m):
            raise ModelError(f"contact {self.dofs}: one coefficient per coordinate is needed")
        return [
            (d, a) for d, a in zip(self.dofs, self.coefficients_m, strict=True) if d is not None
        ]

    def stamp(self, asm: Assembler) -> None:
        if not self.stiffness_n_per_m >= 0.0 or not self.damping_ns_per_m >= 0.0:
            raise ModelError(f"contact on {self.dofs}: negative stiffness or damping")
        asm.add_quadratic("K", self.terms(), self.stiffness_n_per_m)
        asm.add_quadratic("C", self.terms(), self.damping_ns_per_m)


def gear_mesh(
    i: int,
    j: int,
    radius_i_m: float,
    radius_j_m: float,
    stiffness_n_per_m: float,
    *,
    reverses: bool = False,
    damping_ns_per_m: float = 0.0,
) -> LinearContact:
    """Gear pair with mesh stiffness at the contact radii (paper eq. 14).

    ``x = r_i theta_i - r_j theta_j`` when the pair does not reverse the sense of rotation (the
    paper ignores the reversal, so does the default), ``r_i theta_i + r_j theta_j`` when it does.
    Contributes ``[[r_i^2 k, -r_i r_j k], [-r_i r_j k, r_j^2 k]]`` to K.
    """
    if radius_i_m <= 0.0 or radius_j_m <= 0.0:
        raise ModelError(f"gear mesh {i}-{j}: contact radii must be positive")
    a_j = radius_j_m if reverses else -radius_j_m
    return LinearContact((i, j), (radius_i_m, a_j), stiffness_n_per_m, damping_ns_per_m)


def grounded_contact(
    i: int,
    radius_m: float,
    stiffness_n_per_m: float,
    *,
    sign: float = 1.0,
    damping_ns_per_m: float = 0.0,
) -> LinearContact:
    """Contact of one coordinate against ground (a pawl in its notch): ``x = sign r theta_i``."""
    if radius_m <= 0.0 or sign not in (1.0, -1.0):
        raise ModelError(f"grounded contact on {i}: radius must be positive, sign +-1")
    return LinearContact((i, None), (sign * radius_m, 0.0), stiffness_n_per_m, damping_ns_per_m)


@dataclass(frozen=True)
class ClearanceElement:
    """A contact with a dead zone of width ``lash_m`` (paper eq. 11-12).

    The wrapped contact's stiffness is not added to K; the element becomes a
    :class:`twin.model.system.Clearance`. Side +1 of the clearance is the flank in contact for
    ``x > lash/2``; models choose the sign of the coefficients to fix which physical flank that is.
    """

    name: str
    contact: LinearContact
    lash_m: float
    counts_impacts: bool = True

    def stamp(self, asm: Assembler) -> None:
        if not (np.isfinite(self.lash_m) and self.lash_m >= 0.0):
            raise ModelError(f"clearance {self.name!r}: lash must be >= 0, got {self.lash_m!r} m")
        terms = self.contact.terms()
        if not 1 <= len(terms) <= 2:
            raise ModelError(
                f"clearance {self.name!r}: needs one or two coordinates, got {len(terms)}"
            )
        (i, a_i), (j, a_j) = terms[0], (terms[1] if len(terms) == 2 else (None, 0.0))
        asm.add_clearance(
            Clearance(
                name=self.name,
                dofs=(i, j),
                coefficients_m=(a_i, a_j),
                stiffness_n_per_m=self.contact.stiffness_n_per_m,
                lash_m=self.lash_m,
                contact_damping_ns_per_m=self.contact.damping_ns_per_m,
                counts_impacts=self.counts_impacts,
            )
        )


@dataclass(frozen=True)
class FrictionElement:
    """Coulomb friction with stiction on ``theta_i - theta_j`` (``j=None``: to ground), N m.

    Contributes nothing to the linear matrices; becomes a :class:`twin.model.system.Friction`.
    Zero torque (friction off) adds no element at all, so the model is the viscous one.
    """

    name: str
    i: int
    j: int | None
    torque_nm: float
    stiction_torque_nm: float

    def stamp(self, asm: Assembler) -> None:
        if not (np.isfinite(self.stiction_torque_nm)
                and 0.0 <= self.torque_nm <= self.stiction_torque_nm):
            raise ModelError(
                f"friction {self.name!r}: need 0 <= torque ({self.torque_nm!r} N m) <= "
                f"stiction ({self.stiction_torque_nm!r} N m), finite"
            )
        if self.stiction_torque_nm == 0.0:
            return
        asm.add_friction(Friction(self.name, (self.i, self.j), self.torque_nm,
                                  self.stiction_torque_nm))


@dataclass
class Assembler:
    """Accumulates elements into I, C, K by coordinate number and builds a System."""

    dof_names: tuple[str, ...]
    inertia: FloatArray = field(init=False)
    damping: FloatArray = field(init=False)
    stiffness: FloatArray = field(init=False)
    clearances: list[Clearance] = field(default_factory=list, init=False)
    frictions: list[Friction] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        n = len(self.dof_names)
        if len(set(self.dof_names)) != n:
            raise ModelError(f"duplicate coordinate names in {self.dof_names}")
        self.inertia = np.zeros((n, n))
        self.damping = np.zeros((n, n))
        self.stiffness = np.zeros((n, n))

    @property
    def n_dof(self) -> int:
        return len(self.dof_names)

    def dof_label(self, dof: int) -> str:
        if 0 <= dof < self.n_dof:
            return f"{dof} ({self.dof_names[dof]})"
        return str(dof)

    def _check(self, dof: int) -> None:
        if not 0 <= dof < self.n_dof:
            raise ModelError(f"coordinate {dof} out of range 0..{self.n_dof - 1}")

    def add_inertia(self, dof: int, inertia_kgm2: float) -> None:
        self._check(dof)
        self.inertia[dof, dof] += inertia_kgm2

    def add_quadratic(self, matrix: str, terms: Iterable[tuple[int, float]], value: float) -> None:
        """Add ``value * g g^T`` with ``g`` given as (dof, coefficient) terms to C or K."""
        target = {"C": self.damping, "K": self.stiffness}[matrix]
        terms = list(terms)
        for d, _ in terms:
            self._check(d)
        for d1, a1 in terms:
            for d2, a2 in terms:
                target[d1, d2] += value * a1 * a2

    def add_clearance(self, clearance: Clearance) -> None:
        for d in clearance.dofs:
            if d is not None:
                self._check(d)
        if any(c.name == clearance.name for c in self.clearances):
            raise ModelError(f"duplicate clearance name {clearance.name!r}")
        self.clearances.append(clearance)

    def add_friction(self, friction: Friction) -> None:
        for d in friction.dofs:
            if d is not None:
                self._check(d)
        if friction.dofs[0] == friction.dofs[1]:
            raise ModelError(f"friction {friction.name!r}: both ends on one coordinate")
        if any(f.name == friction.name for f in self.frictions):
            raise ModelError(f"duplicate friction name {friction.name!r}")
        self.frictions.append(friction)

    def add(self, *elements: Element) -> Assembler:
        for e in elements:
            e.stamp(self)
        return self

    def build(
        self,
        name: str,
        channels: Iterable[Channel] = (),
        *,
        params_path: str = "",
        mode_groups: Mapping[str, tuple[int, ...]] | None = None,
        mode_pairs: Mapping[str, tuple[str, str]] | None = None,
        load: RigLoad | None = None,
        vehicle: Vehicle | None = None,
        gear: int | None = None,
    ) -> System:
        """The assembled system; every coordinate must carry inertia (I positive definite)."""
        diag = np.diag(self.inertia)
        bare = [self.dof_names[k] for k in range(self.n_dof) if not diag[k] > 0.0]
        if bare:
            raise ModelError(f"{name}: coordinates without inertia: {', '.join(bare)}")
        return System(
            name=name,
            dof_names=self.dof_names,
            inertia_kgm2=self.inertia.copy(),
            damping_nms_per_rad=self.damping.copy(),
            stiffness_nm_per_rad=self.stiffness.copy(),
            clearances=tuple(self.clearances),
            channels=tuple(channels),
            frictions=tuple(self.frictions),
            params_path=params_path,
            mode_groups=None if mode_groups is None else dict(mode_groups),
            mode_pairs=dict(mode_pairs or {}),
            load=load,
            vehicle=vehicle,
            gear=gear,
        )
