"""Modal analysis of a :class:`twin.model.system.System` in a given contact state.

In a fixed contact state the system is linear: closed clearances add ``k g g^T`` to K (and their
contact damping to C), open ones add nothing. Natural frequencies and mode shapes come from the
undamped problem ``K phi = omega^2 I phi`` (as in the paper's table 2); damping ratios come from the
damped state-space eigenproblem, each complex eigenvalue pair matched to the undamped mode its
displacement vector resembles most (modal assurance criterion, optimal assignment), so heavily
non-proportional damping (inertial damping to ground) is handled honestly.

Modes are named from where their kinetic energy sits, never by position in the list:
``System.mode_groups`` maps a mode name to coordinates (default: one group per coordinate);
a group holding at least 60 % of the kinetic energy names the mode. Otherwise a pair from
``System.mode_pairs`` (e.g. ``"axles": ("axle left", "axle right")``) holding 70 % names it
``"axles in phase"`` / ``"axles anti-phase"``; failing that the largest group does. Repeated names
get roman numerals (``propshaft I``, ``propshaft II``) in frequency order; 0 Hz modes are
``rigid body``. A rigid-body mode has no damping ratio; it is reported as 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from twin.errors import ModelError
from twin.model.system import FloatArray, System

# Eigenvalues omega^2 below this fraction of the largest count as rigid-body modes (0 Hz).
_RIGID_RTOL = 1e-10


@dataclass(frozen=True)
class Mode:
    """One mode: undamped natural frequency, damping ratio, normalised undamped shape.

    ``damping_ratio`` and ``damped_frequency_hz`` come from the matched state-space eigenvalue
    ``lambda``: ``-Re(lambda) / |lambda|`` and ``Im(lambda) / 2 pi``. A rigid-body mode reports 0
    for both; an elastic mode left without an oscillatory eigenvalue (overdamped) reports a
    damping ratio of 1 and a damped frequency of 0.
    """

    name: str
    frequency_hz: float
    damping_ratio: float
    damped_frequency_hz: float
    shape: tuple[float, ...]
    rigid: bool


@dataclass(frozen=True)
class ModalResult:
    """Modes of one system in one contact state, sorted by frequency (rigid-body modes first)."""

    system_name: str
    dof_names: tuple[str, ...]
    clearance_names: tuple[str, ...]
    contact_state: tuple[int, ...]
    modes: tuple[Mode, ...]

    @property
    def frequencies_hz(self) -> FloatArray:
        """Shape (n_modes,)."""
        return np.array([m.frequency_hz for m in self.modes])

    @property
    def damping_ratios(self) -> FloatArray:
        """Shape (n_modes,)."""
        return np.array([m.damping_ratio for m in self.modes])

    @property
    def shapes(self) -> FloatArray:
        """Normalised shapes as columns, shape (n_dof, n_modes)."""
        return np.array([m.shape for m in self.modes]).T

    def mode(self, name: str) -> Mode:
        for m in self.modes:
            if m.name == name:
                return m
        known = ", ".join(m.name for m in self.modes)
        raise ModelError(f"{self.system_name}: no mode named {name!r} (modes: {known})")


def default_state(system: System) -> tuple[int, ...]:
    """Every clearance closed on side +1 (the loaded flank)."""
    return tuple(1 for _ in system.clearances)


def _check_state(system: System, state: Sequence[int]) -> tuple[int, ...]:
    st = tuple(int(s) for s in state)
    if len(st) != len(system.clearances) or any(s not in (-1, 0, 1) for s in st):
        names = ", ".join(c.name for c in system.clearances)
        raise ModelError(
            f"{system.name}: contact state {tuple(state)} must give -1, 0 or +1 for each "
            f"clearance ({names})"
        )
    return st


def contact_damping(system: System, state: Sequence[int]) -> FloatArray:
    """Damping matrix of a contact state: C plus c_contact g g^T for every closed clearance."""
    c = np.array(system.damping_nms_per_rad, dtype=float, copy=True)
    for cl, s in zip(system.clearances, state, strict=True):
        if s != 0 and cl.contact_damping_ns_per_m > 0.0:
            g = cl.gap_vector(system.n_dof)
            c += cl.contact_damping_ns_per_m * np.outer(g, g)
    return c


def undamped_modes(
    inertia: FloatArray, stiffness: FloatArray
) -> tuple[FloatArray, FloatArray, int]:
    """Undamped eigen-solution.

    Returns
    -------
    omega2 : shape (n,), ascending, rigid-body entries set to exactly 0.
    phi : mass-normalised shapes as columns, shape (n, n).
    n_rigid : number of rigid-body modes.
    """
    w2, phi = scipy.linalg.eigh(stiffness, inertia)
    scale = max(float(np.max(np.abs(w2))), 1.0)
    rigid = w2 < _RIGID_RTOL * scale
    w2 = np.where(rigid, 0.0, w2)
    return w2, phi, int(rigid.sum())


def _damping_of_modes(
    inertia: FloatArray,
    damping: FloatArray,
    stiffness: FloatArray,
    phi: FloatArray,
    elastic: list[int],
) -> dict[int, tuple[float, float]]:
    """Damping ratio and damped frequency (rad/s) for each elastic undamped mode index."""
    n = inertia.shape[0]
    minv = np.linalg.inv(inertia)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ stiffness, -minv @ damping]])
    lam, vec = scipy.linalg.eig(a)
    tol = 1e-9 * max(float(np.max(np.abs(lam))), 1.0)
    osc = [k for k in range(2 * n) if lam[k].imag > tol]
    out: dict[int, tuple[float, float]] = {m: (1.0, 0.0) for m in elastic}  # overdamped default
    if not osc or not elastic:
        return out
    mac = np.zeros((len(elastic), len(osc)))
    for r, m in enumerate(elastic):
        p = phi[:, m]
        for c, k in enumerate(osc):
            u = vec[:n, k]
            num = abs(p @ inertia @ u) ** 2
            den = float(p @ inertia @ p) * float(np.real(np.conj(u) @ inertia @ u))
            mac[r, c] = num / den if den > 0 else 0.0
    rows, cols = _best_assignment(mac)
    for r, c in zip(rows, cols, strict=True):
        lk = lam[osc[c]]
        wn = abs(lk)
        out[elastic[r]] = (float(-lk.real / wn), float(lk.imag))
    return out


def _best_assignment(score: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Rows and columns of the one-to-one pairing with the largest total score (each row one
    column). When every row's best column is strictly its best and no two rows share it, that
    is the unique optimum (any other pairing drops some row below its maximum), so the common
    case needs no solver; otherwise scipy's assignment solver decides."""
    if score.shape[0] <= score.shape[1] and score.shape[1] >= 2:
        top2 = np.sort(score, axis=1)[:, -2:]
        best = np.argmax(score, axis=1)
        if np.all(top2[:, 1] > top2[:, 0]) and np.unique(best).size == best.size:
            return np.arange(score.shape[0], dtype=np.intp), best.astype(np.intp)
    # lazy: scipy.optimize costs ~0.4 s to import; a replay's modes are paired above
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(-score)
    return np.asarray(rows, dtype=np.intp), np.asarray(cols, dtype=np.intp)


def _roman(k: int) -> str:
    return ["I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "X"][k] if k < 10 else str(k)


# A single group must hold this share of a mode's kinetic energy to name the mode alone; a pair
# of groups (System.mode_pairs) that together hold _PAIR_SHARE names it as in phase / anti-phase.
_SINGLE_SHARE = 0.6
_PAIR_SHARE = 0.7


def _groups(system: System) -> dict[str, tuple[int, ...]]:
    if system.mode_groups is not None:
        return {str(k): tuple(int(i) for i in v) for k, v in system.mode_groups.items()}
    return {name: (k,) for k, name in enumerate(system.dof_names)}


def _pairs(system: System) -> dict[str, tuple[str, str]]:
    return {str(k): (str(v[0]), str(v[1])) for k, v in system.mode_pairs.items()}


def _name_one(
    shape: FloatArray,
    energy: FloatArray,
    groups: dict[str, tuple[int, ...]],
    pairs: dict[str, tuple[str, str]],
) -> str:
    share = {
        g: float(sum(energy[i] for i in dofs)) / float(energy.sum()) for g, dofs in groups.items()
    }
    best = max(share, key=lambda g: share[g])
    if share[best] >= _SINGLE_SHARE:
        return best
    for pair, (a, b) in pairs.items():
        if a in share and b in share and share[a] + share[b] >= _PAIR_SHARE:
            ia = max(groups[a], key=lambda i: abs(shape[i]))
            ib = max(groups[b], key=lambda i: abs(shape[i]))
            return f"{pair} {'in phase' if shape[ia] * shape[ib] > 0 else 'anti-phase'}"
    return best


def _names(system: System, inertia: FloatArray, phi: FloatArray, w2: FloatArray) -> list[str]:
    groups, pairs = _groups(system), _pairs(system)
    diag = np.diag(inertia)
    raw: list[str] = []
    for m in range(phi.shape[1]):
        if w2[m] == 0.0:
            raw.append("rigid body")
        else:  # kinetic energy distribution (I is lumped, diagonal)
            raw.append(_name_one(phi[:, m], diag * phi[:, m] ** 2, groups, pairs))
    counts = {n: raw.count(n) for n in raw}
    seen: dict[str, int] = {}
    out = []
    for n in raw:
        if counts[n] > 1:
            out.append(f"{n} {_roman(seen.get(n, 0))}")
            seen[n] = seen.get(n, 0) + 1
        else:
            out.append(n)
    return out


def normalise_shape(v: FloatArray) -> FloatArray:
    """Scale so the entry of largest magnitude is +1 (the paper's table 2), shape (n,)."""
    k = int(np.argmax(np.abs(v)))
    return np.asarray(v / v[k], dtype=float)


def modal_analysis(system: System, state: Sequence[int] | None = None) -> ModalResult:
    """Frequencies, damping ratios and normalised shapes of ``system`` in one contact state.

    Parameters
    ----------
    system : the assembled model.
    state : one entry per clearance: +1 / -1 closed on that flank, 0 open. Default all +1.
    """
    st = default_state(system) if state is None else _check_state(system, state)
    inertia = np.asarray(system.inertia_kgm2, dtype=float)
    k = system.contact_stiffness(st)
    c = contact_damping(system, st)
    w2, phi, _ = undamped_modes(inertia, k)
    elastic = [m for m in range(len(w2)) if w2[m] > 0.0]
    zeta = _damping_of_modes(inertia, c, k, phi, elastic)
    names = _names(system, inertia, phi, w2)
    modes = []
    for m in range(len(w2)):
        z, wd = zeta.get(m, (0.0, 0.0))
        if abs(z) < 1e-12:
            z = 0.0  # an undamped model: round-off, not a (negative) damping ratio
        modes.append(
            Mode(
                name=names[m],
                frequency_hz=float(np.sqrt(w2[m]) / (2 * np.pi)),
                damping_ratio=z,
                damped_frequency_hz=wd / (2 * np.pi),
                shape=tuple(float(x) for x in normalise_shape(phi[:, m])),
                rigid=bool(w2[m] == 0.0),
            )
        )
    return ModalResult(
        system_name=system.name,
        dof_names=system.dof_names,
        clearance_names=tuple(cl.name for cl in system.clearances),
        contact_state=st,
        modes=tuple(modes),
    )
