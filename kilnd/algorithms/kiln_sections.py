"""The production kiln's lumped thermal model: N sections along the kiln, coupled through the
shell (thesis ch. 6, eqs 76-77 and Fig. 35, generalised to N sections and corrected).

Section i (1..N, from the kiln's inlet) has an inner node T_I,i (the refractory hot face, with
the lining's capacity C_I,i) and a shell node T_s,i (capacity C_s,i, what a shell scanner
measures). Conductances: rho_1i = 1/R_1i from the hot face to the shell (lining + steel),
rho_2i = 1/R_2i from the shell to ambient T_A (surface film), rho_B,i between the shell nodes of
sections i and i+1 (axial conduction in the steel), and the unknown heat q_i into the lining at
the hot face. Kirchhoff at every node with a capacity:

    C_I,i dT_I,i/dt = q_i - rho_1i (T_I,i - T_s,i)                                        (I)
    C_s,i dT_s,i/dt = rho_1i (T_I,i - T_s,i) - rho_2i (T_s,i - T_A)
                    + rho_B,i-1 (T_s,i-1 - T_s,i) + rho_B,i (T_s,i+1 - T_s,i)             (S)
    with rho_B,0 = rho_B,N = 0 (the kiln's ends are insulated axially).

Collected by temperature, (S) is
    C_s,i dT_s,i/dt = -(rho_1i + rho_2i + rho_B,i-1 + rho_B,i) T_s,i + rho_B,i-1 T_s,i-1
                      + rho_B,i T_s,i+1 + rho_2i T_A + rho_1i T_I,i
which for N = 3 and one rho_B is the corrected eqs 76-78 (docs/production-kiln.md lists each
difference from the printed ones). The matrix of the T_s terms, -K with
K = diag(rho_1 + rho_2) + L_B (L_B the axial Laplacian), is symmetric and, grounded through
rho_2, positive definite: `shell_matrix` returns K and the constructor checks both.

Axial parts: a section is made of pieces (lining zones, a tyre's thicker shell) whose radial
conductances and capacities add; rho_B,i is the series of the two half sections' steel
(`section_rc_from_geometry`). Radial R and C use the lab slice's formulas (rc_model.py, eqs 1-2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kilnd.algorithms.rc_model import Shell, convective_resistance, shell_capacitance, shell_resistance

__all__ = ["AxialPiece", "SectionRC", "section_rc_from_geometry"]


def _positive(name: str, v: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(v, dtype=float).reshape(-1)
    if arr.shape != shape:
        raise ValueError(f"{name} needs {shape[0]} values, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class SectionRC:
    """Parameters of N coupled sections: r1, r2, c_s, c_i, r_h are (N,), rho_b is (N-1,).

    r1: hot face -> shell node (K/W); r2: shell -> ambient (K/W); c_s, c_i: shell and lining
    capacities (J/K); r_h: hot face -> the lining's capacity when it sits mid-lining (the
    Kalman filter's "tnet" lining model, K/W; by default half the lining's resistance);
    rho_b: axial conductance between the shells of sections i and i+1 (W/K)."""

    r1: np.ndarray
    r2: np.ndarray
    c_s: np.ndarray
    c_i: np.ndarray
    r_h: np.ndarray
    rho_b: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.r1).reshape(-1).shape[0]
        if n < 1:
            raise ValueError("a kiln has at least one section")
        for name in ("r1", "r2", "c_s", "c_i", "r_h"):
            object.__setattr__(self, name, _positive(name, getattr(self, name), (n,)))
        rho_b = np.array(self.rho_b, dtype=float).reshape(-1)
        if rho_b.shape != (n - 1,) or not np.all(np.isfinite(rho_b)) or np.any(rho_b < 0.0):
            raise ValueError(f"rho_b needs {n - 1} finite values >= 0 (one per pair of neighbours)")
        object.__setattr__(self, "rho_b", rho_b)
        if np.any(self.r_h >= self.r1):
            raise ValueError("r_h (hot face to the lining's capacity) must be below r1")
        k = self.shell_matrix()
        if not np.allclose(k, k.T, rtol=0.0, atol=1e-12 * np.abs(k).max()):
            raise ValueError("the shell matrix must be symmetric")
        if np.any(np.linalg.eigvalsh(k) <= 0.0):  # cannot happen with r2 > 0; a guard for edits
            raise ValueError("the shell matrix must be positive definite (grounded through r2)")

    @classmethod
    def from_values(cls, rows: Sequence[dict[str, float]], rho_b: Sequence[float]) -> SectionRC:
        """One dict per section (r1, r2, c_s, c_i and optionally r_h, default r1/2) and the
        N-1 axial conductances."""
        col = {n: np.array([float(r[n]) for r in rows]) for n in ("r1", "r2", "c_s", "c_i")}
        r_h = np.array([float(r.get("r_h") or 0.5 * r["r1"]) for r in rows])
        return cls(col["r1"], col["r2"], col["c_s"], col["c_i"], r_h, np.asarray(rho_b, dtype=float))

    @property
    def n(self) -> int:
        return int(self.r1.shape[0])

    @property
    def rho_left(self) -> np.ndarray:
        """rho_B to the previous section (0 for the first), (N,)."""
        out = np.zeros(self.n)
        out[1:] = self.rho_b
        return out

    @property
    def rho_right(self) -> np.ndarray:
        """rho_B to the next section (0 for the last), (N,)."""
        out = np.zeros(self.n)
        out[:-1] = self.rho_b
        return out

    def axial_laplacian(self) -> np.ndarray:
        """L_B (N, N): diagonal rho_B,i-1 + rho_B,i, off-diagonal -rho_B; L_B T_s is the axial
        heat leaving each shell node."""
        n = self.n
        lap = np.diag(self.rho_left + self.rho_right)
        idx = np.arange(n - 1)
        lap[idx, idx + 1] = lap[idx + 1, idx] = -self.rho_b
        return lap

    def shell_matrix(self) -> np.ndarray:
        """K (N, N) with C_s dT_s/dt = -K T_s + rho_2 T_A + rho_1 T_I (eq S)."""
        return np.diag(1.0 / self.r1 + 1.0 / self.r2) + self.axial_laplacian()

    def axial_heat(self, ts: np.ndarray) -> np.ndarray:
        """Heat flowing into each shell node from its neighbours (W): -L_B T_s."""
        ts = np.asarray(ts, dtype=float)
        out = np.zeros_like(ts)
        d = self.rho_b * (ts[1:] - ts[:-1])  # from i+1 into i
        out[:-1] += d
        out[1:] -= d
        return out

    def network(self) -> tuple[np.ndarray, np.ndarray]:
        """Continuous model of the whole network: x = [T_I (N); T_s (N)], u = [q (N); T_A],
        dx/dt = A x + B u. A is C^-1 G with G the network's symmetric conductance matrix."""
        n = self.n
        g1, g2 = 1.0 / self.r1, 1.0 / self.r2
        a = np.zeros((2 * n, 2 * n))
        b = np.zeros((2 * n, n + 1))
        i, s = np.arange(n), np.arange(n) + n
        a[i, i] = -g1 / self.c_i
        a[i, s] = g1 / self.c_i
        a[s, i] = g1 / self.c_s
        a[np.ix_(s, s)] = -self.shell_matrix() / self.c_s[:, None]
        b[i, i] = 1.0 / self.c_i
        b[s, n] = g2 / self.c_s
        return a, b

    def steady_state(self, q, ambient: float) -> tuple[np.ndarray, np.ndarray]:
        """(T_I, T_s) at equilibrium for constant heat inputs q (W, (N,)): the shell passes
        q on to ambient and its neighbours, (diag(rho_2) + L_B)(T_s - T_A) = q, and the heat
        crossing R_1 is q: T_I = T_s + R_1 q."""
        q = np.broadcast_to(np.asarray(q, dtype=float), (self.n,))
        m = np.diag(1.0 / self.r2) + self.axial_laplacian()
        ts = ambient + np.linalg.solve(m, q)
        return ts + self.r1 * q, ts

    def quasi_steady(self, ts, ambient: float) -> tuple[np.ndarray, np.ndarray]:
        """(T_I, q) that would hold the measured shell temperatures at equilibrium: q leaves
        the shell to ambient and to the neighbours, T_I = T_s + R_1 q. An observer's start."""
        ts = np.asarray(ts, dtype=float)
        q = (ts - ambient) / self.r2 - self.axial_heat(ts)
        return ts + self.r1 * q, q

    def time_constants(self) -> np.ndarray:
        """The network's eigen time constants (s), fastest first."""
        a, _ = self.network()
        return np.sort(-1.0 / np.linalg.eigvals(a).real)


@dataclass(frozen=True)
class AxialPiece:
    """A stretch [z0, z1) of kiln (m from the inlet) with one construction: the lining's
    radial shells from the hot face outwards (refractory, and coating only if it is to be part
    of R_1), the steel shell, and the surface film h_air (W/m2/K)."""

    z0: float
    z1: float
    lining: tuple[Shell, ...]
    shell: Shell
    h_air: float

    def __post_init__(self) -> None:
        if not self.z1 > self.z0:
            raise ValueError(f"an axial piece needs z1 > z0, got {self.z0}..{self.z1}")
        parts = [*self.lining, self.shell]
        for a, b in zip(parts, parts[1:]):
            if abs(a.r_out - b.r_in) > 1e-9:
                raise ValueError(f"shells must be contiguous: r_out {a.r_out} then r_in {b.r_in}")
        if not self.h_air > 0.0:
            raise ValueError("h_air must be > 0")

    def steel_area(self) -> float:
        return math.pi * (self.shell.r_out**2 - self.shell.r_in**2)


def _half_resistance(pieces: Sequence[AxialPiece], a: float, b: float) -> float:
    """Axial resistance of the steel between z = a and z = b (K/W): sum of dz / (k A)."""
    r = 0.0
    for p in pieces:
        lo, hi = max(a, p.z0), min(b, p.z1)
        if hi > lo:
            r += (hi - lo) / (p.shell.k * p.steel_area())
    return r


def section_rc_from_geometry(edges_m: Sequence[float] | np.ndarray, pieces: Sequence[AxialPiece]) -> SectionRC:
    """SectionRC of the sections between consecutive `edges_m` (increasing, m from the inlet)
    built from axial pieces that cover them: per piece of length l inside a section,
    1/R_1 += 1/(R_lining(l) + R_steel(l)), 1/R_2 += h 2 pi r_so l, C_s += C_steel(l),
    C_I += C_lining(l), 1/R_h += 2/R_lining(l); rho_B between two sections is the series of the
    steel from one centre to the other."""
    edges = np.asarray(edges_m, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or not np.all(np.diff(edges) > 0.0):
        raise ValueError("section edges must be at least two increasing positions")
    n = edges.size - 1
    g1, g2, gh, cs, ci = (np.zeros(n) for _ in range(5))
    covered = np.zeros(n)
    for p in pieces:
        for i in range(n):
            lo, hi = max(edges[i], p.z0), min(edges[i + 1], p.z1)
            if hi <= lo:
                continue
            ell = hi - lo
            covered[i] += ell
            r_lin = sum(shell_resistance(s.r_in, s.r_out, ell, s.k) for s in p.lining)
            r_st = shell_resistance(p.shell.r_in, p.shell.r_out, ell, p.shell.k)
            g1[i] += 1.0 / (r_lin + r_st)
            gh[i] += 2.0 / r_lin
            g2[i] += 1.0 / convective_resistance(p.shell.r_out, ell, p.h_air)
            cs[i] += shell_capacitance(p.shell.r_in, p.shell.r_out, ell, p.shell.rho, p.shell.cp)
            ci[i] += sum(shell_capacitance(s.r_in, s.r_out, ell, s.rho, s.cp) for s in p.lining)
    gap = np.abs(covered - np.diff(edges)) > 1e-9 * np.diff(edges).max()
    if gap.any():
        i = int(np.argmax(gap))
        raise ValueError(f"section {i + 1} ({edges[i]:g}..{edges[i + 1]:g} m) is not covered by the axial pieces")
    mid = 0.5 * (edges[:-1] + edges[1:])
    rho_b = np.array([1.0 / _half_resistance(pieces, mid[i], mid[i + 1]) for i in range(n - 1)])
    return SectionRC(1.0 / g1, 1.0 / g2, cs, ci, 1.0 / gh, rho_b)
