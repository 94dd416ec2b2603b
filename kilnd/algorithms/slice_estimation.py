"""The least-squares pipeline of the slice parameters (thesis eqs 6-21), one for the thermal task's
online estimation (kilnd.tasks.estimation) and for ``kilnd estimate`` (kilnd.tools.estimate).

Per slice two estimators (least_squares.TwoParameterLeastSquares):

    eq 3:  y = T1, W = [q_w, T2 - T1], theta = [1/C1, 1/(R1 C1)]      (C1, R1)
    eq 4:  y = T2, W = [T1 - T2, T3 - T2], theta = [1/(R1 C2), 1/(R2 C2)]   (C2, R2 with R1 of eq 3)

optionally in scaled coordinates (theta / scale, the regressors times scale: the offline tool's
choice, theta ~ 1; the information measure is the same either way).

Bad samples and gaps, one rule, per slice and per estimator:

- A step needs every input of that estimator usable (finite, quality not bad): T1, T2 and q_w for
  eq 3; T1, T2 and T3 for eq 4. A held value is never used: a flat stretch is data that says
  the derivative was zero.
- A slice steps over the true time since its own last step; the filters take the inputs as
  linear across it (the first-order hold of every step), which is exact for data linear over the
  gap.
- After a gap longer than ``max_gap_s`` (default half the derivative filter's time constant,
  1/(2 beta)) the slice's filters restart at the new sample, as at its first (z := y, W_f := 0),
  keeping theta hat, P and the information. The filters remember about 1/beta of data; the
  straight line across a longer gap would be read as data with a weight growing with its
  length, while a restart costs only the filters' warm-up.
- A slice starts at its first usable sample and steps from the next.

Which parameters the data identify: ``identified(threshold)`` (the online rule: the information
about each parameter's logarithm above a threshold set from the thermocouple noise), or
``residual_report(rel_err, dt)`` (the offline rule: the noise measured as the residual of the
filtered derivative at the final estimate and its correlation time; needs keep_residuals). Either
way C2 and R2 count only once R1 does.
"""

from __future__ import annotations

import numpy as np

from kilnd.algorithms import slice_kernels
from kilnd.algorithms.least_squares import TwoParameterLeastSquares

PARAMS = ("c1", "r1", "c2", "r2")  # the columns of parameters(), excitation(), the reports
_SIGMA_FLOOR = 1e-4  # residual taken as at least this fraction of the regressor terms


class SliceEstimation:
    """Both estimators of N slices; `scale` (N, 4): [1/C1, 1/(R1 C1), 1/(R1 C2), 1/(R2 C2)] that
    theta is measured in (default 1: physical units); theta0 (N, 4) in those units."""

    def __init__(
        self,
        n: int,
        beta: float,
        gamma: float,
        k_ls,
        p0: float,
        theta0,
        scale=None,
        *,
        theta_min: float = 1e-9,
        q_w_held: bool = True,
        max_gap_s: float | None = None,
        keep_residuals: bool = False,
        kernels: bool = False,
    ) -> None:
        self.n = int(n)
        theta0 = np.broadcast_to(np.asarray(theta0, dtype=float), (self.n, 4))
        self._scaled = scale is not None  # (unscaled: no multiplications by one)
        self.scale = np.ones((self.n, 4)) if scale is None else np.broadcast_to(np.asarray(scale, float), (self.n, 4))
        k1, k2 = np.broadcast_to(np.asarray(k_ls, dtype=float), (2,))
        self.ls1 = TwoParameterLeastSquares(
            self.n, beta, gamma, float(k1), p0, theta0[:, :2], theta_min, zoh=(bool(q_w_held), False)
        )
        self.ls2 = TwoParameterLeastSquares(self.n, beta, gamma, float(k2), p0, theta0[:, 2:], theta_min)
        self.max_gap_s = 0.5 / beta if max_gap_s is None else float(max_gap_s)
        self._last = np.full((2, self.n), np.nan)  # time of each estimator's last step (NaN: not started)
        self._counts = np.zeros((3, 2, self.n), dtype=np.int64)  # steps, skipped, restarts
        # The kernels' common steps, once every slice steps together, are not written slice by
        # slice (two rows of counts and two of times a step, at 10 000 slices a fifth of its
        # memory traffic): every slice last stepped at _common_t (NaN: not so), and _unsaved
        # such steps are not in the counts yet. _save() writes them (the properties call it).
        self._common_t = np.nan
        self._unsaved = 0
        self._w = np.zeros((4, self.n))
        self._sync = [False, False]  # every slice of the estimator last stepped at the same time
        self._keep = keep_residuals
        self._hist: tuple[list[tuple], list[tuple]] = ([], [])
        # kernels: a step as slice_kernels.estimation_step (one pass over the slices, the same
        # results); not with keep_residuals (the offline tool's history of every step)
        self.kernels = bool(kernels) and not keep_residuals
        self._scale_c = np.ascontiguousarray(self.scale, dtype=float)
        self._dt0 = np.zeros(2)
        self._c0s = np.zeros((2, 5))
        self._in = np.zeros((4, self.n))
        self._ok = np.zeros((2, self.n), dtype=bool)
        # outputs' (N, 4) arrays are columns of (4, N) rows: a stand-in of that layout when none
        self._no_out = (np.zeros((4, 2)).T, np.zeros((4, 2), dtype=bool).T, np.zeros((4, 2)).T)
        # the common case's kernels take the state row by row (slice_kernels.estimation_rows)
        self._rows = (_rows(self.ls1), _rows(self.ls2))
        self._out_rows: tuple = (None, None)  # (the outputs last given, their rows)

    @property
    def steps(self) -> np.ndarray:
        """(2, N) steps of each estimator and slice."""
        self._save()
        return self._counts[0]

    @property
    def skipped(self) -> np.ndarray:
        """(2, N) samples not used once started (an input not usable)."""
        return self._counts[1]

    @property
    def restarts(self) -> np.ndarray:
        """(2, N) restarts of the filters after a gap."""
        return self._counts[2]

    @property
    def last(self) -> np.ndarray:
        """(2, N) the time of each estimator's last step (NaN: not started)."""
        self._save()
        return self._last

    def _save(self) -> None:
        """The common steps not yet written into the counts and times of each slice."""
        if self._unsaved:
            self._counts[0] += self._unsaved
            self._last.fill(self._common_t)
            self._unsaved = 0

    def step(self, t: float, t1, t2, t3, q_w, ok3, ok4, outputs: tuple | None = None) -> None:
        """Take the samples at time t (s): T1, T2, T3 (degC) and q_w (W) per slice (N,), and
        which slices have the inputs of eq 3 (T1, T2, q_w) and of eq 4 (T1, T2, T3) usable.
        outputs (threshold, info, identified, values): then outputs() into them (with the
        kernels in the same pass over the slices)."""
        if self.kernels:
            self._step_kernel(float(t), t1, t2, t3, q_w, ok3, ok4, outputs)
            return
        self._step_numpy(t, t1, t2, t3, q_w, ok3, ok4)
        if outputs is not None:
            self.outputs(*outputs)

    def _step_numpy(self, t: float, t1, t2, t3, q_w, ok3, ok4) -> None:
        w = self._w
        np.copyto(w[0], q_w)
        np.subtract(t2, t1, out=w[1])
        np.subtract(t1, t2, out=w[2])
        np.subtract(t3, t2, out=w[3])
        if self._scaled:
            w *= self.scale.T
        self._step(0, self.ls1, t, t1, w[0], w[1], np.asarray(ok3, dtype=bool))
        self._step(1, self.ls2, t, t2, w[2], w[3], np.asarray(ok4, dtype=bool))

    def _step(self, k: int, ls: TwoParameterLeastSquares, t: float, y, w1, w2, ok) -> None:
        last = self._last[k]
        if self._sync[k] and ok.all() and t - last[0] <= self.max_gap_s:  # the common case
            ls.update(y, w1, w2, float(t - last[0]))
            self.steps[k] += 1
            if self._keep:
                self._hist[k].append((ls.wf1.copy(), ls.wf2.copy(), ls.a_f.copy(), None))
            last.fill(t)
            return
        started = np.isfinite(last)
        self.skipped[k] += started & ~ok
        elapsed = t - last
        start = ok & (~started | (elapsed > self.max_gap_s))
        self.restarts[k] += start & started
        move = ok & started & ~start
        if start.any():
            ls.reset_filters(y, mask=start, w=(w1, w2))
        if move.any():
            if move.all() and np.all(elapsed == elapsed[0]):
                ls.update(y, w1, w2, float(elapsed[0]))
            else:
                ls.update(y, w1, w2, np.where(move, elapsed, 0.0), mask=move)
            self.steps[k] += move
            if self._keep:
                self._hist[k].append((ls.wf1.copy(), ls.wf2.copy(), ls.a_f.copy(), move))
        last[ok] = t
        self._sync[k] = bool(np.isfinite(last[0]) and np.all(last == last[0]))

    def _step_kernel(self, t: float, t1, t2, t3, q_w, ok3, ok4, outputs) -> None:
        x = [_contiguous(v, self._in[j]) for j, v in enumerate((t1, t2, t3, q_w))]
        ok = [_contiguous(v, self._ok[j]) for j, v in enumerate((ok3, ok4))]
        self._kernel_call(t, x, ok, self.ls1._state, self.ls2._state, self._last, self._counts, outputs=outputs)

    def _kernel_call(self, t, x, ok, s1, s2, last, counts, prev=None, fresh=None, outputs=None) -> None:
        ls1, ls2 = self.ls1, self.ls2
        common = prev is None and self._common_t == self._common_t  # (warm-up: prev given, scratch)
        for k, ls in enumerate((ls1, ls2)):
            self._dt0[k] = dt0 = t - (self._common_t if common else last[k, 0])
            self._c0s[k] = ls.coefficients(dt0)
        if prev is None and not self._scaled and self._all_in_step(t, ok, last, common):
            r1, r2 = self._rows
            slice_kernels.estimation_rows(
                r1, r2, x[0], x[1], x[2], x[3], self._dt0, self._c0s, ls1._par, ls2._par, ls1._zoh[0]
            )
            self._common_t = t
            self._unsaved += 1
            if outputs is not None:
                self.outputs(*outputs)
            return
        if prev is None:  # the slices step each on its own: their counts and times as they are
            self._save()
            self._common_t = np.nan
        p1, p2 = (ls1._prev, ls2._prev) if prev is None else prev
        f1, f2 = (ls1._fresh, ls2._fresh) if fresh is None else fresh
        slice_kernels.estimation_step(
            s1, p1, f1, s2, p2, f2, last, counts, t, x[0], x[1], x[2], x[3], ok[0], ok[1],
            self._scale_c, self._scaled, self.max_gap_s, self._dt0, self._c0s, ls1._par, ls2._par, ls1._zoh[0],
            *((True, float(outputs[0]), *outputs[1:]) if outputs is not None else (False, 0.0, *self._no_out)),
        )  # fmt: skip
        if fresh is None:
            for ls in (ls1, ls2):
                if ls._any_fresh:
                    ls._any_fresh = bool(ls._fresh.any())

    def _all_in_step(self, t: float, ok, last: np.ndarray, common: bool) -> bool:
        """Whether every slice takes the common case (slice_kernels.in_step); with every slice
        last stepped at _common_t, without reading each slice's time."""
        if not common:
            return slice_kernels.in_step(ok[0], ok[1], last, t, self._dt0, self.max_gap_s)
        d1, d2, gap = self._dt0[0], self._dt0[1], self.max_gap_s  # (slice_kernels._common_dt)
        return 0.0 < d1 <= gap and 0.0 < d2 <= gap and bool(ok[0].all()) and bool(ok[1].all())

    def warm_up(self, outputs: tuple | None = None) -> None:
        """Compile the kernels (or load them from numba's cache) on scratch copies of the state
        (and of the step's outputs, if it will be given them: their layout is part of the
        compiled signature): the first step then runs at full speed. Nothing changes."""
        if not self.kernels:
            return
        x = [np.zeros(self.n) for _ in range(4)]
        ok = [np.zeros(self.n, dtype=bool) for _ in range(2)]
        ls1, ls2 = self.ls1, self.ls2
        prev = (ls1._prev.copy(), ls2._prev.copy())
        fresh = (ls1._fresh.copy(), ls2._fresh.copy())
        scratch = None if outputs is None else (0.0, *(a.copy(order="K") for a in outputs[1:]))
        self._kernel_call(
            0.0, x, ok, ls1._state.copy(), ls2._state.copy(), self._last.copy(), self._counts.copy(), prev, fresh,
            scratch,
        )  # fmt: skip
        out = np.zeros((4, self.n)).T
        s1, s2 = ls1._state.copy(), ls2._state.copy()
        slice_kernels.estimation_outputs(s1, s2, self._scale_c, self._scaled, 0.0, out, out > 0.0, out.copy())
        if self._scaled:
            return
        slice_kernels.in_step(ok[0], ok[1], self._last.copy(), 0.0, self._dt0.copy(), self.max_gap_s)
        r1, r2 = (*s1, *ls1._prev.copy()), (*s2, *ls2._prev.copy())
        slice_kernels.estimation_rows(
            r1, r2, x[0], x[1], x[2], x[3], self._dt0.copy(), self._c0s.copy(), ls1._par, ls2._par, ls1._zoh[0]
        )
        info, identified, values = (tuple(a.T.copy()) for a in (out, out > 0.0, out))
        slice_kernels.estimation_outputs_rows(r1, r2, 0.0, info, identified, values)

    def outputs(self, threshold: float, info: np.ndarray, identified: np.ndarray, values: np.ndarray) -> None:
        """excitation(), identified(threshold) and parameters() into info, identified and
        values (each (N, 4)), values NaN where not identified: at once, in one pass with the
        kernels."""
        if self.kernels:
            rows = None if self._scaled else self._output_rows(info, identified, values)
            if rows is not None:
                slice_kernels.estimation_outputs_rows(self._rows[0], self._rows[1], threshold, *rows)
            else:
                slice_kernels.estimation_outputs(
                    self.ls1._state, self.ls2._state, self._scale_c, self._scaled, threshold, info, identified, values
                )
            return
        self.excitation(out=info)
        ok = self.identified(threshold, info=info, out=identified)
        self.parameters(out=values)  # then null where not identified
        if not ok.all():
            if ok.any():
                np.copyto(values, np.nan, where=~ok)
            else:
                values.fill(np.nan)

    def _output_rows(self, *outputs: np.ndarray) -> tuple | None:
        """The rows of outputs (each (N, 4), a parameter's column contiguous, as the thermal
        task's are), kept for the next call with the same arrays; None if not that layout."""
        given, rows = self._out_rows
        if given is None or any(a is not b for a, b in zip(given, outputs)):
            ok = all(a.T.flags.c_contiguous and a.T.dtype == d for a, d in zip(outputs, (float, bool, float)))
            rows = tuple(tuple(a.T) for a in outputs) if ok else None
            self._out_rows = (outputs, rows)
        return rows

    # -- results ----------------------------------------------------------------------------
    def parameters(self, out: np.ndarray | None = None) -> np.ndarray:
        """(N, 4) [C1, R1, C2, R2] at the present estimate (C2, R2 with the R1 of eq 3); into
        `out` (N, 4) if given."""
        out = np.empty((4, self.n)).T if out is None else out
        th1, th2 = self.ls1.theta, self.ls2.theta
        if self._scaled:
            th1, th2 = th1 * self.scale[:, :2], th2 * self.scale[:, 2:]
        np.divide(th1[:, 0], th1[:, 1], out=out[:, 1])  # R1
        np.divide(1.0, th1[:, 0], out=out[:, 0])
        np.multiply(out[:, 1], th2[:, 0], out=out[:, 3])  # R1 theta3 = 1/C2
        np.divide(1.0, out[:, 3], out=out[:, 2])
        out[:, 3] /= th2[:, 1]
        return out

    def excitation(self, out: np.ndarray | None = None) -> np.ndarray:
        """(N, 4) what the data say about the logarithm of each estimator's capacitance and
        resistance: eq 3's [C1, R1], eq 4's [R1 C2, R2 / R1] (least_squares.excitation); into
        `out` (N, 4) if given."""
        out = np.empty((4, self.n)).T if out is None else out
        self.ls1.excitation(out=out[:, :2])
        self.ls2.excitation(out=out[:, 2:])
        return out

    def identified(self, threshold: float, info: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """(N, 4) bool: the information about each parameter above threshold; C2 and R2 only
        once R1 is identified too (they follow from it). `info`: excitation() of the present
        estimate, if at hand; into `out` (N, 4) bool if given."""
        info = self.excitation() if info is None else info
        out = np.empty((4, self.n), dtype=bool).T if out is None else out
        np.greater(info, threshold, out=out)
        out[:, 2] &= out[:, 1]
        out[:, 3] &= out[:, 1]
        return out

    def residual_report(self, rel_err: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(identified (N, 4), relative standard error (N, 4)) from the residual of the filtered
        derivative at the final estimate over the whole run (needs keep_residuals): noise
        sigma^2 t_corr against the information. C2 and R2 need R1 (their errors add in
        quadrature) and count as identified only below rel_err."""
        if not self._keep:
            raise ValueError("residual_report needs keep_residuals=True")
        parts = [self._identify(ls, self._hist[k], rel_err, dt) for k, ls in enumerate((self.ls1, self.ls2))]
        (id1, se1), (id2, se2) = parts
        se_c2 = np.hypot(se2[:, 0], se1[:, 1])
        se_r2 = np.hypot(se2[:, 1], se1[:, 1])
        ok_c2 = id2[:, 0] & id1[:, 1] & (se_c2 < rel_err)
        ok_r2 = id2[:, 1] & id1[:, 1] & (se_r2 < rel_err)
        identified = np.stack([id1[:, 0], id1[:, 1], ok_c2, ok_r2], axis=1)
        return identified, np.stack([se1[:, 0], se1[:, 1], se_c2, se_r2], axis=1)

    def _identify(self, ls, hist, rel_err, dt) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        if not hist:
            return np.zeros((n, 2), dtype=bool), np.full((n, 2), np.inf)
        wf1, wf2, af = (np.stack([h[j] for h in hist]) for j in range(3))  # (steps, N)
        every = np.ones(n, dtype=bool)
        moved = np.stack([every if h[3] is None else h[3] for h in hist])
        th = ls.theta
        terms1, terms2 = wf1 * th[:, 0], wf2 * th[:, 1]
        resid = terms1 + terms2 - af
        noise = np.full(n, np.nan)
        for i in range(n):
            r = resid[moved[:, i], i]
            if r.size == 0:
                continue
            sigma = np.sqrt(np.mean(r**2))
            floor = _SIGMA_FLOOR * np.sqrt(np.mean(terms1[moved[:, i], i] ** 2 + terms2[moved[:, i], i] ** 2))
            noise[i] = max(sigma, floor) ** 2 * corr_time(r, dt)  # (a_f units)^2 s
        info = ls.excitation()
        with np.errstate(divide="ignore", invalid="ignore"):
            rel_se = np.where(np.isfinite(noise)[:, None], np.sqrt(noise[:, None] / info), np.inf)
            identified = np.isfinite(noise)[:, None] & (info > (noise / rel_err**2)[:, None])
        return identified, rel_se


def _rows(ls: TwoParameterLeastSquares) -> tuple[np.ndarray, ...]:
    """An estimator's state rows (slice_kernels.LS_ROWS) then its previous sample's (3), each a
    1-D view: what the row kernels take."""
    return (*ls._state, *ls._prev)


def _contiguous(x, buf: np.ndarray) -> np.ndarray:
    """x as a C-contiguous array of buf's dtype: itself, or copied into buf (a kernel takes one
    layout, and no allocation per step)."""
    if isinstance(x, np.ndarray) and x.dtype == buf.dtype and x.flags.c_contiguous:
        return x
    np.copyto(buf, x)
    return buf


def corr_time(r: np.ndarray, dt: float) -> float:
    """Integrated autocorrelation time of a residual series (>= dt), summed to the first lag
    where the autocorrelation drops below 0.05."""
    r = r - r.mean()
    n = len(r)
    var = float(r @ r) / n if n else 0.0
    if n < 4 or var <= 0.0:
        return dt
    spec = np.fft.rfft(r, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[: n // 4] / (var * n)
    below = np.nonzero(acf < 0.05)[0]
    k = int(below[0]) if below.size else len(acf)
    return dt * max(1.0, 1.0 + 2.0 * float(acf[1:k].sum()))
