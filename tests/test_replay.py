"""kilnd record against a real daemon process, kilnd replay of what it recorded and of in-process
recordings, and kilnd estimate on simulated recordings."""

from __future__ import annotations

import csv
import io
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import _free_port
from daemon_process import daemon_config

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, load_config, parse_config
from kilnd.io.image import IOImage
from kilnd.loop.clock import VirtualClock
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.daemon import Daemon
from kilnd.signals.points import Point
from kilnd.signals.quality import LABELS
from kilnd.tools.csv_format import BAD, GOOD, UNCERTAIN, Recording, read_recording, write_history
from kilnd.tools.estimate import main as estimate_main
from kilnd.tools.replay import ReplayError, replay
from kilnd.tools.replay import main as replay_main
from kilnd.tools.replay_hardware import RecordedHardware

ROOT = Path(__file__).resolve().parents[1]
N_SLICES = 10
T0 = 1.75e9
THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)


def lab(**sim) -> dict:
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["sim"].update(sim)
    return data


def run_virtual(data: dict, seconds: float, thermal_only: bool = True):
    """The daemon on virtual time (only its thermal task when thermal_only: hours in seconds)."""
    pub = MemoryPublisher(keep_history=True)
    daemon = Daemon(parse_config(data), pub, clock=VirtualClock(wall_offset=T0))
    if thermal_only:
        runners = [r for r in daemon.runners if r.task.name == "thermal"]
        VirtualScheduler(runners, daemon.clock).run(seconds)
    else:
        daemon.run(seconds)
    return daemon, pub


def keep(history: dict, *prefixes: str) -> dict:
    return {k: v for k, v in history.items() if k.startswith(prefixes)}


def series(pub: MemoryPublisher, key: str) -> tuple[np.ndarray, np.ndarray]:
    h = pub.history[key]
    return np.array([t for t, _, _ in h]), np.array([math.nan if v is None else v for _, v, _ in h])


# ---------------------------------------------------------------------------------------------
# kilnd record against a daemon process; replay of that recording reproduces the live signals
# ---------------------------------------------------------------------------------------------
def recorded_span(path: Path) -> float:
    """Seconds of rows on disk so far (the recorder flushes every 0.5 s)."""
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        return 0.0
    if len(lines) < 3:
        return 0.0
    return float(lines[-1].split(",", 1)[0]) - float(lines[1].split(",", 1)[0])


@pytest.mark.integration
def test_record_a_daemon_kill_the_recorder_and_replay_reproduces_the_live_observers(tmp_path, key_prefix):
    rec_ep, daemon_ep = f"tcp/127.0.0.1:{_free_port()}", f"tcp/127.0.0.1:{_free_port()}"
    cfg_path = daemon_config(tmp_path, key_prefix, daemon_ep, rec_ep)
    out = tmp_path / "run.csv"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    rec_log = tmp_path / "record.log"
    # The recorder listens and the daemon connects to it: it is subscribed before the daemon's
    # first cycle, which the replay needs to start its observers where the live ones started.
    recorder = subprocess.Popen(
        [sys.executable, "-m", "kilnd.tools.record", str(out), f"{key_prefix}/**", "--listen", rec_ep],
        cwd=ROOT,
        stderr=rec_log.open("w"),
        env=env,
    )
    daemon = None
    try:
        deadline = time.monotonic() + 20
        while "recording" not in rec_log.read_text():
            assert recorder.poll() is None and time.monotonic() < deadline, rec_log.read_text()
            time.sleep(0.02)
        daemon = subprocess.Popen(
            [sys.executable, "-m", "kilnd.cli", "run", str(cfg_path), "--duration", "15"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        deadline = time.monotonic() + 20
        while recorded_span(out) < 4.5:
            assert daemon.poll() is None and time.monotonic() < deadline, rec_log.read_text()
            time.sleep(0.05)
        recorder.send_signal(signal.SIGKILL)
        killed_at = time.time()
        recorder.wait(10)
    finally:
        if recorder.poll() is None:
            recorder.kill()
        if daemon is not None and daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(20)

    # A valid CSV, every line whole, at most about the last second lost.
    text = out.read_text()
    assert text.endswith("\n")
    rows = list(csv.reader(io.StringIO(text)))
    assert len({len(r) for r in rows}) == 1, "every line has the header's fields"
    rec = read_recording(out)
    assert rec.notices == []
    lost = killed_at - rec.t[-1]
    assert 0.0 < lost < 1.2, f"lost {lost:.2f} s"
    assert abs(rec.t[0] - killed_at) < 60  # Unix seconds
    assert "status/loop/drive" not in rec and "drive/torque_hat" in rec  # status skipped, drive kept
    assert "sim/thermal/slice/1/t1" in rec and "thermal/slice/10/t1_hat" in rec

    notices = []
    result = replay(load_config(cfg_path), rec, tmp_path / "result.csv", on_notice=notices.append)
    assert [n for n in notices if n.startswith("drive:")] and "not run" in notices[0]
    assert set(result.tasks) == {"thermal"}
    out_rec = read_recording(tmp_path / "result.csv")
    n_rows = int(rec.present("thermal/slice/1/t1_hat").sum())
    assert n_rows >= 4
    for n in range(1, N_SLICES + 1):
        for node, tol in (("t1_hat", 0.05), ("q_hat", 1.0)):  # degC, W
            live_t, live_v, live_q = rec.samples(f"thermal/slice/{n}/{node}")
            t, v, q = out_rec.samples(f"thermal/slice/{n}/{node}")
            assert len(t) == len(live_t) == n_rows
            # The replay's grid t_first + k * median interval vs the live timestamps: jitter only.
            assert np.max(np.abs(t - live_t)) < 0.05
            # Same inputs; dt differs by the live period's jitter (a few ms of 1 s on a busy
            # machine): T2 hat moves by dT2/dt x that, T1 hat by R1 C2 (k1 + 1) times it, ~3e-3
            # degC and 0.05 W per ms of jitter with the lab kiln's derived gains.
            np.testing.assert_allclose(v, live_v, rtol=0, atol=tol)
            np.testing.assert_array_equal(q, live_q)


@pytest.mark.integration
def test_record_stops_cleanly_on_sigterm_with_everything_written(tmp_path, key_prefix):
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import open_session
    from kilnd.config.zenoh import ZenohSettings

    ep = f"tcp/127.0.0.1:{_free_port()}"
    out, log = tmp_path / "term.csv", tmp_path / "term.log"
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "kilnd.tools.record",
            str(out),
            f"{key_prefix}/**",
            "--listen",
            ep,
            "--prefix",
            key_prefix,
            "--warmup",
            "0.3",
        ],
        cwd=ROOT,
        stderr=log.open("w"),
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    session = None
    try:
        deadline = time.monotonic() + 20
        while "recording" not in log.read_text():
            assert recorder.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.02)
        session = open_session(ZenohSettings(connect=[ep], multicast_scouting=False))
        pub = SignalPublisher(session, key_prefix)
        t2, hat = pub.declare("thermal/slice/1/t2", "degC"), pub.declare("thermal/slice/1/t1_hat", "degC")
        status = pub.declare("status/loop/thermal")
        now = time.time()
        for k in range(10):
            pub.put(t2, 800.0 + k, "good", now + k)
            pub.put(hat, 900.0 + k, "uncertain", now + k, std=2.0)
            pub.put_json(status, {"cycles": k})
            time.sleep(0.05)
        time.sleep(0.3)
        recorder.send_signal(signal.SIGTERM)  # right after the last sample: its row is still open
        assert recorder.wait(10) == 0
        pub.close()
    finally:
        if recorder.poll() is None:
            recorder.kill()
        if session is not None:
            session.close()
    rec = read_recording(out)
    assert rec.signals == ["thermal/slice/1/t1_hat", "thermal/slice/1/t1_hat#std", "thermal/slice/1/t2"]
    np.testing.assert_array_equal(rec.values["thermal/slice/1/t2"], 800.0 + np.arange(10))
    assert set(rec.quality["thermal/slice/1/t1_hat"].tolist()) == {UNCERTAIN}
    assert "wrote 10 rows of 3 signals" in log.read_text()


# ---------------------------------------------------------------------------------------------
# replay of in-process recordings
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def thermal_run():
    return run_virtual(lab(), 120.0)


def test_a_thermal_only_recording_replays_the_thermal_observers_with_one_notice_per_lack(tmp_path, thermal_run):
    _, pub = thermal_run
    path = tmp_path / "thermal.csv"
    # Thermocouples and burner only: no pyrometers, no drive, no ground truth.
    write_history(path, keep(pub.history, "thermal/", "burner/"))
    notices = []
    result = replay(load_config(), read_recording(path), tmp_path / "out.csv", on_notice=notices.append)
    assert set(result.tasks) == {"thermal"}
    assert result.tasks["thermal"].period_s == pytest.approx(1.0)
    assert result.tasks["thermal"].cycles == 121
    assert sorted(notices) == sorted(
        [
            "drive: not run: the recording lacks drive/encoder_count, drive/armature_current (the drive "
            "task's inputs; the bus carries no encoder count, so a recording made by 'kilnd record' never "
            "has them)",
            "pyrometer/1/temperature: not in the recording; read as bad (the observers do not use it)",
            "pyrometer/2/temperature: not in the recording; read as bad (the observers do not use it)",
        ]
    )
    out = read_recording(tmp_path / "out.csv")
    assert out.signals == [f"thermal/slice/{n}/{k}" for n in range(1, 11) for k in ("t1_hat", "q_hat")]
    for n in (1, 10):
        _, live = series(pub, f"thermal/slice/{n}/t1_hat")
        np.testing.assert_allclose(out.values[f"thermal/slice/{n}/t1_hat"], live, rtol=0, atol=1e-6)


def test_a_slice_without_its_observer_inputs_is_left_out_with_a_notice(tmp_path, thermal_run):
    _, pub = thermal_run
    hist = keep(pub.history, "thermal/", "burner/", "pyrometer/")
    del hist["thermal/slice/4/t3"]
    path = tmp_path / "no-t3.csv"
    write_history(path, hist)
    notices = []
    replay(load_config(), read_recording(path), tmp_path / "out.csv", on_notice=notices.append)
    assert any(
        n.startswith("thermal/slice/4/t3: not in the recording; slice 4's observers do not run") for n in notices
    )
    out = read_recording(tmp_path / "out.csv")
    assert "thermal/slice/4/t1_hat" not in out and "thermal/slice/5/t1_hat" in out


def test_the_drive_is_replayed_when_the_recording_has_its_inputs(tmp_path):
    # A drive at 200 Hz publishing every cycle; its inputs (encoder count, armature current) as
    # the task read them, recorded beside the published signals.
    data = lab()
    data["loop"]["drive"] = {"rate_hz": 200.0, "publish_hz": 200.0}
    pub = MemoryPublisher(keep_history=True)
    daemon = Daemon(parse_config(data), pub, clock=VirtualClock(wall_offset=T0))
    hw, inputs = daemon.drive.hw, {"drive/encoder_count": [], "drive/armature_current": []}
    read = hw.read

    def recording_read(t, dt, image):
        read(t, dt, image)
        for name, hist in inputs.items():
            i = image.index(name)
            hist.append((t + T0, image.value[i], LABELS[image.quality[i]]))

    hw.read = recording_read
    daemon.run(6.0)
    path = tmp_path / "drive.csv"
    write_history(path, {**keep(pub.history, "thermal/", "burner/", "drive/", "pyrometer/"), **inputs})
    notices = []
    result = replay(parse_config(data), read_recording(path), tmp_path / "out.csv", on_notice=notices.append)
    assert notices == []
    assert set(result.tasks) == {"thermal", "drive"}
    assert result.tasks["drive"].period_s == pytest.approx(0.005, rel=1e-6)
    out = read_recording(tmp_path / "out.csv")
    assert {"drive/torque_hat", "drive/speed", "thermal/slice/1/t1_hat"} <= set(out.signals)
    assert "drive/command" not in out  # the replay's commands went nowhere: not a result
    live_t, live = series(pub, "drive/torque_hat")
    t, v, _ = out.samples("drive/torque_hat")
    assert len(t) == len(live_t)
    assert np.max(np.abs(t - live_t)) < 1e-4
    # The same observer on the same inputs and dt (the recorded interval is the configured one).
    np.testing.assert_allclose(v, live, rtol=0, atol=1e-9)


def test_recorded_hardware_reads_the_latest_row_and_says_what_is_missing():
    rec = Recording.from_arrays(
        [0.0, 1.0, 2.0004, 5.3, 6.0],
        {"a": [10.0, 11.0, 12.0, 15.0, 16.0], "b": [20.0, np.nan, 22.0, 25.0, np.nan]},
        {"a": [GOOD, GOOD, UNCERTAIN, GOOD, GOOD], "b": [GOOD, -1, GOOD, GOOD, -1]},
    )
    points = [Point(s, "thermocouple", "dev", s, "degC") for s in ("a", "b", "c")]
    image = IOImage(points, [])
    hw = RecordedHardware(rec, points, period=1.0, t_offset=0.0)
    assert hw.missing == ["c"] and hw.health() == {"recording": "1 signal(s) not recorded"}

    def at(t):
        hw.read(t, 1.0, image)
        return list(zip([None if math.isnan(v) else v for v in image.value], image.quality))

    assert at(0.0) == [(10.0, GOOD), (20.0, GOOD), (None, BAD)]  # a signal not recorded: bad
    assert at(1.0) == [(11.0, GOOD), (None, BAD), (None, BAD)]  # an empty cell in its row: bad
    assert at(2.0) == [(12.0, UNCERTAIN), (22.0, GOOD), (None, BAD)]  # 0.4 ms late: jitter
    assert at(3.0) == [(12.0, UNCERTAIN), (22.0, UNCERTAIN), (None, BAD)]  # a gap: held
    assert at(4.0) == [(None, BAD)] * 3  # held longer than 1.5 periods: bad
    assert at(5.0) == [(15.0, GOOD), (25.0, GOOD), (None, BAD)]  # 5.3 is within half a period
    assert at(6.0)[:2] == [(16.0, GOOD), (None, BAD)]
    assert (hw.fresh, hw.held, hw.empty) == (5, 1, 1)


def test_a_config_that_cannot_run_at_the_recordings_interval_is_refused(tmp_path):
    data = lab()
    data["thermal"]["t1_observer"] = {"k1": 0.0, "k2": 0.0, "tau_s": 4.0}  # stable at 1 s, not at 10 s
    data["thermal"]["accept_high_noise_gain"] = True  # (noisy on these slices, but that is not the point)
    t = np.arange(0.0, 200.0, 10.0)
    cols = {
        f"thermal/slice/{n}/{k}": np.full(t.size, 500.0 if k == "t2" else 100.0)
        for n in range(1, 11)
        for k in ("t2", "t3")
    }
    with pytest.raises(ReplayError, match=r"sample interval \(10 s\).*thermal\.t1_observer.*unstable"):
        replay(parse_config(data), Recording.from_arrays(t, cols), tmp_path / "out.csv", on_notice=lambda m: None)


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.slow
def test_the_command_line_plots_and_shows_progress_on_a_terminal(tmp_path, thermal_run, capsys):
    _, pub = thermal_run
    path = tmp_path / "run.csv"
    write_history(path, keep(pub.history, "thermal/", "burner/", "pyrometer/", "sim/thermal/"))
    png = tmp_path / "fig.png"
    assert replay_main([str(path), "--out", str(tmp_path / "out.csv"), "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    err = capsys.readouterr().err
    assert "thermal: 121 cycles at 1 s" in err and "h/s" in err
    tty = Tty()
    replay(load_config(), read_recording(path), tmp_path / "out2.csv", stream=tty, on_notice=lambda m: None)
    assert "\rreplay [" in tty.getvalue() and "100.0 %" in tty.getvalue()


def test_the_command_line_refuses_a_user_mistake_in_one_line(tmp_path, capsys):
    assert replay_main([str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o.csv")]) == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("t,thermal/slice/1/t2\n0,1\n1,x\n")
    assert replay_main([str(bad), "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "cannot open" in err[0] and "line 3" in err[1]


# ---------------------------------------------------------------------------------------------
# kilnd estimate on simulated recordings (the thesis slice, 0.1 s sampling)
# ---------------------------------------------------------------------------------------------
def thesis_kiln(start: str, fuel: list) -> dict:
    data = lab(start=start, fuel_profile=fuel)
    for sl in data["thermal"]["slices"]:
        sl.pop("geometry")
        sl["rc"] = dict(THESIS)
    data["loop"]["thermal"]["rate_hz"] = 10.0
    return data


def estimate_config(tmp_path: Path) -> Path:
    """The lab kiln with slice values 50 % off the truth: the estimate must find its own way."""
    rc = "rc = { r1 = 6.0, c1 = 0.6, r2 = 1.0, c2 = 1.2, r3 = 0.1, c3 = 0.2, r_air = 2.0 }\n"
    path = tmp_path / "estimate.toml"
    path.write_text(DEFAULT_CONFIG.read_text().replace('geometry = "lab"\n', rc))
    return path


def simulated_recording(tmp_path: Path, name: str, data: dict, seconds: float) -> Path:
    _, pub = run_virtual(data, seconds)
    path = tmp_path / name
    write_history(path, keep(pub.history, "thermal/", "burner/", "sim/thermal/"))
    return path


@pytest.mark.slow
def test_estimate_identifies_r1_and_c1_from_an_excited_heat_rate(tmp_path, capsys):
    fuel = [[0.0, 1.0], [25.0, 3.0], [50.0, 1.5], [75.0, 2.5], [100.0, 0.8]]
    path = simulated_recording(tmp_path, "steps.csv", thesis_kiln("ambient", fuel), 120.0)
    assert estimate_main([str(path), str(estimate_config(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "heat rate q_w: the recorded heat-rate profile" in out
    slices = tomllib.loads(out)["thermal"]["slices"]
    assert len(slices) == N_SLICES
    for sl in slices:
        rc = sl["rc"]
        assert rc["r1"] == pytest.approx(4.0, rel=0.01) and rc["c1"] == pytest.approx(0.4, rel=0.02)
        assert rc["r2"] == pytest.approx(1.5, rel=0.02) and rc["c2"] == pytest.approx(0.8, rel=0.05)
        assert (rc["r3"], rc["c3"], rc["r_air"]) == (0.1, 0.2, 2.0)  # the config's
    assert "NOT identified" not in out and "= nan" not in out
    # The burner's fuel flow split over the slices gives the same heat (up to transmitter noise).
    assert estimate_main([str(path), str(estimate_config(tmp_path)), "--q-source", "burner", "--slices", "3"]) == 0
    out = capsys.readouterr().out
    assert "heat rate q_w: the burner: burner/fuel_flow x 597" in out
    rc = tomllib.loads(out)["thermal"]["slices"][0]["rc"]
    assert rc["r1"] == pytest.approx(4.0, rel=0.01) and rc["c1"] == pytest.approx(0.4, rel=0.02)


def test_estimate_says_c1_is_not_identified_from_a_constant_heat_rate(tmp_path, capsys):
    path = simulated_recording(tmp_path, "const.csv", thesis_kiln("steady", [[0.0, 2.0]]), 60.0)
    assert estimate_main([str(path), str(estimate_config(tmp_path)), "--slices", "1,3"]) == 0
    out = capsys.readouterr().out
    slices = tomllib.loads(out)["thermal"]["slices"]
    for sl in slices:
        rc = sl["rc"]
        assert rc["r1"] == pytest.approx(4.0, rel=0.01)  # the ratio theta1/theta2 is fixed by the data
        assert math.isnan(rc["c1"])  # C1 is not: no number is printed for it
    assert out.count("c1 NOT identified") == 2
    assert "c1 = 0.6" not in out  # neither the config's starting value


def test_estimate_needs_the_validation_thermocouple(tmp_path, capsys):
    path = tmp_path / "no-t1.csv"
    t = np.arange(0.0, 20.0, 1.0)
    write_history(path, {f"thermal/slice/1/{k}": [(x, 100.0, "good") for x in t] for k in ("t2", "t3")})
    assert estimate_main([str(path)]) == 2
    err = capsys.readouterr().err
    assert "error: no slice has the validation T1" in err.splitlines()[-1]


def _plant_recording(gaps: bool) -> Recording:
    """The thesis slice heated by steps and a sine, sampled at 10 Hz without noise; with gaps:
    5 s of empty T1 cells from 60 s, and 2 s without any row from 90 s (a paused recorder)."""
    from kilnd.algorithms.rc_model import SliceRC
    from sim_hardware.plant.thermal import ThermalPlant

    plant = ThermalPlant(SliceRC.from_values([THESIS]), 25.0, 25.0)
    dt = 0.1
    rows = []
    for k in range(1200):
        t = k * dt
        q = 100.0 + 30.0 * math.sin(2 * math.pi * t / 10.0) + (20.0 if (t // 17) % 2 else 0.0)
        plant.step(dt, np.array([q]))
        rows.append((t + dt, float(plant.t1[0]), float(plant.t2[0]), float(plant.t3[0]), q))
    t, t1, t2, t3, q = (np.array(c) for c in zip(*rows))
    if gaps:
        t1[(t >= 60.0) & (t < 65.0)] = np.nan  # empty cells
        keep = ~((t >= 90.0) & (t < 92.0))
        t, t1, t2, t3, q = (a[keep] for a in (t, t1, t2, t3, q))
    values = {"thermal/slice/1/t1": t1, "thermal/slice/1/t2": t2, "thermal/slice/1/t3": t3}
    values["sim/thermal/slice/1/q"] = q
    return Recording.from_arrays(t, values)


def test_estimate_skips_bad_samples_restarts_after_gaps_and_loses_no_accuracy(tmp_path):
    """The pipeline's one rule, offline: a row with an input of the slice bad or missing is not
    used, a slice steps over the recorded time since its last used row, and after a gap longer
    than half the derivative filter's time constant its filters restart, keeping the estimate."""
    from kilnd.tools.estimate import estimate

    cfg = load_config(estimate_config(tmp_path))
    clean = estimate(cfg, _plant_recording(gaps=False), slices=[1])
    notes: list[str] = []
    gappy = estimate(cfg, _plant_recording(gaps=True), slices=[1], note=notes.append)
    a, b = clean.slices[0], gappy.slices[0]
    assert all(a.identified.values()) and all(b.identified.values())
    for p in ("r1", "c1", "r2", "c2"):
        assert b.value[p] == pytest.approx(a.value[p], rel=0.01), p
        assert b.rel_se[p] < 2.0 * a.rel_se[p], p
    assert (b.skipped, b.restarts) == (50, 2) and (a.skipped, a.restarts) == (0, 0)
    assert gappy.max_gap_s == pytest.approx(0.25)  # 1/(2 beta), beta = 0.2 / 0.1 s
    assert any("50 row(s) with a bad or missing T1, T2 or heat rate not used; 2 gap(s)" in n for n in notes)
