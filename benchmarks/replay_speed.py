"""Benchmark (not a test): `kilnd replay` of a long thermal recording and of a 1 kHz drive export.

Makes the recordings first (in --dir, reused when there): a 9-hour one of the lab kiln's thermal
inputs every 10 s (10 slices: T1 to T4 of each, the pyrometers and the burner flows, and the
simulation's true T1), written by RecordingWriter as `kilnd record` writes; and a 1 kHz
DAQ-style export of the drive's inputs (encoder count, armature current) as the drive task read
them from the simulated drive in closed loop. Then, after start-up (imports and the config
done), prints the wall time of reading each recording, of replaying it (the daemon's tasks on a
virtual clock, writing RESULT.csv), the rows per second and the real-time factor.

    python benchmarks/replay_speed.py --dir /tmp/replay-bench
    python benchmarks/replay_speed.py --dir /tmp/replay-bench --repeat 3 --drive-s 120
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def make_thermal(path: Path, hours: float, interval: float) -> None:
    from kilnd.config import load_config
    from kilnd.io.image import IOImage
    from kilnd.runtime.backends import load_backend
    from kilnd.tools.csv_format import QUALITIES, RecordingWriter

    cfg = load_config(None)
    backend = load_backend(cfg)
    points = cfg.thermal_points()
    hw = backend.hardware("thermal", points, [])
    image = IOImage(points, [])
    hw.open()
    n = len(cfg.thermal.slices)
    truth = [f"sim/thermal/slice/{i}/t1" for i in range(1, n + 1)]
    t0 = 1.75e9
    with RecordingWriter(path, [p.signal for p in points] + truth, hold_s=0.0) as w:
        for k in range(int(round(hours * 3600 / interval)) + 1):
            t = k * interval
            hw.read(t, interval, image)
            for p, v, q in zip(points, image.value, image.quality):
                w.add(p.signal, t0 + t, v, QUALITIES[q])
            for i, name in enumerate(truth):
                w.add(name, t0 + t, float(backend.wiring.temps["t1"][i]), "good")
            if k % 512 == 0:
                w.emit()
                w.flush()


def make_drive(path: Path, seconds: float) -> None:
    """The drive's inputs at every 1 kHz cycle of a virtual run, as a DAQ would export them."""
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.config import load_config
    from kilnd.loop.clock import VirtualClock
    from kilnd.runtime.daemon import Daemon
    from kilnd.signals.quality import LABELS
    from kilnd.tools.csv_format import RecordingWriter

    t0 = 1.75e9
    daemon = Daemon(load_config(None), MemoryPublisher(), clock=VirtualClock(wall_offset=t0))
    names = ["drive/encoder_count", "drive/armature_current"]
    writer = RecordingWriter(path, names, hold_s=0.0)
    hw = daemon.drive.hw
    read = hw.read
    k = [0]

    def recording_read(t, dt, image):
        read(t, dt, image)
        for name in names:
            i = image.index(name)
            writer.add(name, t0 + t, image.value[i], LABELS[image.quality[i]])
        k[0] += 1
        if k[0] % 4096 == 0:
            writer.emit()
            writer.flush()

    hw.read = recording_read
    daemon.run(seconds)
    writer.close()


def timed_replay(path: Path, out: Path) -> tuple[float, float, int, float]:
    from kilnd.config import load_config
    from kilnd.tools.csv_format import read_recording
    from kilnd.tools.replay import replay

    cfg = load_config(None)
    t0 = time.perf_counter()
    rec = read_recording(path)
    t1 = time.perf_counter()
    replay(cfg, rec, out, progress=False, on_notice=lambda msg: None)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, len(rec), rec.duration


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default="/tmp/kilnd-replay-bench", help="where the recordings and results go")
    ap.add_argument("--hours", type=float, default=9.0)
    ap.add_argument("--interval", type=float, default=10.0)
    ap.add_argument("--drive-s", type=float, default=60.0, help="seconds of the 1 kHz drive export")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    d = Path(args.dir)
    d.mkdir(parents=True, exist_ok=True)
    thermal = d / f"thermal-{args.hours:g}h-{args.interval:g}s.csv"
    drive = d / f"drive-1khz-{args.drive_s:g}s.csv"
    if not thermal.exists():
        make_thermal(thermal, args.hours, args.interval)
    if not drive.exists():
        make_drive(drive, args.drive_s)
    timed_replay(thermal, d / "warm-up.csv")  # imports, caches
    from kilnd.tools.csv_format import read_recording

    for path in (thermal, drive):
        try:
            t0 = time.perf_counter()
            rec = read_recording(path, careful=True)
            careful = time.perf_counter() - t0
        except TypeError:
            continue  # a reader without the careful switch (before the column-wise reader)
        t0 = time.perf_counter()
        read_recording(path)
        fast = time.perf_counter() - t0
        cells = len(rec) * (1 + 2 * len(rec.signals))
        print(
            f"reader: {path.name}: careful {careful:.3f} s, column-wise {fast:.3f} s "
            f"({len(rec) / fast:,.0f} rows/s, {cells / fast / 1e6:.2f} M cells/s)",
            flush=True,
        )
    for name, path in (("thermal", thermal), ("drive", drive)):
        for _ in range(args.repeat):
            read_s, replay_s, rows, span = timed_replay(path, d / f"result-{name}.csv")
            total = read_s + replay_s
            print(
                f"{name}: {path.name} ({rows} rows, {path.stat().st_size / 1e6:.1f} MB, {span / 3600:.3g} h): "
                f"read {read_s:.3f} s, replay {replay_s:.3f} s, total {total:.3f} s after start-up; "
                f"{rows / total:,.0f} rows/s, {span / total:,.0f}x real time",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
