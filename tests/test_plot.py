"""kilnd plot: PNG figures of a recording made by `kilnd record` of a `kilnd run` process, of
partial recordings (figures skipped with a notice) and of vendor exports; user mistakes exit 2
with one clear line; the shared plotting helpers (gaps, bad samples, decimation)."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import _free_port, wait_until
from daemon_process import daemon_config, run_kilnd

from kilnd.config import load_config
from kilnd.tools.csv_format import BAD, GOOD, Recording, read_recording, write_history
from kilnd.tools.figures import Sources, decimate, time_axis
from kilnd.tools.plot import FIGURES, draw_t1, pyrometer_slices
from kilnd.tools.plot import main as plot_main

pytest.importorskip("matplotlib", reason="the plot extra")  # part of the test extra: CI has it

ROOT = Path(__file__).resolve().parents[1]
FILES = ["temperatures.png", "t1.png", "heat_rate.png", "torque.png", "speed.png"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk, after checking the signature."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def assert_figure(path: Path) -> None:
    """A valid PNG of a sensible size that is not blank (matplotlib reads it back)."""
    from matplotlib.image import imread

    w, h = png_size(path)
    assert 500 <= w <= 3000 and 300 <= h <= 3000, (path.name, w, h)
    img = imread(path)
    assert img.shape[:2] == (h, w)
    assert float(img[..., :3].std()) > 0.02, f"{path.name} looks blank"


def recorded_span(path: Path) -> float:
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        return 0.0
    if len(lines) < 3:
        return 0.0
    return float(lines[-1].split(",", 1)[0]) - float(lines[1].split(",", 1)[0])


@pytest.fixture(scope="module")
def live_recording(tmp_path_factory) -> Path:
    """`kilnd record` of a `kilnd run` of the simulated lab kiln (with its ground truth), ~8 s."""
    tmp = tmp_path_factory.mktemp("live")
    prefix = f"kilntest/plot{os.getpid()}"
    rec_ep, daemon_ep = f"tcp/127.0.0.1:{_free_port()}", f"tcp/127.0.0.1:{_free_port()}"
    cfg = daemon_config(tmp, prefix, daemon_ep, rec_ep)
    out, log = tmp / "run.csv", tmp / "record.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    recorder = subprocess.Popen(
        [sys.executable, "-m", "kilnd.cli", "record", str(out), f"{prefix}/**", "--listen", rec_ep],
        cwd=ROOT,
        stderr=log.open("w"),
        env=env,
    )
    daemon = None
    try:
        assert wait_until(lambda: "recording" in log.read_text() or recorder.poll() is not None, 30), log.read_text()
        assert recorder.poll() is None, log.read_text()
        daemon = subprocess.Popen(
            [sys.executable, "-m", "kilnd.cli", "run", str(cfg), "--duration", "60"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        assert wait_until(lambda: recorded_span(out) >= 8.0 or daemon.poll() is not None, 60, 0.1), log.read_text()
        assert daemon.poll() is None
        recorder.send_signal(signal.SIGTERM)
        assert recorder.wait(20) == 0, log.read_text()
    finally:
        if recorder.poll() is None:
            recorder.kill()
        if daemon is not None and daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(30)
    return out


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return run_kilnd("plot", *args, timeout=300)


def notices(err: str) -> list[str]:
    return [line for line in err.splitlines() if "notice:" in line]


@pytest.mark.integration
def test_a_live_recording_gives_every_documented_figure(live_recording, tmp_path):
    out = tmp_path / "figs"  # created by kilnd plot
    r = run_cli(str(live_recording), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and notices(r.stderr) == []
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES) == sorted(f.file for f in FIGURES)
    for name in FILES:
        assert_figure(out / name)
    assert f"wrote 5 figure(s) to {out}" in r.stderr
    # The config comes after --out, as in the usage line; files of an earlier run are replaced.
    before = (out / "t1.png").stat().st_mtime_ns
    time.sleep(0.01)
    assert run_cli(str(live_recording), "--out", str(out), str(ROOT / "config" / "lab-kiln.toml")).returncode == 0
    assert (out / "t1.png").stat().st_mtime_ns > before


def test_figures_are_labelled_with_units_and_show_the_signals_they_name(live_recording):
    rec = read_recording(live_recording)
    src = Sources(rec)
    axis = time_axis(src)
    assert axis.unit == "s" and "UTC" in axis.label  # ~8 s of Unix-second timestamps
    pyro = pyrometer_slices(load_config())
    assert pyro == {3: [("pyrometer/1/temperature", "MY 46", 1)], 4: [("pyrometer/2/temperature", "MY 311", 2)]}
    expected = {  # figure: (y labels, labels of the lines drawn in its first axes)
        "temperatures.png": (
            {"°C"},
            {"T2 refractory (measured)", "T3 shell inside (measured)", "T4 shell outside (measured)"},
        ),
        "t1.png": ({"°C"}, {"T1 hat (observer)", "T1 validation TC", "T1 ground truth (sim)"}),
        "heat_rate.png": ({"W"}, {"q_w hat (observer)", "q_w ground truth (sim)"}),
        "torque.png": (
            {"load torque, motor shaft (N·m)", "observer error (N·m)"},
            {"torque hat (observer)", "load torque (sim truth)"},
        ),
        "speed.png": (
            {"kiln speed (rpm)", "armature current (A)"},
            {"kiln speed (encoder)", "speed reference (ramped)", "kiln speed (sim truth)"},
        ),
    }
    for spec in FIGURES:
        fig = spec.draw(src, axis, pyro)
        axes = [ax for ax in fig.axes if ax.get_visible()]
        ylabels, lines = expected[spec.file]
        assert {ax.get_ylabel() for ax in axes} == ylabels, spec.file
        assert any(ax.get_xlabel() == axis.label for ax in axes), spec.file
        drawn = {ln.get_label() for ln in axes[0].get_lines()}
        assert drawn == lines, spec.file
        for ln in axes[0].get_lines():
            assert np.isfinite(ln.get_ydata()).sum() >= 5, (spec.file, ln.get_label())
        if spec.file in ("temperatures.png", "t1.png", "heat_rate.png"):
            assert len(axes) == 10 and axes[0].get_title(loc="left") == "slice 1"
    # The pyrometer aimed at slice 3 is drawn on slice 3 only.
    fig = draw_t1(src, axis, [1, 3], pyro)
    assert "pyrometer MY 46" in {ln.get_label() for ln in fig.axes[1].get_lines()}
    assert not any("pyrometer" in ln.get_label() for ln in fig.axes[0].get_lines())


def test_a_figure_without_its_signals_is_skipped_with_one_notice(live_recording, tmp_path, capsys):
    rec = read_recording(live_recording)

    def subset(path: Path, keep) -> Path:
        hist = {}
        for name in rec.signals:
            if keep(name):
                t, v, q = rec.samples(name)
                hist[name] = [(ts, val, ("good", "uncertain", "bad")[k]) for ts, val, k in zip(t, v, q)]
        write_history(path, hist)
        return path

    thermal = subset(tmp_path / "thermal.csv", lambda n: not n.startswith(("drive/", "sim/drive/")))
    assert plot_main([str(thermal), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert notices(err) == [
        "kilnd plot: notice: torque.png skipped: the recording has no drive/torque_hat or sim/drive/torque "
        "with a sample that is not bad",
        "kilnd plot: notice: speed.png skipped: the recording has no drive/speed, drive/speed_ref or "
        "sim/drive/speed with a sample that is not bad",
    ]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["heat_rate.png", "t1.png", "temperatures.png"]

    drive = subset(tmp_path / "drive.csv", lambda n: n.startswith(("drive/", "sim/drive/")))
    assert plot_main([str(drive), "--out", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert [n.split(": ")[2].split(" ")[0] for n in notices(err)] == ["temperatures.png", "t1.png", "heat_rate.png"]
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["speed.png", "torque.png"]
    for name in ("speed.png", "torque.png"):
        assert_figure(tmp_path / "b" / name)


def test_a_signal_that_is_all_bad_counts_as_absent(tmp_path, capsys):
    t = np.arange(0.0, 30.0)
    path = tmp_path / "bad.csv"
    write_history(
        path, {"thermal/slice/1/t2": [(x, 500.0, "good") for x in t], "drive/speed": [(x, None, "bad") for x in t]}
    )
    assert plot_main([str(path), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert len(notices(err)) == 4 and "speed.png skipped" in err
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["temperatures.png"]


def test_a_vendor_export_is_plotted_through_a_column_map(tmp_path, capsys):
    # Minutes since the start, vendor names, a Kalman filter's std: the band is drawn.
    minutes = np.arange(0.0, 240.0, 0.5)
    t1 = 1200.0 + 20.0 * np.sin(minutes / 30.0)
    lines = ["Minutes,TC2_S1,T1obs_S1,T1obs_S1_sd,Pyro_A,Junk"]
    lines += [f"{m},{800 + k % 7},{a:.3f},4.0,{a + 3:.3f},x" for k, (m, a) in enumerate(zip(minutes, t1))]
    path = tmp_path / "export.csv"
    path.write_text("\n".join(lines) + "\n")
    cmap = tmp_path / "map.toml"
    cmap.write_text(
        '[columns]\nMinutes = "t[min]"\nTC2_S1 = "thermal/slice/1/t2"\n'
        'T1obs_S1 = "thermal/slice/1/t1_hat"\nT1obs_S1_sd = "thermal/slice/1/t1_hat#std"\n'
        'Pyro_A = "pyrometer/1/temperature"\n'
    )
    cfg = tmp_path / "one-pyro.toml"  # the config says which slice pyrometer 1 looks at
    cfg.write_text((ROOT / "config" / "lab-kiln.toml").read_text().replace("slice = 3", "slice = 1", 1))
    assert plot_main([str(path), str(cfg), "--out", str(tmp_path / "o"), "--column-map", str(cmap)]) == 0
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["t1.png", "temperatures.png"]
    capsys.readouterr()
    names = {
        "Minutes": "t[min]",
        "T1obs_S1": "thermal/slice/1/t1_hat",
        "T1obs_S1_sd": "thermal/slice/1/t1_hat#std",
        "Pyro_A": "pyrometer/1/temperature",
    }
    rec = read_recording(path, names, columns=list(names.values())[1:])  # not Junk: not numbers
    src = Sources(rec)
    axis = time_axis(src)
    assert (axis.unit, axis.label) == ("h", "time since start (h)")  # 4 h, not Unix seconds
    fig = draw_t1(src, axis, [1], pyrometer_slices(load_config(cfg)))
    ax = fig.axes[0]
    assert {ln.get_label() for ln in ax.get_lines()} == {"T1 hat (observer)", "pyrometer MY 46"}
    band = [c for c in ax.collections if c.get_label() == "±2σ (Kalman)"]
    assert len(band) == 1
    ys = np.concatenate([p.vertices[:, 1] for p in band[0].get_paths()])
    assert ys.min() == pytest.approx(t1.min() - 8.0, abs=0.01) and ys.max() == pytest.approx(t1.max() + 8.0, abs=0.01)
    x = ax.get_lines()[0].get_xdata()
    assert x[0] == 0.0 and x[-1] == pytest.approx(239.5 / 60.0)


@pytest.mark.integration
@pytest.mark.parametrize("case", ["missing", "binary", "not-csv", "no-known-columns", "bad-map", "out-is-a-file"])
def test_a_user_mistake_exits_2_with_one_clear_line(tmp_path, case):
    good = tmp_path / "good.csv"
    good.write_text("t,thermal/slice/1/t2\n0,500\n1,501\n")
    args = [str(good), "--out", str(tmp_path / "o")]
    if case == "missing":
        args[0], expect = str(tmp_path / "nope.csv"), "nope.csv: cannot open: No such file or directory"
    elif case == "binary":
        (tmp_path / "fig.png").write_bytes(PNG_MAGIC + bytes(range(256)) * 4)
        args[0], expect = str(tmp_path / "fig.png"), "not UTF-8 text"
    elif case == "not-csv":
        (tmp_path / "notes.txt").write_text("Kiln run notes\nthe burner was lit at 9:00\n")
        args[0], expect = str(tmp_path / "notes.txt"), "no time column 't'"
    elif case == "no-known-columns":
        (tmp_path / "other.csv").write_text("t,Slice1_TC_N,flow\n0,500,2\n1,501,2\n")
        args[0], expect = str(tmp_path / "other.csv"), "nothing to plot"
    elif case == "bad-map":
        (tmp_path / "map.toml").write_text("this is = not toml =\n")
        args += ["--column-map", str(tmp_path / "map.toml")]
        expect = "the column map is not valid TOML"
    else:
        (tmp_path / "o").write_text("")
        expect = "exists and is not a directory"
    r = run_cli(*args)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kilnd plot: error: ") and expect in err[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").is_dir()


def test_gaps_break_the_line_bad_samples_are_not_drawn_and_decimation_keeps_spikes():
    t = np.r_[np.arange(0.0, 10.0), np.arange(30.0, 40.0)]  # a 20 s gap at 1 s sampling
    v = np.arange(t.size, dtype=float)
    q = np.full(t.size, GOOD, dtype=np.int8)
    q[3] = BAD
    src = Sources(Recording.from_arrays(t, {"a": v}, {"a": q}))
    x, y = src.series("a")
    assert 3.0 not in x  # the bad sample
    nan = np.flatnonzero(np.isnan(y))
    assert nan.size == 1 and x[nan[0] - 1] == 9.0 and x[nan[0] + 1] == 30.0
    assert not src.has("missing") and src.series("missing")[0].size == 0

    n = 200_000  # e.g. an hour of a 50 Hz drive signal
    xs = np.linspace(0.0, 3600.0, n)
    ys = np.sin(xs / 100.0)
    ys[123_457], ys[7] = 9.0, -9.0  # one-sample spikes
    dx, dy = decimate(xs, ys, 4000)
    assert dx.size <= 4000 and np.all(np.diff(dx) > 0)
    assert dy.max() == 9.0 and dy.min() == -9.0
    assert dx[0] == 0.0 and dx[-1] == 3600.0
