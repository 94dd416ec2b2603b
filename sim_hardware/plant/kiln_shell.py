"""Ground-truth thermal plant of a production kiln's wall: fine axial cells (several per observer
section), four radial nodes each, every layer conducting axially too. Finer than the observers'
model on purpose: they meet model mismatch.

Per cell j (z along the kiln from the inlet), nodes from the inside out:

    c   the coating, thickness delta_j >= 2 mm (its R and C change with delta)
    b1  the lining's inner half    b2  the lining's outer half    s  the steel shell

with the effective driving temperature T_drv,j (gas, flame and bed) reaching the coating through
the film 1/(h_g A) and the shell losing heat to ambient through its surface film (h under a tyre
reduced). Radially the nodes are joined through half resistances; axially each layer conducts
to the next cell (the two half cells in series). Truth per cell: the refractory hot face (the
coating|lining interface) T_face, the heat crossing it q_face, the shell surface T_surf.

Stepping (`step`): radial conduction exactly (zero-order hold: per cell the 4 x 4 network's
symmetric eigen-decomposition, batched over the cells, recomputed whenever the coating changes),
axial conduction as a heat flow held over the step from its start (explicit; the axial rates are
1e-4/s or slower, so steps of seconds to a minute are far inside its stability limit and its
error is negligible). The steady state of the scheme is the network's exactly. `steady` solves
the whole network at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ShellCells", "ShellPlant"]

_DELTA_MIN = 0.002  # m: the coating node never vanishes (its capacity stays positive)


def _cyl_r(r_in, r_out, length, k):
    return np.log(r_out / r_in) / (2.0 * math.pi * length * k)


def _cyl_c(r_in, r_out, length, rho_cp):
    return math.pi * (r_out**2 - r_in**2) * length * rho_cp


@dataclass(frozen=True)
class ShellCells:
    """The cells' fixed construction, arrays (n,): centre z and length ell (m); lining hot-face
    radius r_ri, shell inner and outer radii r_si, r_so (m); the two lining halves' radial R (K/W)
    and C (J/K) and axial k A (W m/K); the shell's k and rho cp; the surface film R_air (K/W).
    coating: (k, rho cp) of the coating material; h_gas (W/m2/K)."""

    z: np.ndarray
    ell: np.ndarray
    r_ri: np.ndarray
    r_si: np.ndarray
    r_so: np.ndarray
    r_b1: np.ndarray
    r_b2: np.ndarray
    c_b1: np.ndarray
    c_b2: np.ndarray
    ka_b1: np.ndarray
    ka_b2: np.ndarray
    k_steel: np.ndarray
    rhocp_steel: np.ndarray
    r_air: np.ndarray
    coating: tuple[float, float]
    h_gas: float

    @property
    def n(self) -> int:
        return int(self.z.shape[0])


class ShellPlant:
    """The fine plant; T (n, 4) holds [c, b1, b2, s] per cell (degC)."""

    def __init__(self, cells: ShellCells, ambient_c: float, delta_m=None) -> None:
        self.cells = cells
        self.ambient_c = float(ambient_c)
        n = cells.n
        g = cells
        self.r_st = _cyl_r(g.r_si, g.r_so, g.ell, g.k_steel)
        self.c_st = _cyl_c(g.r_si, g.r_so, g.ell, g.rhocp_steel)
        self._ka_st = math.pi * (g.r_so**2 - g.r_si**2) * g.k_steel
        self.T = np.full((n, 4), self.ambient_c)
        self.time_s = 0.0
        self.set_coating(np.zeros(n) if delta_m is None else delta_m)

    # ------------------------------------------------------------------ construction
    def set_coating(self, delta_m) -> None:
        """New coating thickness per cell (m): the radial network is rebuilt."""
        g = self.cells
        self.delta = np.maximum(np.broadcast_to(np.asarray(delta_m, dtype=float), (g.n,)), _DELTA_MIN).copy()
        kc, rhocp_c = g.coating
        r_ci = g.r_ri - self.delta
        self.r_c = _cyl_r(r_ci, g.r_ri, g.ell, kc)
        self.r_gas = 1.0 / (g.h_gas * 2.0 * math.pi * r_ci * g.ell)
        c = np.stack([_cyl_c(r_ci, g.r_ri, g.ell, rhocp_c), g.c_b1, g.c_b2, self.c_st], axis=1)
        # radial conductances between node centres, and to the two boundaries
        k01 = 1.0 / (self.r_c / 2 + g.r_b1 / 2)
        k12 = 1.0 / (g.r_b1 / 2 + g.r_b2 / 2)
        k23 = 1.0 / (g.r_b2 / 2 + self.r_st / 2)
        self.g_in = 1.0 / (self.r_gas + self.r_c / 2)
        self.g_out = 1.0 / (self.r_st / 2 + g.r_air)
        gm = np.zeros((g.n, 4, 4))
        for i, j, k in ((0, 1, k01), (1, 2, k12), (2, 3, k23)):
            gm[:, i, i] -= k
            gm[:, j, j] -= k
            gm[:, i, j] += k
            gm[:, j, i] += k
        gm[:, 0, 0] -= self.g_in
        gm[:, 3, 3] -= self.g_out
        self._g, self._c = gm, c
        sq = np.sqrt(c)
        lam, vec = np.linalg.eigh(gm / (sq[:, :, None] * sq[:, None, :]))
        if not np.all(lam < 0.0):
            raise ValueError("the wall network must be strictly dissipative")
        self._lam = lam
        self._left = vec / sq[:, :, None]  # C^-1/2 V
        self._right = np.swapaxes(vec, 1, 2) * sq[:, None, :]  # V^T C^1/2
        # axial conductance between cells j and j+1 for each layer, (n-1, 4)
        ka = np.stack([math.pi * (g.r_ri**2 - r_ci**2) * kc, g.ka_b1, g.ka_b2, self._ka_st], axis=1)
        half = (g.ell / 2)[:, None] / ka
        self._g_ax = 1.0 / (half[:-1] + half[1:])

    # ------------------------------------------------------------------ stepping
    def _heat_in(self, t_drv: np.ndarray) -> np.ndarray:
        """Heat into each node from the boundaries and the axial neighbours (W), (n, 4)."""
        f = np.zeros_like(self.T)
        f[:, 0] = self.g_in * t_drv
        f[:, 3] = self.g_out * self.ambient_c
        d = self._g_ax * (self.T[1:] - self.T[:-1])  # from j+1 into j
        f[:-1] += d
        f[1:] -= d
        return f

    def step(self, dt: float, t_drv) -> None:
        """Advance dt seconds with the driving temperature t_drv (n,) held."""
        if not dt > 0.0:
            return
        t_drv = np.broadcast_to(np.asarray(t_drv, dtype=float), (self.cells.n,))
        f = self._heat_in(t_drv)
        x = self._lam * dt
        # y+ = Phi y + Psi C^-1 f,  Phi = L e^{x} R,  Psi C^-1 = L diag(expm1(x)/lam) L^T
        phi_y = np.einsum("nik,nk->ni", self._left, np.exp(x) * np.einsum("nkj,nj->nk", self._right, self.T))
        d = np.expm1(x) / self._lam
        m_f = np.einsum("nik,nk->ni", self._left, d * np.einsum("nji,nj->ni", self._left, f))
        self.T = phi_y + m_f
        self.time_s += dt

    def steady(self, t_drv) -> None:
        """Set T to the whole network's steady state for t_drv (n,) held."""
        n = self.cells.n
        t_drv = np.broadcast_to(np.asarray(t_drv, dtype=float), (n,))
        big = np.zeros((4 * n, 4 * n))
        idx = np.arange(n)[:, None] * 4 + np.arange(4)[None, :]
        big[idx[:, :, None], idx[:, None, :]] = self._g
        for layer in range(4):
            a, b = idx[:-1, layer], idx[1:, layer]
            g = self._g_ax[:, layer]
            big[a, a] -= g
            big[b, b] -= g
            big[a, b] += g
            big[b, a] += g
        rhs = np.zeros((n, 4))
        rhs[:, 0] = self.g_in * t_drv
        rhs[:, 3] = self.g_out * self.ambient_c
        self.T = np.linalg.solve(big, -rhs.reshape(-1)).reshape(n, 4)

    # ------------------------------------------------------------------ truth
    def hot_face(self) -> np.ndarray:
        """The refractory hot face (coating | lining interface), degC per cell."""
        gc, gb = 2.0 / self.r_c, 2.0 / self.cells.r_b1
        return (gc * self.T[:, 0] + gb * self.T[:, 1]) / (gc + gb)

    def q_face(self) -> np.ndarray:
        """Heat crossing the hot face into the lining, W per cell."""
        return (self.T[:, 0] - self.T[:, 1]) / (self.r_c / 2 + self.cells.r_b1 / 2)

    def surface(self) -> np.ndarray:
        """The shell's outer surface, degC per cell (what a scanner sees)."""
        a = self.ambient_c
        r_air = self.cells.r_air
        return a + (self.T[:, 3] - a) * r_air / (self.r_st / 2 + r_air)

    def heat_loss(self) -> np.ndarray:
        """Heat leaving each cell's shell to ambient, W."""
        return self.g_out * (self.T[:, 3] - self.ambient_c)

    def heat_gain(self, t_drv) -> np.ndarray:
        """Heat entering each cell from the gas side, W."""
        return self.g_in * (np.asarray(t_drv, dtype=float) - self.T[:, 0])

    def stored_energy(self) -> float:
        """Heat stored above ambient in the whole wall, J."""
        return float(np.sum(self._c * (self.T - self.ambient_c)))
