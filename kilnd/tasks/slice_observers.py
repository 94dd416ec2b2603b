"""The thermal task's two choices of virtual sensor behind one small interface: the thesis's
RISE observers (T1 hat from eq 4, q hat from eq 3 fed by T1 hat) or one Kalman filter per slice
that gives both with their standard deviations. Vectorised over the slices.

Bad inputs: `step(x, dt, ok)` is called every cycle with the cycle's dt and, per input, which
slices have it good (and are running). A slice without its T2 or T3 (Kalman: or T4) is frozen
(RISE; bridged over the true elapsed time when its inputs are back) or predicted only (Kalman:
its std grows). When each is as good as it normally is again: `converged()` (Kalman, from its
std) or, for RISE, `convergence_t1` / `convergence_q` seconds after a long gap (the task times
it)."""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.rise_slices import RiseSliceObservers
from kilnd.algorithms.slice_kalman import SliceKalman
from kilnd.config.thermal import Thermal

# A Kalman estimate is good once what is left of a start or a gap is at most half its normal
# error: std^2 <= std_ss^2 + (std_ss / 2)^2, i.e. std <= sqrt(1.25) std_ss.
STD_GOOD = math.sqrt(1.25)


class RiseSlices:
    """The RISE observers; a slice with a bad input is frozen and, when its inputs return,
    integrated over the time it was blind (kilnd.algorithms.rise_slices)."""

    inputs = ("t2", "t3")  # T4 does not enter the RISE observers
    t1_std = q_std = None

    def __init__(self, rc: SliceRC, cfg: Thermal, dt: float, kernels: bool = False) -> None:
        g1, gq = cfg.observer_gains(rc, dt)  # as configured, or derived per slice
        self.rc = rc
        self.obs = RiseSliceObservers(
            rc, (g1.k1, g1.k2, g1.tau), (gq.k1, gq.k2, gq.tau), dt, filter_rad_s=g1.filter_rad_s, kernels=kernels
        )

    def warm_up(self) -> None:
        self.obs.warm_up()

    @property
    def convergence_t1(self) -> np.ndarray:
        return self.obs.convergence_t1

    @property
    def convergence_q(self) -> np.ndarray:
        return self.obs.convergence_q

    @property
    def restarted(self) -> np.ndarray:
        return self.obs.restarted

    def converged(self) -> tuple[np.ndarray, np.ndarray] | None:
        return None  # no measure of its own: the task times the convergence

    def reset(self, x: dict[str, np.ndarray], mask: np.ndarray) -> None:
        self.obs.reset(x["t2"], x["t3"], mask=mask)

    def set_gains(self, observer: str, **gains: float) -> None:
        self.obs.set_gains(observer, **gains)

    def step(self, x: dict[str, np.ndarray], dt: float, ok: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return self.obs.step(x["t2"], x["t3"], dt, ok["t2"] & ok["t3"])


class KalmanSlices:
    inputs = ("t2", "t3", "t4")

    def __init__(self, rc: SliceRC, cfg: Thermal, dt: float, kernels: bool = False) -> None:
        k = cfg.kalman
        assert k is not None  # method = "kalman" requires the table (validated)
        self.kf = SliceKalman(
            rc, dt, k.sigma_tc_c, model=k.model, q_t1=k.q_t1, q_rate=k.q_rate, q_heat=k.q_heat, kernels=kernels
        )

    def warm_up(self) -> None:
        self.kf.warm_up()

    @property
    def t1_std(self) -> np.ndarray:
        return self.kf.t1_std

    @property
    def q_std(self) -> np.ndarray:
        return self.kf.q_std

    def converged(self) -> tuple[np.ndarray, np.ndarray]:
        """(T1 hat, q hat) each as sure as it normally is: its std within STD_GOOD times the
        steady-state std (the filter's normal error). After a start or a gap the std says when
        that is."""
        kf = self.kf
        return kf.t1_std <= STD_GOOD * kf.steady_t1_std, kf.q_std <= STD_GOOD * kf.steady_q_std

    def reset(self, x: dict[str, np.ndarray], mask: np.ndarray) -> None:
        self.kf.reset(x["t2"], x["t3"], x["t4"], mask=mask)

    def step(self, x: dict[str, np.ndarray], dt: float, ok: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        # A slice with a held (bad) input is predicted only: its std grows honestly. A good T4
        # still drives the prediction while T2 or T3 is lost.
        valid = ok["t2"] & ok["t3"] & ok["t4"]
        return self.kf.step(x["t2"], x["t3"], x["t4"], dt, valid=valid, input_valid=ok["t4"])


def slice_observers(rc: SliceRC, cfg: Thermal, dt: float, kernels: bool = False) -> RiseSlices | KalmanSlices:
    return KalmanSlices(rc, cfg, dt, kernels) if cfg.method == "kalman" else RiseSlices(rc, cfg, dt, kernels)
