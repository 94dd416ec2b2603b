"""The section task's two choices of observer behind one small interface: RISE per section
(the thesis's network of observers, kilnd.algorithms.section_observer) or the network Kalman
filter (kilnd.algorithms.section_kalman), which also gives each estimate's std."""

from __future__ import annotations

import numpy as np

from kilnd.algorithms.kiln_sections import SectionRC
from kilnd.algorithms.section_kalman import NetworkKalman
from kilnd.algorithms.section_observer import SectionObservers
from kilnd.config.sections import Sections

__all__ = ["KalmanSections", "RiseSections", "section_observers"]


class RiseSections:
    ti_std = q_std = None

    def __init__(self, rc: SectionRC, cfg: Sections) -> None:
        g, gq = cfg.ti_observer, cfg.q_observer
        self.obs = SectionObservers(rc, g.k1, g.k2, g.tau_s, gq.k1, gq.k2, gq.tau_s, dt_max=cfg.dt_max_s)

    @property
    def ti_hat(self) -> np.ndarray:
        return self.obs.ti_hat

    @property
    def q_hat(self) -> np.ndarray:
        return self.obs.q_hat

    def reset(self, ts: np.ndarray, ambient: float) -> None:
        self.obs.reset(ts, ambient)

    def step(self, ts: np.ndarray, ambient: float, dt: float, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # A section without a fresh mean runs on its held one (as the lab's slices do).
        return self.obs.step(ts, ambient, dt)


class KalmanSections:
    def __init__(self, rc: SectionRC, cfg: Sections, dt: float, measured: np.ndarray) -> None:
        k = cfg.kalman
        self.kf = NetworkKalman(rc, dt, k.sigma_ts_c, cfg.q_heat(), lining=k.lining, band=k.band, measured=measured)

    @property
    def ti_hat(self) -> np.ndarray:
        return self.kf.ti_hat

    @property
    def q_hat(self) -> np.ndarray:
        return self.kf.q_hat

    @property
    def ti_std(self) -> np.ndarray:
        return self.kf.ti_std

    @property
    def q_std(self) -> np.ndarray:
        return self.kf.q_std

    def reset(self, ts: np.ndarray, ambient: float) -> None:
        self.kf.reset(ts, ambient)

    def step(self, ts: np.ndarray, ambient: float, dt: float, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Without a fresh mean a section is predicted only: its std grows.
        return self.kf.step(ts, ambient, dt, valid=valid)


def section_observers(rc: SectionRC, cfg: Sections, dt: float, measured: np.ndarray) -> RiseSections | KalmanSections:
    """measured: bool (N,), False for a section the scanner cannot see at all."""
    return KalmanSections(rc, cfg, dt, measured) if cfg.method == "kalman" else RiseSections(rc, cfg)
