"""Online estimation of the slice parameters in the thermal task (thesis eqs 6-21).

For each slice with a validation thermocouple T1: ThermalLeastSquares gives C1 and R1 from eq 3,
then Layer2LeastSquares gives C2 and R2 from eq 4 (with R1 from the first once identified, the
configured R1 before). Each parameter is published with the information the data carries about
it (`excitation`) and only as a number once that information passes the threshold; until then
its value is null and its quality bad, so no one reads a parameter the data does not excite.
"""

from __future__ import annotations

import numpy as np

from kilnd.algorithms.least_squares import Layer2LeastSquares, ThermalLeastSquares
from kilnd.algorithms.profile import Profile
from kilnd.algorithms.rc_model import SliceRC
from kilnd.config.process import Burner
from kilnd.config.thermal import Estimator, Slice

PARAMS = (("c1_hat", "J/K"), ("r1_hat", "K/W"), ("c2_hat", "J/K"), ("r2_hat", "K/W"))


class OnlineEstimation:
    def __init__(
        self, e: Estimator, slices: list[Slice], burner: Burner, rc: SliceRC, slices_with_t1: list[int]
    ) -> None:
        self.idx = np.array(slices_with_t1, dtype=int)  # 0-based slice indices
        n = len(self.idx)
        self.q_source = e.q_source
        shares = np.array([s.heat_share for s in slices], dtype=float)
        self.share = (shares / shares.sum())[self.idx]
        self.wall = burner.wall_fraction * burner.heating_value_w_per_unit  # W per flow unit
        self.profile = Profile(e.q_profile) if e.q_source == "profile" and e.q_profile else None
        r1, c1, r2, c2 = (getattr(rc, k)[self.idx] for k in ("r1", "c1", "r2", "c2"))
        self.r1_cfg = r1
        self.ls1 = ThermalLeastSquares(n, e.beta, e.gamma, e.k_ls, e.p0, np.stack([1.0 / c1, 1.0 / (r1 * c1)], axis=1))
        self.ls2 = Layer2LeastSquares(
            n, e.beta, e.gamma, e.k_ls, e.p0, np.stack([1.0 / (r1 * c2), 1.0 / (r2 * c2)], axis=1), r1=r1
        )
        # Residual noise of the filtered derivative ~ sigma * beta over a correlation time 1/beta.
        self.threshold = (e.sigma_tc_c**2) * e.beta / e.rel_err**2
        self._started = False
        self._t0 = 0.0
        self.values = np.full((n, 4), np.nan)
        self.info = np.zeros((n, 4))

    def heat(self, t: float, fuel_flow: float) -> np.ndarray:
        """The heat rate into each estimated slice's wall, W, from the configured source."""
        total = self.profile.value(t - self._t0) if self.profile is not None else fuel_flow * self.wall
        return total * self.share

    def step(self, t: float, t1: np.ndarray, t2: np.ndarray, t3: np.ndarray, fuel_flow: float, dt: float) -> None:
        """A step from every slice's T1, T2, T3 (N,): the estimated slices' are taken."""
        self.step_estimated(t, t1[self.idx], t2[self.idx], t3[self.idx], fuel_flow, dt)

    def step_estimated(
        self, t: float, t1: np.ndarray, t2: np.ndarray, t3: np.ndarray, fuel_flow: float, dt: float
    ) -> None:
        """A step from the estimated slices' T1, T2, T3 only (in the order of ``idx``)."""
        if not self._started:
            self.ls1.reset(t1)
            self.ls2.reset(t2)
            self._t0, self._started = t, True
            return
        ls1, ls2, values, info = self.ls1, self.ls2, self.values, self.info
        ls1.step(t1, t2, self.heat(t, fuel_flow), dt)
        e1 = ls1.excitation()
        ok1 = e1 > self.threshold
        ls2.r1 = np.where(ok1[:, 1], ls1.r1_hat, self.r1_cfg)
        ls2.step(t1, t2, t3, dt)
        e2 = ls2.excitation()
        # C2 and R2 follow from R1: published only once R1 is identified too.
        ok2 = (e2 > self.threshold) & ok1[:, 1:2]
        nan = np.nan
        np.copyto(values[:, 0], np.where(ok1[:, 0], ls1.c1_hat, nan))
        np.copyto(values[:, 1], np.where(ok1[:, 1], ls1.r1_hat, nan))
        np.copyto(values[:, 2], np.where(ok2[:, 0], ls2.c2_hat, nan))
        np.copyto(values[:, 3], np.where(ok2[:, 1], ls2.r2_hat, nan))
        info[:, :2] = e1
        info[:, 2:] = e2
