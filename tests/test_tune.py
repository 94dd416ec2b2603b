"""kilnd tune: gains from a recording with a known thermocouple noise and heat-rate profile are
near the best of a grid when replayed; user mistakes are one line and exit 2; the same inputs
give the same file; a drive recording tunes the torque observer."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.algorithms.gains import gains_at
from kilnd.algorithms.speed_estimator import EncoderSpeedEstimator
from kilnd.algorithms.torque_observer import LoadTorqueObserver
from kilnd.config import DEFAULT_CONFIG, load_config
from kilnd.signals.names import slice_key, truth
from kilnd.tools.csv_format import Recording, read_recording, write_history
from kilnd.tools.replay import replay
from kilnd.tools.tune import main as tune_main
from sim_hardware.thermal_recording import slice_recording, staircase_heat

SIGMA = 0.5  # degC, the simulated thermocouples' noise
T0 = 1.75e9


def write_recording(path: Path, rec: Recording) -> None:
    write_history(
        path,
        {name: list(zip(rec.t.tolist(), rec.values[name].tolist(), ["good"] * len(rec.t))) for name in rec.signals},
    )


def two_slice_config(tmp_path: Path) -> Path:
    """The lab kiln with its first two slices (the same geometry, different heat shares)."""
    text = DEFAULT_CONFIG.read_text()
    head, _, _ = text.partition("[[thermal.slices]]")
    head = head.replace("slice = 3", "slice = 1").replace("slice = 4", "slice = 2")  # the pyrometers
    slices = text.split("[[thermal.slices]]")[1:3]
    path = tmp_path / "two.toml"
    path.write_text(head + "".join("[[thermal.slices]]" + s for s in slices))
    return path


def two_slice_recording(cfg, hours: float, seed: int = 5, validation_t1: bool = False) -> Recording:
    """Slice 1 heated in fast steps (mean dwell 20 min, +-30 %), slice 2 in slow ones (2 h, +-15 %);
    with validation_t1 the validation thermocouple and no ground truth (as from a real kiln)."""
    heat = np.column_stack(
        [
            staircase_heat(hours, 1.0, seed, q0=600.0, rel_step=0.3, dwell_s=1200.0),
            staircase_heat(hours, 1.0, seed + 1, q0=800.0, rel_step=0.15, dwell_s=7200.0),
        ]
    )
    rec = slice_recording(cfg.slice_rc(), heat, 1.0, SIGMA, seed=seed, t0=T0, validation_t1=validation_t1)
    if validation_t1:
        rec = Recording.from_arrays(rec.t, {k: v for k, v in rec.values.items() if not k.startswith("sim/")})
    return rec


def tune(argv, capsys) -> tuple[int, str, str]:
    code = tune_main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_tuned_gains_replay_near_the_best_of_a_grid(tmp_path, capsys):
    cfg_path = two_slice_config(tmp_path)
    cfg = load_config(cfg_path)
    rec = two_slice_recording(cfg, 12.0)
    rec_path = tmp_path / "rec.csv"
    write_recording(rec_path, rec)
    code, out, err = tune([rec_path, cfg_path, "--out", tmp_path / "tuned.toml"], capsys)
    assert code == 0, err
    # It measured the noise it was given, and says what it expects and what cross-validation gave.
    rows = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) == 2
    for r in rows:
        s2, s3 = map(float, r[1].split("/"))
        assert abs(s2 - SIGMA) < 0.03 and abs(s3 - SIGMA) < 0.03
    assert "cross-validated vs ground truth" in out
    tuned = load_config(tmp_path / "tuned.toml")
    g = tuned.thermal.t1_observer
    assert g is not None and isinstance(g.k1, list) and g.k1[0] != g.k1[1]  # per slice
    # Replay: the tuned gains and a grid around them, every candidate a copy of its slice.
    s = float(cfg.slice_rc().r1[0] * cfg.slice_rc().c2[0])
    grid = [(zeta, ws, m) for zeta in (0.5, 1.0) for ws in (10.0, 20.0, 40.0, 80.0) for m in (0.0, 4.0)]
    k1 = list(g.k1) if isinstance(g.k1, list) else [g.k1] * 2
    tau = list(g.tau_s) if isinstance(g.tau_s, list) else [g.tau_s] * 2
    wf = list(g.filter_rad_s) if isinstance(g.filter_rad_s, list) else [g.filter_rad_s] * 2
    cand = [(src, k1[src], tau[src], wf[src]) for src in (0, 1)]
    for src in (0, 1):
        for zeta, ws, m in grid:
            kk, tt = gains_at(ws / s, zeta)
            cand.append((src, float(kk), float(tt), m * ws / s))
    rms = replayed_rms(tmp_path, rec, cand)
    for src in (0, 1):
        best = min(r for (c, r) in zip(cand[2:], rms[2:]) if c[0] == src)
        assert rms[src] <= 1.25 * best, (src, rms[src], best)


def replayed_rms(tmp_path: Path, rec: Recording, cand) -> list[float]:
    """kilnd replay of `rec` with one slice per candidate (src slice's data, its gains), and
    each candidate's T1 hat RMS against the ground truth over the recording's second half."""
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    proto = data["thermal"]["slices"][0]
    slices, values = [], {}
    for n, (src, *_) in enumerate(cand, start=1):
        sl = dict(proto)
        sl.pop("t1")
        for j, node in enumerate(("t2", "t3", "t4")):
            sl[node] = {**proto[node], "channel": f"AIN{48 + 3 * (n - 1) + j}"}
            values[slice_key(n, node)] = rec.values[slice_key(src + 1, node)]
        values[truth(slice_key(n, "t1"))] = rec.values[truth(slice_key(src + 1, "t1"))]
        slices.append(sl)
    data["thermal"]["slices"] = slices
    data["thermal"]["t1_observer"] = {
        "k1": [c[1] for c in cand],
        "tau_s": [c[2] for c in cand],
        "filter_rad_s": [c[3] for c in cand],
    }
    data["thermal"]["accept_high_noise_gain"] = True  # the grid's corners are noisy on purpose
    from kilnd.config import parse_config

    cfg = parse_config(data)
    replay(cfg, Recording.from_arrays(rec.t, values), tmp_path / "grid.csv", progress=False, on_notice=lambda m: None)
    out = read_recording(tmp_path / "grid.csv")
    half = rec.t[len(rec.t) // 2]
    res = []
    for n in range(1, len(cand) + 1):
        t, v, _ = out.samples(slice_key(n, "t1_hat"))
        true = np.interp(t, rec.t, values[truth(slice_key(n, "t1"))])
        late = t >= half
        res.append(float(np.sqrt(np.mean((v[late] - true[late]) ** 2))))
    return res


@pytest.mark.slow
def test_the_same_inputs_give_the_same_file_and_tuning_again_the_same_gains(tmp_path, capsys):
    cfg_path = two_slice_config(tmp_path)
    rec_path = tmp_path / "rec.csv"
    write_recording(rec_path, two_slice_recording(load_config(cfg_path), 3.0, seed=9, validation_t1=True))
    out1, out2 = tmp_path / "a.toml", tmp_path / "b.toml"
    code, out, _ = tune([rec_path, cfg_path, "--out", out1], capsys)
    assert code == 0
    # A validation thermocouple: in the density fit, and what the cross-validation scores against.
    assert "fitted with the validation T1" in out and "cross-validated vs validation thermocouple" in out
    first = out1.read_text()
    assert tune([rec_path, cfg_path, "--out", out1], capsys)[0] == 0  # it replaces its own file
    assert out1.read_text() == first
    # Tuned again on top of its own output: the same gain tables.
    assert tune([rec_path, out1, "--out", out2], capsys)[0] == 0
    gains = lambda p: [x for x in p.read_text().splitlines() if " = {" in x]
    assert gains(out2) == gains(out1) and gains(out1)
    assert 'extends = "a.toml"' in out2.read_text() and 'extends = "two.toml"' in first


@pytest.mark.parametrize(
    "case",
    ["missing recording", "nothing to tune", "out is the config", "out is someone else's", "no directory"],
)
def test_user_mistakes_are_one_line_and_exit_2(tmp_path, capsys, case):
    cfg_path = tmp_path / "site.toml"
    cfg_path.write_text(DEFAULT_CONFIG.read_text())
    rec_path = tmp_path / "rec.csv"
    rec_path.write_text("t,burner/fuel_flow\n1.0,18.0\n2.0,18.1\n")
    out = tmp_path / "tuned.toml"
    argv = [rec_path, cfg_path, "--out", out]
    expect = {
        "missing recording": "nope.csv",
        "nothing to tune": "nothing to tune",
        "out is the config": "is CONFIG itself",
        "out is someone else's": "kilnd tune did not write it (--force replaces it)",
        "no directory": "no directory",
    }[case]
    if case == "missing recording":
        argv[0] = tmp_path / "nope.csv"
    elif case == "out is the config":
        argv[3] = cfg_path
    elif case == "out is someone else's":
        out.write_text("# my own notes\n")
    elif case == "no directory":
        argv[3] = tmp_path / "missing" / "tuned.toml"
    code, stdout, err = tune(argv, capsys)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("kilnd tune: error: ") and expect in err, err
    if case == "out is someone else's":
        assert out.read_text() == "# my own notes\n"  # nothing lost


# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_drive_recording_tunes_the_torque_observer(tmp_path, capsys):
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.config import parse_config
    from kilnd.loop.clock import VirtualClock
    from kilnd.loop.scheduler import VirtualScheduler
    from kilnd.runtime.daemon import Daemon
    from kilnd.signals.quality import LABELS

    # A 1 kHz DAQ export of the simulated drive: encoder count, armature current, the true torque;
    # the burden steps every 15 s.
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["sim"]["burden"]["burden_profile"] = [[0.0, 3.0], [15.0, 5.0], [30.0, 4.0], [45.0, 6.0]]
    cfg = parse_config(data)
    pub = MemoryPublisher(keep_history=True)
    daemon = Daemon(cfg, pub, clock=VirtualClock(wall_offset=T0))
    hw, inputs = daemon.drive.hw, {"drive/encoder_count": [], "drive/armature_current": []}
    read = hw.read

    def recording_read(t, dt, image):
        read(t, dt, image)
        for name, hist in inputs.items():
            i = image.index(name)
            hist.append((t + T0, image.value[i], LABELS[image.quality[i]]))

    hw.read = recording_read
    VirtualScheduler([r for r in daemon.runners if r.task.name == "drive"], daemon.clock).run(60.0)
    rec_path = tmp_path / "drive.csv"
    write_history(rec_path, {"sim/drive/torque": pub.history["sim/drive/torque"], **inputs})
    code, out, err = tune([rec_path, "--out", tmp_path / "tuned.toml"], capsys)
    assert code == 0, err
    assert "drive, 60.0 s every 1 ms" in out and "cross-validated vs the simulation's torque" in out
    tuned = load_config(tmp_path / "tuned.toml")
    g = tuned.drive.torque_observer
    assert g is not None and tuned.drive.torque_kalman.q_torque > 0
    # The tuned observer against a grid of bandwidths, each run on the recorded count and current
    # through the tracking loop as the drive task runs them: near the best on the second half.
    rec = read_recording(rec_path)
    d = cfg.drive
    est = EncoderSpeedEstimator(d.encoder.counts_per_rev, d.encoder_bandwidth_hz)
    counts, current = rec.values["drive/encoder_count"], rec.values["drive/armature_current"]
    true = rec.values["sim/drive/torque"]
    start = int(np.searchsorted(rec.t, rec.t[0] + 1.0))
    est.reset(int(counts[0]))
    omega = [est.step(int(c), 1e-3) for c in counts]
    cands = [(g.k1, g.tau_s)] + [tuple(map(float, gains_at(w, 1.0))) for w in (2.0, 4.0, 8.0, 16.0, 32.0)]
    rms = []
    for k1, tau in cands:
        obs = LoadTorqueObserver(d.j_eq, k1, 0.0, tau, b_visc=d.motor.b)
        obs.reset(omega[start], d.motor.k_t * current[start])
        hat = np.array([obs.step(omega[k], d.motor.k_t * current[k], 1e-3) for k in range(start + 1, len(counts))])
        late = (np.arange(start + 1, len(counts)) >= len(counts) // 2) & np.isfinite(true[start + 1 :])
        rms.append(math.sqrt(np.mean((hat[late] - true[start + 1 :][late]) ** 2)))  # at the 50 Hz truth
    assert rms[0] <= 1.25 * min(rms[1:]), rms
    assert rms[0] < 0.01 * d.rated_torque_nm  # under 1 % of the full-load torque
