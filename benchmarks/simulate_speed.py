"""How fast ``kilnd simulate`` runs the lab kiln, and what its recording writer costs (not a test).

Each case runs the daemon on virtual time twice, the same number of cycles: once writing the
recording (``kilnd.tools.simulate.simulate``) and once into a publisher that drops every sample,
so the difference is the writer's (formatting and writing rows). Times are CPU seconds of this
process (the machine is shared: wall time says more about the neighbours), per simulated hour,
and extrapolated to a 9-hour run; the file size per simulated hour.

    python benchmarks/simulate_speed.py                  # about 2 minutes of CPU
    python benchmarks/simulate_speed.py --thermal-s 3600 --full-s 600 --full-rate-s 120
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from kilnd.config import load_config
from kilnd.loop.clock import VirtualClock
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.daemon import Daemon
from kilnd.tools.simulate import TASKS, simulate, simulation_config


class Dropping:
    """A publisher that keeps nothing: the floor the writer is measured against."""

    def declare(self, suffix: str, unit: str = "") -> int:
        return 0

    def put(self, handle: int, value: object, quality: str = "good", ts: float | None = None, **extra: object) -> bool:
        return True

    def put_json(self, handle: int, obj: dict) -> bool:
        return True


def cpu(fn) -> float:
    t = time.process_time()
    fn()
    return time.process_time() - t


def case(name: str, seconds: float, only: str | None, full_rate: bool, tmp: Path) -> None:
    cfg = load_config(None)
    out = tmp / f"{name}.csv"
    rec = cpu(lambda: simulate(cfg, seconds, out, full_rate=full_rate, only=only, t0=1.75e9, overwrite=True))
    size = out.stat().st_size
    out.unlink()

    def dropping() -> None:
        run_cfg = simulation_config(cfg, full_rate)
        daemon = Daemon(run_cfg, Dropping(), clock=VirtualClock())
        runners = [r for r in daemon.runners if r.task.name in ((only,) if only else TASKS)]
        VirtualScheduler(runners, daemon.clock).run(seconds)

    floor = cpu(dropping)
    per_h = 3600.0 / seconds
    print(
        f"{name:34s} {seconds:7.0f} s | {rec * per_h:8.1f} s/h {rec * per_h * 9 / 60:7.1f} min | "
        f"{floor * per_h:8.1f} s/h | {100 * (rec - floor) / rec:5.1f} % | {size * per_h / 1e6:7.1f} MB/h"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--thermal-s", type=float, default=3600.0, help="simulated seconds of the thermal-only case")
    p.add_argument("--full-s", type=float, default=300.0, help="of both tasks at the publish rate")
    p.add_argument("--full-rate-s", type=float, default=60.0, help="of both tasks, every cycle recorded")
    args = p.parse_args(argv)
    python = sys.version.split()[0]
    print(f"lab kiln (drive 1 kHz publishing 50 Hz, thermal 1 Hz, 10 slices); {os.cpu_count()} CPUs, Python {python}")
    print(f"{'case':34s} {'run':>9s} | {'CPU, recording':>21s} | {'no writer':>10s} | {'writer':>7s} | {'file':>10s}")
    print(f"{'':34s} {'':9s} | {'per hour':>10s} {'9 h':>10s} | {'per hour':>10s} | {'share':>7s} | {'per hour':>10s}")
    with tempfile.TemporaryDirectory(prefix="kilnd-simspeed-") as tmp:
        work = Path(tmp)
        case("thermal only (--only thermal)", args.thermal_s, "thermal", False, work)
        case("both tasks, publish rate", args.full_s, None, False, work)
        case("both tasks, --full-rate", args.full_rate_s, None, True, work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
