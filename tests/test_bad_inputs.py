"""Lost inputs, end to end on the simulated kiln and virtual time: what the virtual sensors publish
as good during and after a dropout is as close to the truth as they normally are.

The criterion (issue 10): nothing published good during or after the dropout is off by more than
3x the normal RMS error, measured in the same run on the slices (or before the loss) that kept
their inputs. The error is compared as its mean over a short window (thermal: 61 samples, a minute, well
inside the observers' own time scales of tens of minutes; drive: 5 samples, 0.1 s, inside the torque
observers' ~0.25 s): the RISE estimate carries the thermocouple noise times S (k1 + 1) sample by
sample, whose peaks pass 3x its RMS on a slice that never lost anything too. What a lost input
must not do is leave the estimate off, and with the handling before these changes it did: 22x
(RISE) and 12x (Kalman) the normal RMS at the return (docs/benchmarks.md, "Dropouts").
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.algorithms.rise import convergence_time
from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.backends import load_backend
from kilnd.tasks.drive import DriveTask
from kilnd.tasks.thermal import ThermalTask
from kilnd.tools.csv_format import read_recording, write_history
from kilnd.tools.replay import replay

pytestmark = pytest.mark.slow

LOST = 2  # the slice whose T2 and T3 are lost
AT, GAP = 3600.0, 1800.0  # an hour into a heat-up from ambient, for 30 minutes


def lab_heat_up(method: str, faults: bool = True):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["thermal"]["slices"] = data["thermal"]["slices"][:3]
    data["pyrometers"] = []
    data["zenoh"]["publish_sim_truth"] = True
    data["sim"].update(start="ambient", dropout_rate_per_h=0.0)
    if faults:
        data["sim"]["faults"] = [
            {"signal": f"thermal/slice/{LOST}/{n}", "mode": "open", "at_s": AT, "until_s": AT + GAP}
            for n in ("t2", "t3")
        ]
    if method == "kalman":
        data["thermal"].update(method="kalman", kalman={"q_heat": 3.0, "sigma_tc_c": 0.5})
    return parse_config(data)


def run_thermal(cfg, seconds: float) -> tuple[ThermalTask, MemoryPublisher]:
    pub = MemoryPublisher(keep_history=True)
    clock = VirtualClock()
    task = ThermalTask(cfg.thermal_part(), load_backend(cfg).hardware("thermal", cfg.thermal_points(), []), pub)
    VirtualScheduler([TaskRunner(task, clock)], clock).run(seconds)
    return task, pub


def series(history: dict, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h = history[key]
    t = np.array([s[0] for s in h])
    return t, np.array([np.nan if s[1] is None else s[1] for s in h]), np.array([s[2] for s in h])


def errors(history: dict, n: int, what: str = "t1_hat", truth: str = "t1"):
    t, hat, q = series(history, f"thermal/slice/{n}/{what}")
    _, true, _ = series(history, f"sim/thermal/slice/{n}/{truth}")
    return t - t[0], hat - true, q


def worst_good(e: np.ndarray, good: np.ndarray, n: int) -> float:
    """The largest error of the samples published good, each as the mean over the n good samples
    around it (centred, n odd; shorter at the ends of the series)."""
    x = e[good]
    if not x.size:
        return 0.0
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(x.size)
    lo, hi = np.maximum(i - n // 2, 0), np.minimum(i + n // 2 + 1, x.size)
    return float(np.max(np.abs((c[hi] - c[lo]) / (hi - lo))))


def check_dropout(history: dict, end: float) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The criterion over [AT, end): returns (normal RMS, worst good minute-mean error of the lost
    slice, its times and qualities)."""
    t, e, _ = errors(history, 1)
    win = (t >= AT) & (t < end)
    kept = [errors(history, n)[1][win] for n in (1, 3)]
    normal = float(np.sqrt(np.mean(np.concatenate(kept) ** 2)))
    t, e, q = errors(history, LOST)
    good = (t >= AT) & (t < end) & (q == "good")
    return normal, worst_good(e, good, 61), t, q


def t1_convergence(cfg) -> float:
    """The lost slice's T1 hat convergence time from its gains (derived, as the lab config leaves
    them out): the observer's error dynamics plus its output filter's settling."""
    g1, _ = cfg.thermal.observer_gains(cfg.slice_rc(), 1.0 / cfg.loop.thermal.rate_hz)
    i = LOST - 1
    lag = math.log(20.0) / g1.filter_rad_s[i] if g1.filter_rad_s[i] > 0 else 0.0
    return float(convergence_time(g1.k1[i], g1.tau[i])) + lag


@pytest.fixture(scope="module")
def rise_dropout():
    cfg = lab_heat_up("rise")
    end = AT + GAP + t1_convergence(cfg) + 1800.0  # half an hour good again
    task, pub = run_thermal(cfg, end)
    return cfg, task, pub.history, end


def test_rise_freezes_through_a_30_minute_dropout_and_is_good_again_once_converged(rise_dropout):
    cfg, task, history, end = rise_dropout
    normal, worst, t, q = check_dropout(history, end)
    assert 0.5 < normal < 30.0  # the gains' noise and their lag in a heat-up
    assert worst < 3.0 * normal
    lost = (t >= AT + 1.0) & (t < AT + GAP)
    assert set(q[lost]) == {"uncertain", "bad"} and "good" not in q[lost]  # held, then past max_hold_s
    # Uncertain from the return until the observer's own convergence time has passed (derived
    # from its gains: k1, tau and the output filter), good after it: the test is not vacuous.
    conv = float(task.obs.convergence_t1[LOST - 1])
    assert conv == pytest.approx(t1_convergence(cfg), rel=1e-9) and conv > 600.0
    back = t >= AT + GAP
    assert set(q[back & (t < AT + GAP + conv - 1.0)]) == {"uncertain"}
    assert set(q[back & (t > AT + GAP + conv + 1.0)]) == {"good"}
    # q hat is fed by T1 hat: it settles after both observers (the sum of their times)
    _, _, qq = errors(history, LOST, "q_hat", "q")
    assert float(task.obs.convergence_q[LOST - 1]) > conv and set(qq[back]) == {"uncertain"}


def test_a_replayed_recording_with_empty_cells_is_treated_as_the_live_dropout(rise_dropout, tmp_path: Path):
    """Issue 10's scenario: a recording with empty cells for one slice's T2 and T3."""
    cfg, _, history, end = rise_dropout
    lost = {f"thermal/slice/{LOST}/{n}" for n in ("t2", "t3")}
    inputs = {k: v for k, v in history.items() if k.startswith(("thermal/", "burner/", "sim/thermal/"))}
    t0 = history["thermal/slice/1/t2"][0][0]
    for k in lost:  # empty cells where the thermocouples read open
        inputs[k] = [s for s in inputs[k] if not AT <= s[0] - t0 < AT + GAP]
    inputs = {k: v for k, v in inputs.items() if not k.endswith(("_hat",))}
    path = tmp_path / "dropout.csv"
    write_history(path, inputs)
    result = tmp_path / "result.csv"
    replay(cfg, read_recording(path), result, progress=False, on_notice=lambda msg: None)
    out = read_recording(result)
    rec = read_recording(path)
    key = f"thermal/slice/{LOST}/t1_hat"
    t_out, hat, q = out.samples(key)
    _, true, _ = rec.samples(f"sim/thermal/slice/{LOST}/t1")
    m = min(len(hat), len(true))
    e = hat[:m] - true[:m]
    rel = t_out[:m] - t_out[0]
    # The same as live: frozen through the gap, uncertain until converged, then as good.
    live_t, live_e, live_q = errors(history, LOST)
    n = min(m, len(live_e))
    np.testing.assert_allclose(e[:n], live_e[:n], atol=1e-6)
    labels = {0: "good", 1: "uncertain", 2: "bad"}
    assert [labels[int(x)] for x in q[:n]] == list(live_q[:n])
    normal, _, _, _ = check_dropout(history, end)
    good = (rel >= AT) & (q[:m] == 0)
    assert good.any() and worst_good(e, good, 61) < 3.0 * normal


def test_kalman_predicts_through_a_30_minute_dropout_and_its_std_says_when_it_is_good():
    end = AT + GAP + 1800.0
    cfg = lab_heat_up("kalman")
    stds = []

    class Keep(MemoryPublisher):
        def put(self, handle, value, quality="good", ts=None, **extra):
            if self.suffixes[handle] == f"thermal/slice/{LOST}/t1_hat":
                stds.append(extra["std"])
            return super().put(handle, value, quality, ts, **extra)

    pub = Keep(keep_history=True)
    clock = VirtualClock()
    task = ThermalTask(cfg.thermal_part(), load_backend(cfg).hardware("thermal", cfg.thermal_points(), []), pub)
    VirtualScheduler([TaskRunner(task, clock)], clock).run(end)
    normal, worst, t, q = check_dropout(pub.history, end)
    assert 0.5 < normal < 3.0
    assert worst < 3.0 * normal
    std = np.array(stds)
    steady = float(task.obs.kf.steady_t1_std[LOST - 1])
    lost = (t >= AT + 1.0) & (t < AT + GAP)
    assert "good" not in q[lost]
    assert std[lost][-1] > 4.0 * steady and np.all(np.diff(std[lost]) > 0.0)  # predicted only: it grows
    back = t >= AT + GAP
    again = t[back & (q == "good")]
    assert again.size and again[0] - (AT + GAP) < 900.0  # good again within 15 minutes
    assert std[t == again[0]][0] <= 1.5 * steady


def run_drive(method: str, at: float, gap: float, fault: bool) -> tuple[DriveTask, np.ndarray, np.ndarray, np.ndarray]:
    """The lab drive with the burden stepping from 3 to 5 kg at 20 s; with the fault, its
    armature current reads open from `at` for `gap` s. The safe state's stale_s is set longer
    than the loss so the drive keeps its speed and the runs stay comparable. Returns the task
    and the torque estimate's (t, error, quality)."""
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["zenoh"]["publish_sim_truth"] = True
    data["sim"]["burden"]["burden_profile"] = [[0.0, 3.0], [20.0, 5.0]]
    if fault:
        data["sim"]["faults"] = [{"signal": "drive/armature_current", "mode": "open", "at_s": at, "until_s": at + gap}]
    data["drive"]["safe_state"] = {"stale_s": 5.0}
    if method == "kalman":
        data["drive"].update(torque_method="kalman", torque_kalman={"sigma_omega": 0.02, "q_torque": 0.05})
    cfg = parse_config(data)
    d_in, d_out = cfg.drive_points()
    pub = MemoryPublisher(keep_history=True)
    clock = VirtualClock()
    task = DriveTask(cfg.drive_part(), load_backend(cfg).hardware("drive", d_in, d_out), pub)
    VirtualScheduler([TaskRunner(task, clock)], clock).run(at + gap + 5.0)
    t, hat, q = series(pub.history, "drive/torque_hat")
    _, true, _ = series(pub.history, "sim/drive/torque")
    return task, t - t[0], hat - true, q


@pytest.mark.parametrize("method", ["rise", "kalman"])
def test_the_torque_observer_with_the_armature_current_lost_through_a_load_step(method):
    """The current (the motor torque) is lost for 2 s, eight convergence times of the torque
    observers, while the burden steps; normal: the same run without the loss, same window."""
    at, gap = 19.0, 2.0
    _, t_ref, e_ref, _ = run_drive(method, at, gap, fault=False)
    task, t, e, q = run_drive(method, at, gap, fault=True)
    normal = float(np.sqrt(np.mean(e_ref[t_ref >= at] ** 2)))
    assert 0.002 < normal < 0.03
    assert "good" not in q[(t >= at + 0.05) & (t < at + gap)]
    good = (t >= at) & (q == "good")
    assert good.any() and worst_good(e, good, 5) < 3.0 * normal
    if method == "rise":  # uncertain for its convergence time after the current is back
        conv = task.torque_obs.convergence_s
        back = (t >= at + gap + 0.03) & (t < at + gap + conv - 0.03)
        assert set(q[back]) == {"uncertain"}
