"""Cached linear algebra of one contact regime of the exact solver (see
:mod:`twin.solvers.exact.solver`).

Per contact state: an I-orthonormal split into undamped rigid-body motions and the rest, the
eigendecomposition of the first-order matrix of the rest (one eigenvalue of each conjugate pair
kept with weight 2), the watched event functions, and the linear maps from a segment's start
(theta, omega, torque) to its modal amplitudes and polynomial parts. Nothing here does I/O.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from twin.errors import SolverError
from twin.model.system import Friction, System

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
State = tuple[int, ...]

_NULL_RTOL = 1e-12  # relative size below which an eigenvalue of K (or C on null(K)) is zero
_MAX_COND = 1e11  # eigenvector condition number beyond which a regime is called defective


def stiction_limit(f: Friction) -> float:
    """The holding limit the exact solver uses: F_s, but at least F (1 + 1e-6).

    With F_s = F a released element would start with zero acceleration (no sign to follow);
    one part in a million of margin gives it one without any visible effect.
    """
    return max(f.stiction_torque_nm, f.torque_nm * (1.0 + 1e-6))


class Regime:
    """Cached linear algebra of one regime: contact state of each clearance, then the state of
    each friction element (+1/-1 sliding in that direction, 0 stuck).

    A stuck friction element is a constraint ``c @ theta = const``: the regime's modal solution
    lives in the reduced coordinates ``q`` with ``theta = B q + P theta_start`` (B an orthonormal
    basis of the unconstrained directions, P the projector on the held ones); every map below is
    lifted back to the full coordinates, so the event loops see one form for all regimes.
    """

    # the modal split (set by _modal_core, in the regime's own coordinates)
    lam: ComplexArray  # (h,) eigenvalues, one of each conjugate pair
    zero: NDArray[np.bool_]
    psi_r: ComplexArray  # (n_r, h)
    rigid: FloatArray  # (n_r, r)
    rigid_proj: FloatArray  # (r, n_r)
    inv_lam: ComplexArray
    poly_w: ComplexArray
    p_all: ComplexArray
    has_rigid: bool
    # stuck friction elements (set when some are held)
    held_proj: FloatArray
    hold_rows: FloatArray

    def __init__(self, system: System, state: State) -> None:
        n = system.n_dof
        nc = len(system.clearances)
        lifted, fstate = state[:nc], state[nc:]
        # +-2: lifted off flank +-1 by contact damping (force clipped at zero) while x is still
        # beyond the flank; the dynamics are the open ones.
        cstate = tuple(s if abs(s) == 1 else 0 for s in lifted)
        if len(fstate) != len(system.frictions):
            raise SolverError(f"{system.name}: regime {state} has the wrong length")
        inertia = np.asarray(system.inertia_kgm2, dtype=float)
        damping = np.array(system.damping_nms_per_rad, dtype=float, copy=True)
        for c, s in zip(system.clearances, cstate, strict=True):
            if s != 0 and c.contact_damping_ns_per_m != 0.0:
                g = c.gap_vector(n)
                damping += c.contact_damping_ns_per_m * np.outer(g, g)
        stiff = system.contact_stiffness(cstate)
        self.state = state
        offset = system.contact_offset_torque(cstate)
        rows_f = [f.row(n) for f in system.frictions]
        for f, s, c_f in zip(system.frictions, fstate, rows_f, strict=True):
            if s != 0:  # sliding: a constant torque against the direction of motion
                offset = offset - s * f.torque_nm * c_f
        self.offset_torque = offset
        held = [c_f for c_f, s in zip(rows_f, fstate, strict=True) if s == 0]
        self.basis: FloatArray | None = None
        self.stiff_full = stiff
        self.damping_full = damping
        if held:
            cm = np.array(held)
            basis = scipy.linalg.null_space(cm)
            self.basis = basis
            self.held_proj = np.eye(n) - basis @ basis.T
            inertia_r = basis.T @ inertia @ basis
            damping_r = basis.T @ damping @ basis
            stiff_r = basis.T @ stiff @ basis
        else:
            inertia_r, damping_r, stiff_r = inertia, damping, stiff
        _modal_core(self, system.name, state, inertia_r, damping_r, stiff_r)
        psi_full = self.psi_r if self.basis is None else self.basis @ self.psi_r
        # Watched functions, positive while the regime holds: rows on [theta; omega] (2n),
        # constants kappa, and a row on the segment's torque (friction's holding torque).
        rows, trows, kappa, which, new_side = [], [], [], [], []
        zero_n = np.zeros(n)
        for ci, (c, s) in enumerate(zip(system.clearances, lifted, strict=True)):
            g = c.gap_vector(n)
            half = 0.5 * c.lash_m
            ratio = c.contact_damping_ns_per_m / c.stiffness_n_per_m
            side = 1 if s > 0 else -1
            force_row = np.concatenate((side * g, ratio * side * g))  # force / k, less kappa
            if abs(s) == 1:  # contact force k (s x - lash/2) + c s x' >= 0; zero: separation
                rows.append(force_row)
                trows.append(zero_n)
                kappa.append(-half)
                which.append(ci)
                new_side.append(2 * s if ratio > 0.0 else 0)
            elif abs(s) == 2:  # lifted: re-contact when the force turns positive, open when
                # x passes back inside the flank
                rows += [-force_row, np.concatenate((side * g, zero_n))]
                trows += [zero_n, zero_n]
                kappa += [half, -half]
                which += [ci, ci]
                new_side += [side, 0]
            else:  # distance to each flank
                rows += [np.concatenate((-g, zero_n)), np.concatenate((g, zero_n))]
                trows += [zero_n, zero_n]
                kappa += [half, half]
                which += [ci, ci]
                new_side += [1, -1]
        if held:
            # Holding torques lambda = L (T - C omega - K theta) of the stuck elements, with
            # L = -(H M^-1 H^T)^-1 H M^-1 (Lagrange multipliers of the constraints H omega = 0).
            minv_h = np.linalg.solve(inertia, np.array(held).T)  # (n, k)
            lmat = -np.linalg.solve(np.array(held) @ minv_h, minv_h.T)  # (k, n)
        k_held = 0
        for fi, (f, s, c_f) in enumerate(zip(system.frictions, fstate, rows_f, strict=True)):
            ei = nc + fi
            if s != 0:  # sliding while s * v >= 0; at v = 0 the loop decides stick or reverse
                rows.append(np.concatenate((zero_n, s * c_f)))
                trows.append(zero_n)
                kappa.append(0.0)
                which.append(ei)
                new_side.append(0)
            else:  # stuck while -F_s <= lambda <= F_s; beyond, slides against lambda
                lam_row = lmat[k_held]
                k_held += 1
                lam_state = np.concatenate((-lam_row @ stiff, -lam_row @ damping))
                for sign, side in ((1.0, -1), (-1.0, 1)):  # F_s - lambda, F_s + lambda
                    rows.append(-sign * lam_state)
                    trows.append(-sign * lam_row)
                    kappa.append(stiction_limit(f))
                    which.append(ei)
                    new_side.append(side)
        if held:
            self.hold_rows = np.array([lmat[k] for k in range(len(held))])
        ev_rows = np.array(rows).reshape(len(rows), 2 * n)
        ne = len(rows)
        self.ev_kappa = np.array(kappa, dtype=float)
        self.ev_clearance = which  # element index: clearances, then frictions
        self.ev_new_side = new_side
        # Stacked forms used by _Segment.
        hm = self.lam.size
        self.lam_re = self.lam.real
        self.psi2 = np.vstack((psi_full, psi_full * self.lam))
        ev_psi = ev_rows @ self.psi2  # (e, h) modal rows of h; h' has them times lambda
        self.ev_psi2 = np.vstack((ev_psi, ev_psi * self.lam))
        self.ev_m2 = np.abs(ev_psi * self.lam**2)
        # Everything a segment needs is linear in (theta, omega, torque): tabulate the maps
        # once, so that starting a segment costs a few small products.
        eye = np.eye(3 * n)  # all 3n unit inputs at once
        xi_map, q2s = _linear_parts(self, eye[:n], eye[n : 2 * n], eye[2 * n :])
        self.xi_map = xi_map.reshape(hm, 3 * n)
        self.q2_map = q2s.reshape(6 * n, 3 * n)  # (2n*3, 3n), q2s is (2n, 3, 3n)
        hq = np.einsum("ij,jlk->ilk", ev_rows, q2s)  # (e, 3, 3n): h's polynomial
        hq[:, 0, 2 * n :] += np.array(trows).reshape(ne, n)
        hpq = np.zeros_like(hq)  # h' = derivative of h's polynomial
        hpq[:, 0] = hq[:, 1]
        hpq[:, 1] = 2.0 * hq[:, 2]
        self.eq2_map = np.concatenate((hq, hpq)).reshape(2 * ne * 3, 3 * n)

    def holding_torque(self, theta: FloatArray, omega: FloatArray,
                       torque: FloatArray) -> FloatArray:
        """Torques the stuck friction elements need, shape (n_held,) (torque incl. offsets)."""
        if self.basis is None:
            return np.zeros(0)
        out: FloatArray = self.hold_rows @ (torque - self.damping_full @ omega
                                            - self.stiff_full @ theta)
        return out


def _modal_core(reg: Regime, name: str, state: State, inertia: FloatArray,
                damping: FloatArray, stiff: FloatArray) -> None:
    """Modal split of (I, C, K) in the regime's own coordinates into ``reg``'s ``_r`` fields."""
    n = inertia.shape[0]
    try:
        w2, phi = scipy.linalg.eigh(stiff, inertia)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"{name}: inertia matrix is not positive definite ({exc})") from exc
    null = np.abs(w2) <= _NULL_RTOL * max(float(np.abs(w2).max(initial=0.0)), 1.0)
    phi0, phie = phi[:, null], phi[:, ~null]
    rigid = np.zeros((n, 0))
    damped_null = np.zeros((n, 0))
    if phi0.shape[1]:
        cn = phi0.T @ damping @ phi0
        cs, q = scipy.linalg.eigh(0.5 * (cn + cn.T))
        cscale = max(float(np.abs(phi.T @ damping @ phi).max(initial=0.0)), 1e-300)
        und = cs <= _NULL_RTOL * cscale
        rigid, damped_null = phi0 @ q[:, und], phi0 @ q[:, ~und]
    w = np.hstack([damped_null, phie])
    m = w.shape[1]
    reg.rigid = rigid  # (n_r, r), U^T I U = 1
    reg.rigid_proj = rigid.T @ inertia  # (r, n_r)
    if m:
        kt = np.diag(np.concatenate([np.zeros(damped_null.shape[1]), w2[~null]]))
        ct = w.T @ damping @ w
        a = np.block([[np.zeros((m, m)), np.eye(m)], [-kt, -ct]])
        lam, vec = scipy.linalg.eig(a)
        cond = np.linalg.cond(vec)
        if not np.isfinite(cond) or cond > _MAX_COND:
            raise SolverError(
                f"{name}: contact state {state} is not diagonalisable "
                f"(eigenvector condition {cond:.3g}); use a reference solver (radau)"
            )
        if lam.real.max() > 1e-9 * max(1.0, float(np.abs(lam).max())):
            # Growing modes would void the decaying second-derivative bounds.
            raise SolverError(
                f"{name}: contact state {state} has growing modes (K or C not "
                "positive semi-definite); the exact solver needs a passive system"
            )
        vinv = np.linalg.inv(vec)
        nz = damped_null.shape[1]
        if nz:
            # Damped rigid-body motions have an exactly zero eigenvalue; make it exact.
            lam = lam.copy()
            lam[np.argsort(np.abs(lam))[:nz]] = 0.0
        keep = lam.imag >= 0.0
        weight = np.where(lam.imag > 0.0, 2.0, 1.0)[keep]
        reg.lam = lam[keep]
        reg.zero = reg.lam == 0.0
        reg.psi_r = (w @ vec[:m, :])[:, keep] * weight  # (n_r, h), q = Re(psi_r @ eta)
        p_theta = (vinv[:, :m] @ w.T @ inertia)[keep]  # (h, n_r)
        p_omega = (vinv[:, m:] @ w.T @ inertia)[keep]
        p_input = (vinv[:, m:] @ w.T)[keep]
    else:
        reg.lam = np.zeros(0, dtype=complex)
        reg.zero = np.zeros(0, dtype=bool)
        reg.psi_r = np.zeros((n, 0), dtype=complex)
        p_theta = p_omega = p_input = np.zeros((0, n), dtype=complex)
    hm = reg.lam.size
    reg.inv_lam = np.where(reg.zero, 0.0, 1.0 / np.where(reg.zero, 1.0, reg.lam))
    reg.poly_w = np.stack((-reg.inv_lam, reg.zero.astype(float)), axis=1)  # (h, 2)
    p_all = np.zeros((2 * hm, 3 * n), dtype=complex)
    p_all[:hm, :n] = p_theta
    p_all[:hm, n : 2 * n] = p_omega
    p_all[hm:, 2 * n :] = p_input
    reg.p_all = p_all
    reg.has_rigid = rigid.shape[1] > 0


def _linear_parts(
    reg: Regime, theta: FloatArray, omega: FloatArray, torque: FloatArray
) -> tuple[ComplexArray, FloatArray]:
    """Modal amplitudes xi (h, k) and polynomial parts q2 (2n, 3, k) of k segments whose
    inputs are the columns of theta, omega, torque (each (n, k)); linear in the inputs.

    With stuck friction elements the inputs are reduced first (the held part of theta is a
    constant that loads the free coordinates through K) and the polynomial lifted back.
    """
    n, k = theta.shape
    basis = reg.basis
    held = np.zeros((n, k))
    if basis is not None:
        held = reg.held_proj @ theta
        theta, omega = basis.T @ theta, basis.T @ omega
        torque = basis.T @ (torque - reg.stiff_full @ held)
    nr = theta.shape[0]
    h = reg.lam.size
    z = reg.p_all @ np.concatenate((theta, omega, torque))  # (2h, k)
    eta0, beta = z[:h], z[h:]
    xi = eta0 + beta * reg.inv_lam[:, None]
    # columns: constant, linear; poly[:, c] = Re(psi_r @ (beta * poly_w[:, c]))
    poly = np.stack([(reg.psi_r @ (beta * reg.poly_w[:, c, None])).real for c in range(2)],
                    axis=1)  # (nr, 2, k)
    q2 = np.zeros((2 * nr, 3, k))
    q2[:nr, :2] = poly
    q2[nr:, 0] = poly[:, 1]
    if reg.has_rigid:
        q2[:nr, 0] += reg.rigid @ (reg.rigid_proj @ theta)
        v = reg.rigid @ (reg.rigid_proj @ omega)
        q2[:nr, 1] += v
        q2[nr:, 0] += v
        a2 = reg.rigid @ (reg.rigid.T @ torque)
        q2[:nr, 2] = 0.5 * a2
        q2[nr:, 1] = a2
    if basis is None:
        return xi, q2
    full = np.zeros((2 * n, 3, k))
    full[:n] = np.einsum("ab,bck->ack", basis, q2[:nr])
    full[n:] = np.einsum("ab,bck->ack", basis, q2[nr:])
    full[:n, 0] += held
    return xi, full


class ExactTables(NamedTuple):
    """The regime maps of all states padded to common sizes: the compiled loop's input.

    Per regime r (one per contact state, nr in all), h modal amplitudes of hmax, e watched
    functions of emax; ``_r`` / ``_i`` are the real and imaginary parts of a complex table.
    """

    lam_r: FloatArray  # (nr, hmax) eigenvalues
    lam_i: FloatArray
    nh_r: NDArray[np.int64]  # (nr,) h of each regime
    psi2_r: FloatArray  # (nr, 2n, hmax) [theta; omega] = Re(psi2 @ eta)
    psi2_i: FloatArray
    xi_map_r: FloatArray  # (nr, hmax, 3n) modal amplitudes from (theta, omega, torque)
    xi_map_i: FloatArray
    q2_map: FloatArray  # (nr, 6n, 3n) polynomial part from (theta, omega, torque)
    evh_r: FloatArray  # (nr, emax, hmax) watched functions' modal rows
    evh_i: FloatArray
    evhp_r: FloatArray  # (nr, emax, hmax) and of their slopes
    evhp_i: FloatArray
    eq_map: FloatArray  # (nr, emax, 3, 3n) watched functions' polynomial part
    eqp_map: FloatArray  # and of their slopes
    kappa: FloatArray  # (nr, emax) watched functions' constants
    ev_m2: FloatArray  # (nr, emax, hmax) second-derivative bound weights
    ne_r: NDArray[np.int64]  # (nr,) e of each regime
    offset: FloatArray  # (nr, n) lash offset and sliding friction torque
    valid: NDArray[np.int64]  # (nr,) VALID, FAILED or UNBUILT
    trans: NDArray[np.int64]  # (nr, emax) regime entered when a watched function crosses
    ev_clear: NDArray[np.int64]  # (nr, emax) its element (clearances, then frictions)
    gmat: FloatArray  # (n_clearance, n) gap rows
    # The nonzero columns of the polynomial maps (most of their entries are exact zeros): row
    # ``q2_map[r, i]`` has q2_nnz[r, i] of them, in increasing order, in q2_nz[r, i, :nnz]; the
    # same for eq_map / eqp_map. A loop over them gives the dense sum bit for bit (the skipped
    # terms are 0 * u and the sum never holds -0).
    q2_nz: NDArray[np.int16]  # (nr, 6n, 3n)
    q2_nnz: NDArray[np.int64]  # (nr, 6n)
    eq_nz: NDArray[np.int16]  # (nr, emax, 3, 3n)
    eq_nnz: NDArray[np.int64]  # (nr, emax, 3)
    eqp_nz: NDArray[np.int16]
    eqp_nnz: NDArray[np.int64]


class FrictionTables(NamedTuple):
    """The friction elements' part of the compiled loop's input (nf elements, nr regimes).

    ``hold_map`` / ``hold_off``: the holding torque of stuck element f in regime r is
    ``hold_map[r, f] @ [theta, omega, torque] + hold_off[r, f]`` (zero where f slides).
    """

    hold_map: FloatArray  # (nr, nf, 3n)
    hold_off: FloatArray  # (nr, nf)
    fswap: NDArray[np.int64]  # (nr, nf, 3) regime with element f set to side s (index s + 1)
    fside: NDArray[np.int64]  # (nr, nf) side of each element: +1/-1 sliding, 0 stuck
    limit: FloatArray  # (nf,) holding limits (stiction_limit)


#: ExactTables.valid: the regime is tabulated / failed / not built yet (the compiled loop
#: returns to Python to have it built)
VALID, FAILED, UNBUILT = 1, 0, 2


def allocate_tables(sts: list[State], n: int, hmax: int, emax: int,
                    n_clear: int, limits: list[float]) -> tuple[ExactTables, FrictionTables]:
    """Zeroed tables for the regimes ``sts`` (all UNBUILT), to be filled by
    :func:`fill_regime`; ``hmax`` / ``emax`` bound every regime's modal and event counts."""
    nr, nf = len(sts), len(limits)
    f8, i8, i2 = np.float64, np.int64, np.int16
    z = _zeroed({
        "lam_r": ((nr, hmax), f8), "lam_i": ((nr, hmax), f8), "nh_r": ((nr,), i8),
        "psi2_r": ((nr, 2 * n, hmax), f8), "psi2_i": ((nr, 2 * n, hmax), f8),
        "xi_map_r": ((nr, hmax, 3 * n), f8), "xi_map_i": ((nr, hmax, 3 * n), f8),
        "q2_map": ((nr, 6 * n, 3 * n), f8),
        "evh_r": ((nr, emax, hmax), f8), "evh_i": ((nr, emax, hmax), f8),
        "evhp_r": ((nr, emax, hmax), f8), "evhp_i": ((nr, emax, hmax), f8),
        "eq_map": ((nr, emax, 3, 3 * n), f8), "eqp_map": ((nr, emax, 3, 3 * n), f8),
        "kappa": ((nr, emax), f8), "ev_m2": ((nr, emax, hmax), f8), "ne_r": ((nr,), i8),
        "offset": ((nr, n), f8), "trans": ((nr, emax), i8), "ev_clear": ((nr, emax), i8),
        "gmat": ((n_clear, n), f8), "q2_nz": ((nr, 6 * n, 3 * n), i2),
        "q2_nnz": ((nr, 6 * n), i8), "eq_nz": ((nr, emax, 3, 3 * n), i2),
        "eq_nnz": ((nr, emax, 3), i8), "eqp_nz": ((nr, emax, 3, 3 * n), i2),
        "eqp_nnz": ((nr, emax, 3), i8)})
    tables = ExactTables(**z, valid=np.full(nr, UNBUILT, dtype=np.int64))
    fswap = np.zeros((nr, nf, 3), dtype=np.int64)
    arr = np.array(sts, dtype=np.int64).reshape(nr, -1)
    fside = arr[:, n_clear:n_clear + nf].copy()
    for f in range(nf):  # the state with friction element f set to s, for every state at once
        for s in (-1, 0, 1):
            fswap[:, f, s + 1] = _swapped(sts, arr, n_clear + f, s)
    ftables = FrictionTables(hold_map=np.zeros((nr, nf, 3 * n)), hold_off=np.zeros((nr, nf)),
                             fswap=fswap, fside=fside, limit=np.array(limits, dtype=float))
    return tables, ftables


def _zeroed(specs: dict[str, tuple[tuple[int, ...], type]]) -> dict[str, Any]:
    """Zeroed arrays carved out of one block: one large np.zeros is mapped lazily (a page costs
    memory only once a regime written there touches it), where many mid-sized ones come from
    the heap and are cleared byte by byte (~90 ms a solver at 3**8 regimes)."""
    layout, offset = {}, 0
    for name, (shape, dtype) in specs.items():
        layout[name] = (offset, shape, dtype)
        offset += -(-math.prod(shape) * np.dtype(dtype).itemsize // 64) * 64  # 64-byte aligned
    block = np.zeros(max(offset, 1), dtype=np.uint8)
    return {name: np.ndarray(shape, dtype=dtype, buffer=block, offset=off)
            for name, (off, shape, dtype) in layout.items()}


def _swapped(sts: list[State], arr: NDArray[np.int64], k: int, value: int) -> NDArray[np.int64]:
    """Index of each state of ``sts`` (rows of ``arr``) with entry ``k`` set to ``value``: by
    the strides of a product of sides (the solver's itertools order), checked, else looked up."""
    nr = len(sts)
    col = arr[:, k]
    vals, first = np.unique(col, return_index=True)
    order = vals[np.argsort(first)]  # the sides of entry k in product order
    pos = {int(v): i for i, v in enumerate(order)}
    stride = int(np.prod([np.unique(arr[:, j]).size for j in range(k + 1, arr.shape[1])]))
    if value in pos:
        cur_pos = np.empty(nr, dtype=np.int64)
        for v, i in pos.items():
            cur_pos[col == v] = i
        out = np.arange(nr, dtype=np.int64) + (pos[value] - cur_pos) * stride
        if (((out >= 0) & (out < nr)).all() and (arr[out.clip(0, nr - 1), k] == value).all()
                and np.array_equal(np.delete(arr[out], k, axis=1), np.delete(arr, k, axis=1))):
            return out
    index = {st: r for r, st in enumerate(sts)}
    return np.array([index[(*st[:k], value, *st[k + 1:])] for st in sts], dtype=np.int64)


def no_friction_tables(nr: int, n: int) -> FrictionTables:
    """Friction tables of a model without friction elements (nr regimes, n coordinates)."""
    return FrictionTables(np.zeros((nr, 0, 3 * n)), np.zeros((nr, 0)),
                          np.zeros((nr, 0, 3), dtype=np.int64), np.zeros((nr, 0), dtype=np.int64),
                          np.zeros(0))


def _nonzeros(dense: FloatArray, nz: NDArray[np.int16], nnz: NDArray[np.int64]) -> None:
    """Per row of ``dense`` (..., m): the columns of its nonzero entries into nz (..., m), in
    increasing order, and their count into nnz (...)."""
    rows = dense.reshape(-1, dense.shape[-1])
    nz_rows, nnz_rows = nz.reshape(rows.shape), nnz.reshape(-1)
    mask = rows != 0.0
    counts = mask.sum(axis=1)
    # a stable sort of "is zero" puts each row's nonzero columns first, in increasing order
    cols = np.argsort(~mask, axis=1, kind="stable")
    nz_rows[:] = np.where(np.arange(rows.shape[1]) < counts[:, None], cols, 0)
    nnz_rows[:] = counts


def fill_regime(tables: ExactTables, ftables: FrictionTables, r: int, reg: Regime | None,
                sts: list[State], index: dict[State, int]) -> None:
    """Write regime ``reg`` of ``sts[r]`` into slot r of the tables (None: mark it FAILED)."""
    if reg is None:
        tables.valid[r] = FAILED
        return
    h, e = reg.lam.size, reg.ev_kappa.size
    n = reg.offset_torque.size
    tables.nh_r[r], tables.ne_r[r] = h, e
    tables.lam_r[r, :h], tables.lam_i[r, :h] = reg.lam.real, reg.lam.imag
    tables.psi2_r[r, :, :h], tables.psi2_i[r, :, :h] = reg.psi2.real, reg.psi2.imag
    tables.xi_map_r[r, :h], tables.xi_map_i[r, :h] = reg.xi_map.real, reg.xi_map.imag
    tables.q2_map[r] = reg.q2_map
    tables.evh_r[r, :e, :h], tables.evh_i[r, :e, :h] = reg.ev_psi2[:e].real, reg.ev_psi2[:e].imag
    tables.evhp_r[r, :e, :h] = reg.ev_psi2[e:].real
    tables.evhp_i[r, :e, :h] = reg.ev_psi2[e:].imag
    eqm = reg.eq2_map.reshape(2 * e, 3, 3 * n)
    tables.eq_map[r, :e], tables.eqp_map[r, :e] = eqm[:e], eqm[e:]
    _nonzeros(tables.q2_map[r], tables.q2_nz[r], tables.q2_nnz[r])
    _nonzeros(tables.eq_map[r], tables.eq_nz[r], tables.eq_nnz[r])
    _nonzeros(tables.eqp_map[r], tables.eqp_nz[r], tables.eqp_nnz[r])
    tables.kappa[r, :e] = reg.ev_kappa
    tables.ev_m2[r, :e, :h] = reg.ev_m2
    tables.offset[r] = reg.offset_torque
    for i in range(e):
        ci = reg.ev_clearance[i]
        new = list(sts[r])
        new[ci] = reg.ev_new_side[i]
        tables.trans[r, i] = index[tuple(new)]
        tables.ev_clear[r, i] = ci
    if reg.basis is not None:
        # lambda = L (T + offset - C omega - K theta), one row of L per stuck element in order
        held = [f for f in range(ftables.fside.shape[1]) if ftables.fside[r, f] == 0]
        for k, f in enumerate(held):
            row = reg.hold_rows[k]
            ftables.hold_map[r, f, :n] = -row @ reg.stiff_full
            ftables.hold_map[r, f, n : 2 * n] = -row @ reg.damping_full
            ftables.hold_map[r, f, 2 * n :] = row
            ftables.hold_off[r, f] = row @ reg.offset_torque
    tables.valid[r] = VALID


def tabulate(
    sts: list[State], regs: list[Regime | None], gap_rows: FloatArray
) -> ExactTables:
    """Regime maps of all states padded to common sizes, for the compiled loop.

    ``regs[r]`` is the regime of ``sts[r]`` (None where it failed: marked invalid);
    ``gap_rows`` (n_clearance, n_dof). No friction elements (see :func:`allocate_tables`).
    """
    n = gap_rows.shape[1]
    index = {st: r for r, st in enumerate(sts)}
    hmax = max([reg.lam.size for reg in regs if reg is not None] + [1])
    emax = max([reg.ev_kappa.size for reg in regs if reg is not None] + [1])
    tables, ftables = allocate_tables(sts, n, hmax, emax, gap_rows.shape[0], [])
    tables.gmat[:] = gap_rows
    for r, reg in enumerate(regs):
        fill_regime(tables, ftables, r, reg, sts, index)
    return tables
