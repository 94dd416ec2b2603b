"""Online estimation of the slice parameters in the thermal task (thesis eqs 6-21).

For each slice with a validation thermocouple T1, the least-squares pipeline of
kilnd.algorithms.slice_estimation (shared with ``kilnd estimate``): C1 and R1 from eq 3, C2 and R2
from eq 4 with the R1 of eq 3. Its rule for bad samples and gaps is the pipeline's: a slice steps
only with every input of an estimator usable (not bad; T1, T2 and the heat rate for eq 3, T1, T2
and T3 for eq 4), over the true time since its last step, and its filters restart (keeping the
estimate) after a gap longer than half the derivative filter's time constant. Each parameter is
published with the information the data carries about it (`excitation`) and only as a number once
that information passes the threshold; until then its value is null and its quality bad, so no one
reads a parameter the data does not excite.
"""

from __future__ import annotations

import numpy as np

from kilnd.algorithms.profile import Profile
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.slice_estimation import SliceEstimation
from kilnd.config.process import Burner
from kilnd.config.thermal import Estimator, Slice

PARAMS = (("c1_hat", "J/K"), ("r1_hat", "K/W"), ("c2_hat", "J/K"), ("r2_hat", "K/W"))


class OnlineEstimation:
    def __init__(
        self,
        e: Estimator,
        slices: list[Slice],
        burner: Burner,
        rc: SliceRC,
        slices_with_t1: list[int],
        kernels: bool = False,
    ) -> None:
        self.idx = np.array(slices_with_t1, dtype=int)  # 0-based slice indices
        n = len(self.idx)
        self.q_source = e.q_source
        shares = np.array([s.heat_share for s in slices], dtype=float)
        self.share = (shares / shares.sum())[self.idx]
        self.wall = burner.wall_fraction * burner.heating_value_w_per_unit  # W per flow unit
        self.profile = Profile(e.q_profile) if e.q_source == "profile" and e.q_profile else None
        r1, c1, r2, c2 = (getattr(rc, k)[self.idx] for k in ("r1", "c1", "r2", "c2"))
        theta0 = np.stack([1.0 / c1, 1.0 / (r1 * c1), 1.0 / (r1 * c2), 1.0 / (r2 * c2)], axis=1)
        self.ls = SliceEstimation(n, e.beta, e.gamma, e.k_ls, e.p0, theta0, kernels=kernels)
        # Residual noise of the filtered derivative ~ sigma * beta over a correlation time 1/beta.
        self.threshold = (e.sigma_tc_c**2) * e.beta / e.rel_err**2
        self._t0: float | None = None
        # (N, 4) each, updated in place every step (columns contiguous: views of (4, N) rows).
        self.values = np.full((4, n), np.nan).T
        self.info = np.zeros((4, n)).T
        self._identified = np.zeros((4, n), dtype=bool).T
        self._heat = np.zeros(n)

    def heat(self, t: float, fuel_flow: float) -> np.ndarray:
        """The heat rate into each estimated slice's wall, W, from the configured source
        (internal array, overwritten by the next call)."""
        t0 = t if self._t0 is None else self._t0
        total = self.profile.value(t - t0) if self.profile is not None else fuel_flow * self.wall
        return np.multiply(total, self.share, out=self._heat)

    def warm_up(self) -> None:
        self.ls.warm_up((self.threshold, self.info, self._identified, self.values))

    @property
    def needs_fuel(self) -> bool:
        return self.profile is None

    def step(self, t: float, t1: np.ndarray, t2: np.ndarray, t3: np.ndarray, fuel_flow: float, ok3, ok4) -> None:
        """Samples of the estimated slices (in the order of ``idx``) at time t; ok3 / ok4 bool:
        the slice's inputs of eq 3 (T1, T2 and the heat rate) / of eq 4 (T1, T2, T3) are usable."""
        if self._t0 is None:
            self._t0 = t
        ls = self.ls
        ls.step(t, t1, t2, t3, self.heat(t, fuel_flow), ok3, ok4)
        ls.outputs(self.threshold, self.info, self._identified, self.values)
