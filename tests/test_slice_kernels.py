"""The per-slice kernels (kilnd.algorithms.slice_kernels, rise_kernels, kalman_kernels) against
the numpy path they replace, bit for bit (the Kalman step to rounding), on runs that take every
branch: masks and per-channel steps, restarts after gaps, bridges, projection onto theta_min, the
P clip, NaN inputs, a change of gains; and that the common cycle runs on the row kernels. Each
test runs with the kernels as plain Python (what they are without numba) and, where numba is
installed, compiled; the thermal task with thermal.kernels "numpy" against "compiled"."""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
import pytest

from kilnd.algorithms import jit, kalman_kernels, rise_kernels, slice_kernels
from kilnd.algorithms.least_squares import TwoParameterLeastSquares
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.rise_slices import RiseSliceObservers
from kilnd.algorithms.slice_estimation import SliceEstimation
from kilnd.algorithms.slice_kalman import SliceKalman
from kilnd.config import ConfigError, load_config, parse_config
from kilnd.tasks import thermal_kernels

sys.path.insert(0, str(Path(__file__).parent))
from test_slice_estimation_reference import samples_with_dropouts
from test_thermal_fast_path import _task

pytestmark = pytest.mark.unit

SK = (slice_kernels.__name__, rise_kernels.__name__, kalman_kernels.__name__)  # (not the simulated drive's)
TK = thermal_kernels.__name__  # the thermal task's bookkeeping
MODES = ["python", pytest.param("compiled", marks=pytest.mark.skipif(not jit.ENABLED, reason=jit.off_reason()))]
THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)


@pytest.fixture(params=MODES)
def kernels(request):
    """The kernels as Python functions or compiled, for one test."""
    if request.param == "compiled":
        jit.compile_kernels(*SK)
    else:
        jit.python_kernels(*SK)
    yield request.param
    jit.python_kernels(*SK)


def same(a, b) -> bool:
    return np.array_equal(a, b, equal_nan=True)


def count_calls(monkeypatch, module, *names: str) -> dict[str, int]:
    """Calls of these kernels of module from now on (each still runs as it is now: Python or
    compiled)."""
    calls = dict.fromkeys(names, 0)
    for name in names:
        fn = getattr(module, name)

        def counted(*args, _fn=fn, _name=name):
            calls[_name] += 1
            return _fn(*args)

        monkeypatch.setattr(module, name, counted)
    return calls


def test_least_squares_update_matches_numpy(kernels):
    rng = np.random.default_rng(1)
    n = 40

    def make(k):
        return TwoParameterLeastSquares(
            n, 0.05, 0.0, 20.0, 10.0, [0.5, 0.2], theta_min=0.1, zoh=(True, False), forgetting=1e-3,
            info_window=100.0, kernels=k,
        )  # fmt: skip

    a, b = make(False), make(True)
    projected = clipped = 0
    for step in range(600):
        y, w1 = rng.normal(size=n), 3.0 * rng.normal(size=n)
        # half the channels with large collinear regressors: P goes near singular and is clipped
        w1 = np.where(np.arange(n) < n // 2, 1e6 * w1, w1)
        w2 = np.where(np.arange(n) < n // 2, 0.5 * w1, rng.normal(size=n))
        if step == 300:
            y[n - 3] = np.nan  # a NaN input spreads through its channel, not beyond
        if step % 7 == 3:
            mask, dt = rng.random(n) < 0.6, rng.choice([0.0, 1.0, 2.5], size=n)
            for e in (a, b):
                e.update(y, w1, w2, dt, mask=mask)
        elif step % 11 == 5:
            mask = rng.random(n) < 0.3
            for e in (a, b):
                e.reset_filters(y, mask=mask)
        else:
            for e in (a, b):
                e.update(y, w1, w2, 1.0)
        assert same(a._state, b._state) and same(a._prev, b._prev) and same(a._fresh, b._fresh), step
        projected += int(np.sum(a._theta_rows == 0.1))
        clipped += int(np.sum(a.p12 * a.p12 >= a.p11 * a.p22 * (1.0 - 1e-11) - 1e-290))
    assert projected and clipped  # both branches were taken
    assert np.isnan(a.theta[n - 3]).all() and np.isfinite(np.delete(a.theta, n - 3, axis=0)).all()


@pytest.mark.parametrize(
    ("scaled", "q_w_held", "seed", "theta_min"), [(False, True, 1, 1e-9), (True, False, 2, 0.9), (False, True, 3, 0.4)]
)
def test_estimation_step_matches_numpy(kernels, scaled, q_w_held, seed, theta_min, monkeypatch):
    n = 6
    samples, rc = samples_with_dropouts(n, 60.0, 0.1, seed)
    truth = np.stack([1.0 / rc.c1, 1.0 / (rc.r1 * rc.c1), 1.0 / (rc.r1 * rc.c2), 1.0 / (rc.r2 * rc.c2)], axis=1)
    scale = truth * 1.3 if scaled else None
    theta0 = truth / (1.0 if scale is None else scale) * 2.0
    kw = dict(q_w_held=q_w_held, theta_min=theta_min)
    a, b = (SliceEstimation(n, 2.0, 1.0, (1.0, 3.0), 1.0, theta0, scale, kernels=k, **kw) for k in (False, True))
    b.warm_up()  # on scratch copies: changes nothing
    assert same(a.ls1._state, b.ls1._state) and same(a.last, b.last)
    calls = count_calls(monkeypatch, slice_kernels, "estimation_rows", "estimation_step", "estimation_outputs_rows")
    for t, t1, t2, t3, q, ok3, ok4 in samples:
        outs = []
        for e in (a, b):
            e.step(t, t1, t2, t3, q, ok3, ok4)
            out = (np.zeros((4, n)).T, np.zeros((4, n), dtype=bool).T, np.zeros((4, n)).T)
            e.outputs(1e-3, *out)
            outs.append(out)
        for x, y in zip(*outs):
            assert same(x, y)
        for k in ("ls1", "ls2"):
            sa, sb = getattr(a, k), getattr(b, k)
            assert same(sa._state, sb._state) and same(sa._prev, sb._prev)
        assert same(a.steps, b.steps) and same(a._counts, b._counts) and same(a.last, b.last)  # (steps: saved)
    assert a.restarts.sum() > 0 and a.skipped.sum() > 0  # gaps and bad samples were taken
    # the slices' common case on the state's rows, unless theta is scaled: every cycle where all
    # slices step after a cycle where all stepped (within the gap); the rest slice by slice
    every = [bool(np.all(ok3) and np.all(ok4)) for *_, ok3, ok4 in samples]
    times = [s[0] for s in samples]
    together = sum(every[j] and every[j - 1] and times[j] - times[j - 1] <= a.max_gap_s for j in range(1, len(samples)))
    assert together > 100 and calls["estimation_rows"] == (0 if scaled else together)
    assert calls["estimation_step"] > 0
    assert (calls["estimation_outputs_rows"] == len(samples)) != scaled
    assert (theta_min > 1e-9) == bool(np.any(a.ls1._theta_rows == theta_min) or np.any(a.ls2._theta_rows == theta_min))


@pytest.mark.parametrize("filtered, shared", [(False, True), (True, True), (True, False)])
def test_rise_step_matches_numpy(kernels, filtered, shared, monkeypatch):
    rng = np.random.default_rng(3)
    n = 8
    rc = SliceRC.from_values([{k: v * rng.uniform(0.7, 1.3) for k, v in THESIS.items()} for _ in range(n)])
    filt = np.where(np.arange(n) % 2, 0.5, 0.0) if filtered else 0.0  # (some slices without a filter)
    k1 = 1.0 if shared else np.linspace(0.8, 1.2, n)  # (gains of every slice alike, or each its own)
    a, b = (
        RiseSliceObservers(rc, (k1, 0.1, 2.0), (1.0, 0.05, 2.0), 0.1, filter_rad_s=filt, kernels=k)
        for k in (False, True)
    )
    b.warm_up()
    t2, t3 = 300 + rng.normal(size=n), 200 + rng.normal(size=n)
    for o in (a, b):
        o.reset(t2, t3)
    blind = np.zeros(n, dtype=int)
    restarts = bridged = 0
    calls = count_calls(monkeypatch, rise_kernels, "rise_rows", "rise_rows_shared", "rise_step")
    for step in range(3000):
        t2 = 300 + 10 * np.sin(step / 50 + np.arange(n)) + 0.1 * rng.normal(size=n)
        t3 = 200 + 5 * np.cos(step / 70) + 0.1 * rng.normal(size=n)
        if step % 97 == 0:  # a slice blind for 1 cycle, a bridged gap, or a restart
            blind[rng.integers(n)] = rng.choice([1, 3, 30, 400])
        moving = blind == 0
        blind = np.maximum(blind - 1, 0)
        if step == 1500:
            t2[2] = np.nan
        if step in (1000, 2000):  # new gains: at 1000 the same for every slice, at 2000 each its own
            for o in (a, b):
                o.set_gains("t1", k1=0.8 if step == 1000 else np.linspace(0.7, 0.9, n))
        for o in (a, b):
            o.step(t2, t3, 0.1, moving)
        for name in ("_state", "_prev", "_primed", "_pending", "restarted", "gap"):
            assert same(getattr(a, name), getattr(b, name)), (step, name)
        restarts += int(a.restarted.sum())
        bridged += int(np.sum(moving & (a.gap > a.substep * 1.5)))
    assert restarts and bridged
    # every slice over dt: on the rows, the gains as one value while every slice has the same
    # (from step 1000 to 2000 in either case)
    assert calls["rise_rows_shared"] > 100 and calls["rise_rows"] > 100 and calls["rise_step"] > 0
    assert np.isnan(a.t1_hat[2]) and np.isfinite(np.delete(a.t1_hat, 2)).all()


@pytest.mark.parametrize("model", ["heat_random_walk", "integrated_random_walk", "random_walk"])
def test_kalman_steady_step_matches_numpy(kernels, model, monkeypatch):
    rng = np.random.default_rng(4)
    n = 7
    rc = SliceRC.from_values([THESIS] * n)  # one model for all: the steady step's shared case
    kw = dict(model=model, q_heat=3.0, q_rate=1e-4, q_t1=1e-2)
    a, b = (SliceKalman(rc, 1.0, 0.5, **kw, kernels=k) for k in (False, True))
    assert b.kernels == (model != "random_walk")  # (a four-entry state)
    b.warm_up()
    calls = count_calls(monkeypatch, kalman_kernels, "steady_rows")
    t2, t3, t4 = 300 + rng.normal(size=n), 200 + rng.normal(size=n), 25 + rng.normal(size=n)
    for f in (a, b):
        f.reset(t2, t3, t4)
        f._p[:] = f._cur.p_filt  # (straight to the steady state: the step under test)
        f.at_steady_state[:] = True
    for step in range(400):
        t2 = 300 + 10 * np.sin(step / 30 + np.arange(n)) + 0.5 * rng.normal(size=n)
        t3 = 200 + 5 * np.cos(step / 40) + 0.5 * rng.normal(size=n)
        t4 = 25 + 0.5 * rng.normal(size=n)
        out = [f.step(t2, t3, t4, 1.0) for f in (a, b)]
        for x, y in zip(*out):
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-9)  # (numpy's products: BLAS's order)
        for name in ("t2_hat", "t3_hat", "_u_prev"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-12, atol=1e-9)
    assert calls["steady_rows"] == (400 if b.kernels else 0)
    assert np.ptp(a.q_hat) > 1.0  # (the slices differ: not one value broadcast)


def _cfg(n: int, kernels: str, method: str = "rise"):
    raw = load_config(None).model_dump()
    tmpl = raw["thermal"]["slices"][0]
    raw["thermal"]["slices"] = [copy.deepcopy(tmpl) for _ in range(n)]
    for k, s in enumerate(raw["thermal"]["slices"]):
        for j, node in enumerate(("t1", "t2", "t3", "t4")):
            s[node] = dict(s[node], channel=f"AIN{1000 + 4 * k + j}")
    for p in raw["pyrometers"]:
        p["slice"] = min(p["slice"], n)
    if method == "kalman":
        raw["thermal"]["method"] = "kalman"
        raw["thermal"]["kalman"] = {"q_heat": 3.0}
    raw["thermal"]["estimator"].update(enabled=True, beta=0.5)
    raw["thermal"]["kernels"] = kernels
    raw["sim"]["faults"] = []
    return parse_config(raw)


@pytest.mark.skipif(not jit.ENABLED, reason=jit.off_reason())
@pytest.mark.parametrize("method", ["rise", "kalman"])
def test_the_thermal_task_gives_the_same_with_compiled_kernels(method, caplog):
    caplog.set_level("INFO", logger="kilnd.tasks.thermal")
    tasks = [_task(_cfg(5, mode, method), 4, fast=True) for mode in ("numpy", "compiled")]
    try:
        assert [t.kernels for t in tasks] == [False, True]
        said = [r.getMessage() for r in caplog.records if "thermal kernels" in r.getMessage()]
        assert said[0].startswith("thermal kernels: numpy (thermal.kernels = 'numpy')")
        assert said[1].startswith("thermal kernels: compiled (numba") and "loaded from the cache" in said[1]
        assert rise_kernels.rise_step is not jit._python[(rise_kernels.__name__, "rise_step")]
        assert thermal_kernels.image_scan is not jit._python[(TK, "image_scan")]
        watched = 0
        for c in range(200):
            for task in tasks:
                task.read(float(c), 1.0)
                task.compute(float(c), 1.0)
            for name in ("t1_hat", "q_hat", "q_virtual", "q_virtual_q", "hottest_c"):
                np.testing.assert_array_equal(getattr(tasks[0], name), getattr(tasks[1], name), err_msg=name)
            for name in ("values", "info"):
                np.testing.assert_array_equal(getattr(tasks[0].estimation, name), getattr(tasks[1].estimation, name))
            # the alarms the bookkeeping feeds: BZT and shell values, the sensor alarms
            assert [_alarm(a) for a in tasks[0].alarms.alarms.values()] == [
                _alarm(a) for a in tasks[1].alarms.alarms.values()
            ]
            watched += any(a.watching for a in tasks[1].alarms.alarms.values())
        assert watched  # (the readings lose inputs: sensor alarms in their on-delay)
    finally:
        jit.python_kernels(*SK, TK)


@pytest.mark.skipif(not jit.ENABLED, reason=jit.off_reason())
def test_the_row_kernels_compile_with_noalias():
    # (what lets LLVM vectorise them: a numba without the flag would run them 2-3x slower)
    jit.compile_kernels(*SK)
    try:
        rows = (slice_kernels.estimation_rows, slice_kernels.estimation_outputs_rows)
        for k in (*rows, rise_kernels.rise_rows, rise_kernels.rise_rows_shared):
            assert k.targetoptions.get("noalias") is True
        assert "noalias" not in slice_kernels.estimation_step.targetoptions  # (it takes whole arrays)
    finally:
        jit.python_kernels(*SK)


@pytest.mark.skipif(not jit.ENABLED, reason=jit.off_reason())
@pytest.mark.parametrize("method", ["rise", "kalman"])
def test_the_warm_up_compiles_what_a_cycle_calls(method, monkeypatch):
    # A kernel compiled in a cycle holds the interpreter, and the drive's loop with it, for a
    # fraction of a second or more: the task's start must have called every kernel with every
    # layout of arguments that its cycles call it with, the common and the general path.
    jit.compile_kernels(*SK, TK)
    calls: set[tuple] = set()
    for (module, name), dispatcher in list(jit._compiled.items()):
        if module in (*SK, TK) and not name.startswith("_"):  # (the helpers are inlined)

            def typed(*args, _d=dispatcher, _name=name):
                calls.add((_name, tuple(_d.typeof_pyval(a) for a in args)))
                return _d(*args)

            monkeypatch.setitem(jit._compiled, (module, name), typed)  # (the task's compile puts it in place)
    try:
        task = _task(_cfg(5, "compiled", method), 4, fast=True)  # started: warmed up
        warm = set(calls)
        calls.clear()
        for c in range(200):  # (its readings lose inputs: both paths)
            task.read(float(c), 1.0)
            task.compute(float(c), 1.0)
        assert {name for name, _ in calls} >= {"image_scan", "estimation_rows", "estimation_step"}
        assert calls <= warm, sorted(str(c) for c in calls - warm)
    finally:
        jit.python_kernels(*SK, TK)


def _alarm(a) -> tuple:
    return (a.name, a.state, a.active, a.since, getattr(a, "value", None))


def test_the_choice_of_kernels(monkeypatch):
    monkeypatch.setattr(jit, "ENABLED", True)
    assert not jit.choose("auto", 10)[0]  # the lab kiln: numpy, no numba import nor cache load
    assert jit.choose("auto", jit.CROSSOVER_SLICES)[0]
    assert jit.choose("compiled", 1)[0] and not jit.choose("numpy", 10**6)[0]
    assert "numpy" in jit.choose("numpy", 10)[1]
    monkeypatch.setattr(jit, "ENABLED", False)
    assert not jit.choose("auto", 10**6)[0]
    with pytest.raises(ValueError, match="compiled kernels are off"):
        jit.choose("compiled", 10)


def test_compiled_kernels_without_numba_is_a_config_error(monkeypatch):
    monkeypatch.setattr(jit, "ENABLED", False)
    monkeypatch.setattr(jit, "INSTALLED", False)
    with pytest.raises(ConfigError, match=r"kernels = 'compiled'.*numba not installed"):
        _cfg(2, "compiled")
    with pytest.raises(ConfigError, match="kernels"):
        _cfg(2, "fast")
    assert _cfg(2, "auto").thermal_part() is not None


def test_check_config_says_which_kernels_run(capsys):
    from kilnd.tools import check_config

    assert check_config.main([]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "thermal kernels" in x)
    assert line.strip().startswith("thermal kernels: numpy (")  # the lab kiln's 10 slices, or no numba
