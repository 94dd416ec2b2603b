"""Reduced-order thermal RC model of a kiln slice (thesis eqs 1-5).

Each slice is three radial layers: node T1 (inner tube, the burning-zone side), T2 (middle of
the refractory/potting), T3 (steel shell, inside), and T4 (shell outer surface). Heat q_w enters
at T1, flows out through R1, R2, R3 and leaves the shell to ambient air through r_air:

    C1 dT1/dt = q_w - (T1 - T2)/R1                      (eq 3)
    C2 dT2/dt = (T1 - T2)/R1 - (T2 - T3)/R2             (eq 4)
    C3 dT3/dt = (T2 - T3)/R2 - (T3 - T4)/R3             (eq 5)
    (T3 - T4)/R3 = (T4 - T_amb)/r_air                   (massless surface node, simulation only)

All fields are arrays of shape (N,) so that every algorithm runs vectorised over the slices.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Shell:
    """One cylindrical shell of one material: radii in m, k in W/m/K, rho in kg/m3, cp in J/kg/K."""

    r_in: float
    r_out: float
    k: float
    rho: float
    cp: float


def shell_resistance(r_in: float, r_out: float, length: float, k: float) -> float:
    """Radial conduction resistance of a cylindrical shell, K/W (eq 1)."""
    return math.log(r_out / r_in) / (2.0 * math.pi * length * k)


def shell_capacitance(r_in: float, r_out: float, length: float, rho: float, cp: float) -> float:
    """Heat capacity of a cylindrical shell, J/K (eq 2)."""
    return math.pi * (r_out**2 - r_in**2) * length * rho * cp


def layer_rc(parts: Sequence[Shell], length: float) -> tuple[float, float]:
    """R and C of a layer made of concentric shells in series (resistances and capacities add)."""
    r = sum(shell_resistance(p.r_in, p.r_out, length, p.k) for p in parts)
    c = sum(shell_capacitance(p.r_in, p.r_out, length, p.rho, p.cp) for p in parts)
    return r, c


def convective_resistance(r_out: float, length: float, h: float) -> float:
    """Shell-to-air film resistance 1/(h * 2 pi r L), K/W."""
    return 1.0 / (h * 2.0 * math.pi * r_out * length)


@dataclass(frozen=True)
class SliceRC:
    """Thermal parameters of N slices; each attribute is a float array of shape (N,)."""

    r1: np.ndarray
    r2: np.ndarray
    r3: np.ndarray
    c1: np.ndarray
    c2: np.ndarray
    c3: np.ndarray
    r_air: np.ndarray

    @classmethod
    def from_values(cls, rows: Sequence[dict[str, float]]) -> SliceRC:
        """Build from one dict per slice with keys r1, r2, r3, c1, c2, c3, r_air."""
        names = ("r1", "r2", "r3", "c1", "c2", "c3", "r_air")
        cols = {n: np.array([float(row[n]) for row in rows], dtype=float) for n in names}
        for n, v in cols.items():
            if not np.all(np.isfinite(v)) or np.any(v <= 0.0):
                raise ValueError(f"{n} must be finite and > 0, got {v.tolist()}")
        return cls(**cols)

    @property
    def n(self) -> int:
        return int(self.r1.shape[0])

    def steady_state(self, q_w: np.ndarray, ambient: float) -> tuple[np.ndarray, ...]:
        """Node temperatures (T1, T2, T3, T4) at equilibrium for a constant heat rate q_w."""
        t4 = ambient + q_w * self.r_air
        t3 = t4 + q_w * self.r3
        t2 = t3 + q_w * self.r2
        t1 = t2 + q_w * self.r1
        return t1, t2, t3, t4
