"""The scipy solvers' regularised dry-friction law (the exact solver's reference).

:mod:`twin.solvers.integrate` adds :meth:`FrictionLaw.torque` to its right-hand side and
:func:`friction_jacobian` to each zone's Jacobian. Nothing here does I/O.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from twin.model.system import System

FloatArray = NDArray[np.float64]


class FrictionLaw:
    """Regularised Coulomb law with stiction for the scipy solvers (the exact solver's reference).

    Torque ``-(F + (F_s - F) exp(-(v / (10 v_b))^2)) tanh(v / v_b)`` on ``v = c @ omega``: a steep
    viscous band of width ``v_b`` instead of sticking (a held element creeps at about
    ``v_b atanh(T / F_s)``), and a stiction bump that fades out by ``~30 v_b``.
    """

    def __init__(self, system: System, band_rad_per_s: float) -> None:
        n = system.n_dof
        fr = system.frictions
        self.rows = np.array([f.row(n) for f in fr]).reshape(len(fr), n)
        self.kinetic = np.array([f.torque_nm for f in fr])
        self.extra = np.array([f.stiction_torque_nm - f.torque_nm for f in fr])
        self.band = band_rad_per_s

    def torque(self, omega: FloatArray) -> FloatArray:
        """Generalised friction torque, shape (n_dof,)."""
        v = self.rows @ omega
        mag = self.kinetic + self.extra * np.exp(-((v / (10.0 * self.band)) ** 2))
        out: FloatArray = -(mag * np.tanh(v / self.band)) @ self.rows
        return out

    def damping(self, omega: FloatArray) -> FloatArray:
        """d(-torque)/d omega, shape (n_dof, n_dof): the friction's part of the Jacobian."""
        v = self.rows @ omega
        s = 10.0 * self.band
        bump = np.exp(-((v / s) ** 2))
        th = np.tanh(v / self.band)
        slope = ((self.kinetic + self.extra * bump) * (1.0 - th * th) / self.band
                 - self.extra * bump * 2.0 * v / (s * s) * th)
        out: FloatArray = self.rows.T @ (slope[:, None] * self.rows)
        return out


def friction_jacobian(jmat: FloatArray, minv: FloatArray,
                  friction: FrictionLaw) -> Callable[[float, FloatArray], FloatArray]:
    """Jacobian of a zone plus the regularised friction's (velocity-dependent) damping."""
    n = minv.shape[0]

    def jac(_t: float, yy: FloatArray) -> FloatArray:
        out = jmat.copy()
        out[n:, n:] -= minv @ friction.damping(yy[n:])
        return out

    return jac
