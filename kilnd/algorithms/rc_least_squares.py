"""The two-parameter estimator of least_squares.py on the slice models (thesis eqs 3 and 4):
ThermalLeastSquares for C1, R1 from T1, T2 and q_w; Layer2LeastSquares for C2, R2 from T1, T2,
T3 (with R1). The online and offline pipelines use slice_estimation.SliceEstimation instead."""

from __future__ import annotations

import numpy as np

from kilnd.algorithms.least_squares import TwoParameterLeastSquares


class ThermalLeastSquares(TwoParameterLeastSquares):
    """C1, R1 of each slice from T1, T2 and q_w (eq 3); columns of theta: [1/C1, 1/(R1 C1)].

    q_w_held=True (default): the q_w passed to step() was applied over the step just ended (as
    with ThermalPlant.step(dt, q_w)); False: q_w is a sample at the same instant as T1, T2.
    """

    def __init__(self, n, beta, gamma, k_ls, p0, theta0, theta_min=1e-9, q_w_held=True, **kwargs) -> None:
        kwargs.setdefault("zoh", (bool(q_w_held), False))
        super().__init__(n, beta, gamma, k_ls, p0, theta0, theta_min, **kwargs)
        self._w2 = np.zeros(self.n)

    def step(self, t1: np.ndarray, t2: np.ndarray, q_w: np.ndarray, dt: float) -> np.ndarray:
        np.subtract(t2, t1, out=self._w2)
        return self.update(t1, q_w, self._w2, dt)

    @property
    def c1_hat(self) -> np.ndarray:
        return 1.0 / self.theta[:, 0]

    @property
    def r1_hat(self) -> np.ndarray:
        return self.theta[:, 0] / self.theta[:, 1]


class Layer2LeastSquares(TwoParameterLeastSquares):
    """C2, R2 from T1, T2, T3 (eq 4); theta = [1/(R1 C2), 1/(R2 C2)].  C2 and R2 need R1 (set
    ``r1``, e.g. from ThermalLeastSquares.r1_hat); their ratio R2/R1 = theta1/theta2 does not."""

    def __init__(self, n, beta, gamma, k_ls, p0, theta0, theta_min=1e-9, r1=None, **kwargs) -> None:
        super().__init__(n, beta, gamma, k_ls, p0, theta0, theta_min, **kwargs)
        self.r1 = None if r1 is None else np.broadcast_to(np.asarray(r1, float), (self.n,)).copy()
        self._w1 = np.zeros(self.n)
        self._w2 = np.zeros(self.n)

    def step(self, t1: np.ndarray, t2: np.ndarray, t3: np.ndarray, dt: float) -> np.ndarray:
        np.subtract(t1, t2, out=self._w1)
        np.subtract(t3, t2, out=self._w2)
        return self.update(t2, self._w1, self._w2, dt)

    @property
    def r2_over_r1(self) -> np.ndarray:
        return self.theta[:, 0] / self.theta[:, 1]

    @property
    def c2_hat(self) -> np.ndarray:
        return 1.0 / (self._need_r1() * self.theta[:, 0])

    @property
    def r2_hat(self) -> np.ndarray:
        return self._need_r1() * self.r2_over_r1

    def _need_r1(self) -> np.ndarray:
        if self.r1 is None:
            raise ValueError("Layer2LeastSquares.r1 is not set: C2 and R2 need R1")
        return self.r1
