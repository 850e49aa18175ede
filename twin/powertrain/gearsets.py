"""Matrix elements of the automatic-transmission gear sets (paper section 4.1-4.3).

Three elements, each with a ``stamp`` method for :class:`twin.model.elements.Assembler` and a
``local_matrices()`` giving its own inertia and stiffness matrices:

* :class:`RavigneauxSet`, the two-stage planetary set with ``n_planets`` planet branches, local
  coordinates (forward sun, short pinion, long pinion, rear sun, carrier, ring) (eq. 8).
* :class:`FinalDriveDifferential`, the hypoid pair with a bevel differential, local coordinates
  (pinion, ring + case, spider a, left side gear, spider b, right side gear) (eq. 9).
* :class:`FlywheelShaft`, the two tyres driving the rig's locomotive wheels, which sit on one shaft
  (eq. 10).

Stiffness comes from the mesh displacements, never from the printed matrices (the OCR'd eq. 8b, 9b
and 10c carry typos): every mesh ``m`` has a displacement ``x_m = g_m @ theta`` at the pitch point
(metres, the eq. 7 kinematics), and contributes ``n_branches k_m g_m g_m^T``. K is therefore
symmetric positive semi-definite by construction, and its null space is exactly the set of rigid
(mesh-compatible) motions.

Planetary kinematics (absolute rotations, carrier arm of the short pinion ``r_fs + r_sp``, of the
long pinion ``r_rs + r_lp``; the long pinion spans rear sun to ring, so ``r_r = r_rs + 2 r_lp``)::

    x_fs/sp = r_fs th_fs + r_sp th_sp - (r_fs + r_sp) th_cr          (eq. 7a)
    x_sp/lp = (r_sp + r_lp) th_cr - r_sp th_sp - r_lp th_lp           (eq. 7b)
    x_lp/rs = r_lp th_lp + r_rs th_rs - (r_lp + r_rs) th_cr           (eq. 7c)
    x_lp/r  = r_lp th_lp + (r_lp + r_rs) th_cr - r_r th_r             (eq. 7d)

Six coordinates, four independent meshes: two zero eigenvalues free, one with any coordinate held.

Differential (side-gear pitch radius ``r_s`` is also the distance of the spider/side mesh point
from the axle axis, so the case moves that point by ``r_s th_ring``)::

    x_p/r  = r_p th_p - r_ring th_ring
    x_a/L  = r_s th_ring - r_sp th_a - r_s th_L      x_a/R = r_s th_ring + r_sp th_a - r_s th_R
    x_b/L  = r_s th_ring + r_sp th_b - r_s th_L      x_b/R = r_s th_ring - r_sp th_b - r_s th_R

The two spiders close a loop, so the five meshes have rank four: two zero eigenvalues (rotation
and differential action, th_L = -th_R); grounding the spiders leaves the one rigid rotation with
both side gears turning with the case.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.errors import ModelError
from twin.model.elements import Assembler
from twin.model.system import FloatArray

RAVIGNEAUX_COORDINATES = (
    "forward_sun",
    "short_pinion",
    "long_pinion",
    "rear_sun",
    "carrier",
    "ring_gear",
)
RAVIGNEAUX_MESHES = ("sun_short_pinion", "short_long_pinion", "long_pinion_rear_sun",
                     "long_pinion_ring")  # fmt: skip
DIFFERENTIAL_COORDINATES = (
    "fd_pinion",
    "fd_ring",
    "spider_a",
    "side_gear_left",
    "spider_b",
    "side_gear_right",
)
DIFFERENTIAL_MESHES = ("hypoid", "spider_a_left", "spider_a_right", "spider_b_left",
                       "spider_b_right")  # fmt: skip


def _positive(label: str, values: dict[str, float]) -> None:
    for key, v in values.items():
        if not (np.isfinite(v) and v > 0.0):
            raise ModelError(f"{label}: {key} must be positive and finite, got {v!r}")


def _gram(k: FloatArray, g: FloatArray) -> FloatArray:
    """``sum_m k_m g_m g_m^T``, exactly symmetric, shape (n, n) from g of shape (n_mesh, n)."""
    out = np.einsum("m,mi,mj->ij", k, g, g)
    return np.asarray(0.5 * (out + out.T), dtype=float)


def _stamp_local(
    asm: Assembler,
    label: str,
    dofs: tuple[int, ...],
    inertia_kgm2: FloatArray,
    mesh_vectors_m: FloatArray,
    stiffness_n_per_m: FloatArray,
) -> None:
    """Add diagonal inertia and ``sum k_m g_m g_m^T`` at the global coordinates ``dofs``."""
    if len(set(dofs)) != len(dofs):
        raise ModelError(f"{label}: coordinates {dofs} are not distinct")
    for d, j in zip(dofs, inertia_kgm2, strict=True):
        asm.add_inertia(d, float(j))
    for g, k in zip(mesh_vectors_m, stiffness_n_per_m, strict=True):
        terms = [(d, float(a)) for d, a in zip(dofs, g, strict=True) if a != 0.0]
        asm.add_quadratic("K", terms, float(k))


@dataclass(frozen=True)
class RavigneauxSet:
    """Two-stage Ravigneaux planetary set with ``n_planets`` (short, long) pinion branches.

    Inertias are per part; each pinion inertia is one pinion's (the element lumps ``n_planets``
    of them on one coordinate, eq. 8a). Mesh stiffnesses are per branch at the pitch point, N/m,
    in the order of :data:`RAVIGNEAUX_MESHES`.
    """

    dofs: tuple[int, int, int, int, int, int]
    forward_sun_radius_m: float
    short_pinion_radius_m: float
    long_pinion_radius_m: float
    rear_sun_radius_m: float
    ring_radius_m: float
    inertia_forward_sun_kgm2: float
    inertia_short_pinion_kgm2: float
    inertia_long_pinion_kgm2: float
    inertia_rear_sun_kgm2: float
    inertia_carrier_kgm2: float
    inertia_ring_kgm2: float
    mesh_stiffness_n_per_m: tuple[float, float, float, float]
    n_planets: int = 3

    def _check(self) -> None:
        label = "Ravigneaux set"
        _positive(label, {
            "forward_sun_radius_m": self.forward_sun_radius_m,
            "short_pinion_radius_m": self.short_pinion_radius_m,
            "long_pinion_radius_m": self.long_pinion_radius_m,
            "rear_sun_radius_m": self.rear_sun_radius_m,
            "ring_radius_m": self.ring_radius_m,
            **{f"mesh_stiffness_n_per_m[{m}]": k
               for m, k in zip(RAVIGNEAUX_MESHES, self.mesh_stiffness_n_per_m, strict=True)},
        })  # fmt: skip
        spanned = self.rear_sun_radius_m + 2.0 * self.long_pinion_radius_m
        if abs(spanned - self.ring_radius_m) > 1e-3 * self.ring_radius_m:
            raise ModelError(
                f"{label}: ring_radius_m = {self.ring_radius_m!r} must equal rear sun + 2 long "
                f"pinion radii = {spanned!r} (the long pinion meshes both)"
            )
        if self.n_planets < 1:
            raise ModelError(f"{label}: n_planets must be >= 1, got {self.n_planets!r}")

    def mesh_vectors(self) -> FloatArray:
        """Mesh displacement rows ``g_m`` (eq. 7), shape (4, 6), metres per radian."""
        fs, sp = self.forward_sun_radius_m, self.short_pinion_radius_m
        lp, rs, r = self.long_pinion_radius_m, self.rear_sun_radius_m, self.ring_radius_m
        return np.array([
            [fs, sp, 0.0, 0.0, -(fs + sp), 0.0],
            [0.0, -sp, -lp, 0.0, sp + lp, 0.0],
            [0.0, 0.0, lp, rs, -(lp + rs), 0.0],
            [0.0, 0.0, lp, 0.0, lp + rs, -r],
        ])  # fmt: skip

    def local_matrices(self) -> tuple[FloatArray, FloatArray]:
        """Inertia and stiffness in the local coordinates, each shape (6, 6)."""
        self._check()
        n = float(self.n_planets)
        inertia = np.diag([
            self.inertia_forward_sun_kgm2, n * self.inertia_short_pinion_kgm2,
            n * self.inertia_long_pinion_kgm2, self.inertia_rear_sun_kgm2,
            self.inertia_carrier_kgm2, self.inertia_ring_kgm2,
        ])  # fmt: skip
        g = self.mesh_vectors()
        k = n * np.asarray(self.mesh_stiffness_n_per_m, dtype=float)
        return inertia, _gram(k, g)

    def stamp(self, asm: Assembler) -> None:
        inertia, _ = self.local_matrices()
        if not np.all(np.diag(inertia) > 0.0):
            raise ModelError("Ravigneaux set: every inertia must be positive")
        k = self.n_planets * np.asarray(self.mesh_stiffness_n_per_m, dtype=float)
        _stamp_local(asm, "Ravigneaux set", self.dofs, np.diag(inertia), self.mesh_vectors(), k)


@dataclass(frozen=True)
class FinalDriveDifferential:
    """Hypoid final drive with a two-spider bevel differential (eq. 9).

    ``inertia_ring_kgm2`` includes the differential case; spider and side-gear inertias are per
    part about their own axes. Mesh stiffnesses (N/m at the pitch point): the hypoid pair and each
    of the four spider/side-gear meshes.
    """

    dofs: tuple[int, int, int, int, int, int]
    pinion_radius_m: float
    ring_radius_m: float
    spider_radius_m: float
    side_gear_radius_m: float
    inertia_pinion_kgm2: float
    inertia_ring_kgm2: float
    inertia_spider_kgm2: float
    inertia_side_gear_kgm2: float
    hypoid_mesh_n_per_m: float
    spider_mesh_n_per_m: float

    def mesh_vectors(self) -> FloatArray:
        """Mesh displacement rows in the order of :data:`DIFFERENTIAL_MESHES`, shape (5, 6)."""
        rp, rr = self.pinion_radius_m, self.ring_radius_m
        sp, s = self.spider_radius_m, self.side_gear_radius_m
        return np.array([
            [rp, -rr, 0.0, 0.0, 0.0, 0.0],
            [0.0, s, -sp, -s, 0.0, 0.0],
            [0.0, s, sp, 0.0, 0.0, -s],
            [0.0, s, 0.0, -s, sp, 0.0],
            [0.0, s, 0.0, 0.0, -sp, -s],
        ])  # fmt: skip

    def _stiffness_per_mesh(self) -> FloatArray:
        return np.array([self.hypoid_mesh_n_per_m] + 4 * [self.spider_mesh_n_per_m])

    def local_matrices(self) -> tuple[FloatArray, FloatArray]:
        """Inertia and stiffness in the local coordinates, each shape (6, 6)."""
        _positive("final drive", {
            "pinion_radius_m": self.pinion_radius_m, "ring_radius_m": self.ring_radius_m,
            "spider_radius_m": self.spider_radius_m,
            "side_gear_radius_m": self.side_gear_radius_m,
            "hypoid_mesh_n_per_m": self.hypoid_mesh_n_per_m,
            "spider_mesh_n_per_m": self.spider_mesh_n_per_m,
        })  # fmt: skip
        inertia = np.diag([
            self.inertia_pinion_kgm2, self.inertia_ring_kgm2, self.inertia_spider_kgm2,
            self.inertia_side_gear_kgm2, self.inertia_spider_kgm2, self.inertia_side_gear_kgm2,
        ])  # fmt: skip
        return inertia, _gram(self._stiffness_per_mesh(), self.mesh_vectors())

    def stamp(self, asm: Assembler) -> None:
        inertia, _ = self.local_matrices()
        if not np.all(np.diag(inertia) > 0.0):
            raise ModelError("final drive: every inertia must be positive")
        _stamp_local(asm, "final drive", self.dofs, np.diag(inertia), self.mesh_vectors(),
                     self._stiffness_per_mesh())  # fmt: skip


@dataclass(frozen=True)
class FlywheelShaft:
    """The rig's two locomotive wheels on one shaft, driven by the tyres (eq. 10).

    Each tyre (coordinates ``i``, ``j``) rolls on a flywheel of radius ``r_fly`` without slip, so
    the flywheel turns ``n_eff = r_tire / r_fly`` times the tyre angle; the flywheel inertias
    reflect as ``n_eff^2 J`` and the shaft of stiffness ``k`` (N m/rad, between the flywheels)
    as ``n_eff^2 k [[1, -1], [-1, 1]]``. (The printed eq. 10c has ``-n_eff k`` off the diagonal,
    which would resist a rigid roll of the vehicle; the energy ``k (n th_i - n th_j)^2 / 2``
    gives the ``n_eff^2`` shown here.)
    """

    i: int
    j: int
    tyre_radius_m: float
    flywheel_radius_m: float
    inertia_flywheel_i_kgm2: float
    inertia_flywheel_j_kgm2: float
    stiffness_nm_per_rad: float

    @property
    def n_eff(self) -> float:
        return self.tyre_radius_m / self.flywheel_radius_m

    def local_matrices(self) -> tuple[FloatArray, FloatArray]:
        """Reflected inertia and stiffness on (tyre i, tyre j), each shape (2, 2)."""
        _positive("flywheel shaft", {
            "tyre_radius_m": self.tyre_radius_m, "flywheel_radius_m": self.flywheel_radius_m,
            "inertia_flywheel_i_kgm2": self.inertia_flywheel_i_kgm2,
            "inertia_flywheel_j_kgm2": self.inertia_flywheel_j_kgm2,
            "stiffness_nm_per_rad": self.stiffness_nm_per_rad,
        })  # fmt: skip
        n2 = self.n_eff**2
        inertia = n2 * np.diag([self.inertia_flywheel_i_kgm2, self.inertia_flywheel_j_kgm2])
        k = n2 * self.stiffness_nm_per_rad * np.array([[1.0, -1.0], [-1.0, 1.0]])
        return inertia, k

    def stamp(self, asm: Assembler) -> None:
        inertia, _ = self.local_matrices()
        if self.i == self.j:
            raise ModelError(f"flywheel shaft: both ends on coordinate {self.i}")
        asm.add_inertia(self.i, float(inertia[0, 0]))
        asm.add_inertia(self.j, float(inertia[1, 1]))
        n = self.n_eff
        asm.add_quadratic("K", [(self.i, n), (self.j, -n)], self.stiffness_nm_per_rad)
