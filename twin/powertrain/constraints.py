"""Clutch, brake and lock constraints applied to an assembled system by a transformation.

A constraint state joins groups of coordinates (an engaged clutch makes two shafts one) and
grounds others (a brake band or one-way clutch holds a member). Both are linear and exact:
``theta = T q`` with ``T`` of shape (n_full, n_reduced), one column per surviving coordinate
(a column of ones over a joined group, no column for a grounded coordinate). The reduced
matrices are ``T^T I T``, ``T^T C T``, ``T^T K T``; because every row of ``T`` has at most one
entry, a lumped (diagonal) inertia stays diagonal.

Clearances and channels are rewritten through ``T`` (``g_reduced = g T``); a clearance whose
two coordinates end up joined or grounded has no gap left and is refused.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from twin.errors import ModelError
from twin.model.system import Channel, Clearance, FloatArray, Reduction, System


@dataclass(frozen=True)
class ConstraintState:
    """Coordinates joined (groups of names) and grounded (names), e.g. one gear of table 1."""

    name: str
    joined: tuple[tuple[str, ...], ...] = ()
    grounded: tuple[str, ...] = ()


def constraint_transform(
    dof_names: Sequence[str],
    joined: Sequence[Sequence[str]] = (),
    grounded: Sequence[str] = (),
) -> tuple[FloatArray, tuple[str, ...]]:
    """Transformation ``theta_full = T q`` and the names of the reduced coordinates.

    A joined group becomes one coordinate named ``a+b`` at the position of its first member;
    grounded coordinates disappear.

    Returns
    -------
    T : shape (n_full, n_reduced).
    names : the reduced coordinate names, length n_reduced.
    """
    names = list(dof_names)
    index = {n: k for k, n in enumerate(names)}
    owner: dict[int, int] = {}  # full index -> group id
    groups: list[list[int]] = []
    for group in joined:
        if len(group) < 2:
            raise ModelError(f"constraint: a joined group needs two coordinates, got {group!r}")
        members = []
        for n in group:
            if n not in index:
                raise ModelError(f"constraint: no coordinate named {n!r} to join")
            members.append(index[n])
        # groups sharing a member merge (2+4 and 2+3 -> 2+3+4)
        hit = sorted({owner[m] for m in members if m in owner})
        merged = sorted(set(members).union(*(groups[h] for h in hit)))
        for h in reversed(hit):
            groups[h] = []
        groups.append(merged)
        for m in merged:
            owner[m] = len(groups) - 1
    held = set()
    for n in grounded:
        if n not in index:
            raise ModelError(f"constraint: no coordinate named {n!r} to ground")
        held.add(index[n])
    columns: list[list[int]] = []
    done: set[int] = set()
    for k in range(len(names)):
        if k in done:
            continue
        members = groups[owner[k]] if k in owner else [k]
        done.update(members)
        if held.intersection(members):
            continue  # grounding one member of a joined group grounds the group
        columns.append(members)
    t = np.zeros((len(names), len(columns)))
    for c, members in enumerate(columns):
        t[members, c] = 1.0
    reduced = tuple("+".join(names[m] for m in members) for members in columns)
    return t, reduced


def _reduce_clearance(c: Clearance, t: FloatArray, n_full: int) -> Clearance:
    g = c.gap_vector(n_full) @ t
    nz = [int(k) for k in np.flatnonzero(np.abs(g) > 0.0)]
    if not 1 <= len(nz) <= 2:
        raise ModelError(
            f"constraint: clearance {c.name!r} has {len(nz)} free coordinates left "
            "(needs one or two)"
        )
    j = nz[1] if len(nz) == 2 else None
    return Clearance(
        name=c.name,
        dofs=(nz[0], j),
        coefficients_m=(float(g[nz[0]]), float(g[j]) if j is not None else 0.0),
        stiffness_n_per_m=c.stiffness_n_per_m,
        lash_m=c.lash_m,
        contact_damping_ns_per_m=c.contact_damping_ns_per_m,
    )


def _reduce_channel(ch: Channel, t: FloatArray) -> Channel:
    row = np.zeros(t.shape[0])
    for d, a in zip(ch.dofs, ch.coefficients, strict=True):
        row[d] += a
    g = row @ t
    nz = tuple(int(k) for k in np.flatnonzero(np.abs(g) > 0.0))
    return Channel(ch.name, nz, tuple(float(g[k]) for k in nz), ch.unit)


def _reduce_groups(
    groups: Mapping[str, tuple[int, ...]] | None, t: FloatArray
) -> dict[str, tuple[int, ...]] | None:
    if groups is None:
        return None
    out: dict[str, tuple[int, ...]] = {}
    for name, dofs in groups.items():
        cols = sorted({int(c) for d in dofs for c in np.flatnonzero(t[int(d)])})
        taken = {c for v in out.values() for c in v}
        cols = [c for c in cols if c not in taken]  # a joined coordinate names one group
        if cols:
            out[str(name)] = tuple(cols)
    return out


def apply_constraints(system: System, state: ConstraintState, *, name: str | None = None) -> System:
    """The constrained system ``T^T (I, C, K) T``, clearances, channels and mode groups rewritten.

    ``reduction`` holds ``T`` (shape (n_full, n_reduced)), the unconstrained names and the
    state's name; :func:`expand` maps reduced coordinates back.
    """
    t, names = constraint_transform(system.dof_names, state.joined, state.grounded)
    if not names:
        raise ModelError(f"{system.name}: constraint state {state.name!r} grounds everything")
    n = system.n_dof
    groups = _reduce_groups(system.mode_groups, t)
    return dataclasses.replace(
        system,
        name=name or f"{system.name} [{state.name}]",
        dof_names=names,
        inertia_kgm2=t.T @ system.inertia_kgm2 @ t,
        damping_nms_per_rad=t.T @ system.damping_nms_per_rad @ t,
        stiffness_nm_per_rad=t.T @ system.stiffness_nm_per_rad @ t,
        clearances=tuple(_reduce_clearance(c, t, n) for c in system.clearances),
        channels=tuple(_reduce_channel(ch, t) for ch in system.channels),
        mode_groups=system.mode_groups if groups is None else groups,
        reduction=Reduction(t, system.dof_names, state.name),
    )


def expand(system: System, q: FloatArray) -> FloatArray:
    """Full coordinates from reduced ones: ``theta = T q``.

    Parameters
    ----------
    q : shape (n_reduced,) or (n_reduced, n)

    Returns
    -------
    array, shape (n_full,) or (n_full, n); an unconstrained system returns ``q`` unchanged.
    """
    if system.reduction is None:
        return np.asarray(q, dtype=float)
    return np.asarray(system.reduction.transform @ np.asarray(q, dtype=float), dtype=float)


def rigid_body_modes(system: System, rtol: float = 1e-9) -> FloatArray:
    """Basis of the rigid-body motions (null space of K), shape (n_dof, n_rigid).

    Columns are I-orthonormal. ``rtol`` is relative to the largest eigenvalue of ``K v = w^2 I v``.
    """
    import scipy.linalg  # local: keeps import of this module light

    w2, phi = scipy.linalg.eigh(system.stiffness_nm_per_rad, system.inertia_kgm2)
    scale = max(float(np.max(np.abs(w2))), 1.0)
    return np.asarray(phi[:, w2 < rtol * scale], dtype=float)


def rigid_body_ratio(system: System, input_dof: str, output_dof: str) -> float:
    """Speed ratio input / output of the single rigid-body mode (e.g. a gear of table 1).

    Names may be full coordinate names of a constrained system (``system.full_dof_names``);
    the mode is expanded to the full coordinates first.
    """
    basis = rigid_body_modes(system)
    if basis.shape[1] != 1:
        raise ModelError(
            f"{system.name}: {basis.shape[1]} rigid-body modes; a ratio needs exactly one"
        )
    full = system.full_dof_names
    theta = expand(system, basis[:, 0])
    try:
        i, o = full.index(input_dof), full.index(output_dof)
    except ValueError:
        raise ModelError(f"{system.name}: no coordinate {input_dof!r} or {output_dof!r}") from None
    if abs(theta[o]) < 1e-12 * float(np.max(np.abs(theta))):
        raise ModelError(f"{system.name}: {output_dof!r} does not move in the rigid-body mode")
    return float(theta[i] / theta[o])
