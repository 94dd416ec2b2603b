"""How long `kilnd tune` takes on a 9-hour recording (a script, not a test; prints figures).

Writes a simulated 9-hour, 1 s recording of the shipped lab kiln's ten slices (0.5 degC
thermocouple noise, a staircase of wall heat per slice, the ground truth T1 so that the gains are
cross-validated too) into a temporary directory, runs `kilnd tune` on it in this process and
prints the wall-clock and CPU time of the run (CPU time is the steadier figure on a shared
machine) and what it chose.

    .venv/bin/python benchmarks/tune.py [--hours 9]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from kilnd.config import load_config
from kilnd.tools.csv_format import write_history
from kilnd.tools.tune import main as tune_main
from sim_hardware.thermal_recording import slice_recording, staircase_heat


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", type=float, default=9.0)
    args = p.parse_args()
    cfg = load_config()
    rc = cfg.slice_rc()
    heat = np.column_stack(
        [
            staircase_heat(args.hours, 1.0, 100 + i, q0=5600.0 * sl.heat_share, dwell_s=1200.0 if i % 2 else 3600.0)
            for i, sl in enumerate(cfg.thermal.slices)
        ]
    )
    rec = slice_recording(rc, heat, 1.0, 0.5, seed=7)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rec.csv"
        write_history(
            path, {n: list(zip(rec.t.tolist(), rec.values[n].tolist(), ["good"] * len(rec.t))) for n in rec.signals}
        )
        size = path.stat().st_size / 1e6
        wall, cpu = time.perf_counter(), time.process_time()
        code = tune_main([str(path), "--out", str(Path(tmp) / "tuned.toml")])
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(
        f"\nkilnd tune on {args.hours:g} h x {rc.n} slices at 1 s ({len(rec.t)} rows, {size:.0f} MB of CSV): "
        f"{wall:.1f} s wall-clock, {cpu:.1f} s CPU (exit {code})"
    )
    return code


if __name__ == "__main__":
    sys.exit(main())
