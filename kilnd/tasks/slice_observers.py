"""The thermal task's two choices of virtual sensor behind one small interface: the thesis's
RISE observers (T1 hat from eq 4, q hat from eq 3 fed by T1 hat) or one Kalman filter per slice
that gives both with their standard deviations. Vectorised over the slices."""

from __future__ import annotations

import numpy as np

from kilnd.algorithms.gains import OutputFilter
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.slice_kalman import SliceKalman
from kilnd.algorithms.thermal_observer import HeatRateObserver, T1Observer
from kilnd.config.thermal import Thermal


class RiseSlices:
    inputs = ("t2", "t3")  # T4 does not enter the RISE observers
    t1_std = q_std = None

    def __init__(self, rc: SliceRC, cfg: Thermal, dt: float) -> None:
        g1, gq = cfg.observer_gains(rc, dt)  # as configured, or derived per slice
        self.rc = rc
        self.t1 = T1Observer(rc, g1.k1, g1.k2, g1.tau)
        # Our addition to the thesis's observer (outside its loop): a low-pass on T1 hat where
        # the gains set one (filter_rad_s > 0; the derived defaults of a slow slice do).
        self.t1_filter = OutputFilter(g1.filter_rad_s)
        self.q = HeatRateObserver(rc, gq.k1, gq.k2, gq.tau)

    def reset(self, x: dict[str, np.ndarray], mask: np.ndarray) -> None:
        # Start from the quasi-steady profile: the heat crossing R2 also crossed R1, so
        # T1 ~ T2 + R1 (T2 - T3)/R2 and q_w ~ (T2 - T3)/R2.
        t2, t3 = x["t2"], x["t3"]
        q0 = (t2 - t3) / self.rc.r2
        self.t1.reset(t2 + self.rc.r1 * q0, t2, mask=mask)
        self.t1_filter.reset(self.t1.t1_hat, mask=mask)
        self.q.reset(q0, self.t1_filter.y, mask=mask)

    def step(self, x: dict[str, np.ndarray], dt: float, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t1_hat = self.t1_filter.step(self.t1.step(x["t2"], x["t3"], dt), dt)
        return t1_hat, self.q.step(t1_hat, x["t2"], dt)


class KalmanSlices:
    inputs = ("t2", "t3", "t4")

    def __init__(self, rc: SliceRC, cfg: Thermal, dt: float) -> None:
        k = cfg.kalman
        assert k is not None  # method = "kalman" requires the table (validated)
        self.kf = SliceKalman(rc, dt, k.sigma_tc_c, model=k.model, q_t1=k.q_t1, q_rate=k.q_rate, q_heat=k.q_heat)

    @property
    def t1_std(self) -> np.ndarray:
        return self.kf.t1_std

    @property
    def q_std(self) -> np.ndarray:
        return self.kf.q_std

    def reset(self, x: dict[str, np.ndarray], mask: np.ndarray) -> None:
        self.kf.reset(x["t2"], x["t3"], x["t4"], mask=mask)

    def step(self, x: dict[str, np.ndarray], dt: float, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # A slice with a held (bad) input is predicted only: its std grows honestly.
        return self.kf.step(x["t2"], x["t3"], x["t4"], dt, valid=valid)


def slice_observers(rc: SliceRC, cfg: Thermal, dt: float) -> RiseSlices | KalmanSlices:
    return KalmanSlices(rc, cfg, dt) if cfg.method == "kalman" else RiseSlices(rc, cfg, dt)
