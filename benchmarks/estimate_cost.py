"""Cost of ``kilnd estimate`` (not a test): the least-squares pipeline over a 9-hour recording of
the lab kiln's ten slices at 1 Hz (the simulated RC plant, a slowly varying heat rate, 0.5 degC
thermocouple noise), built in memory. Prints the CPU time of estimate() (process time: the
machine's other load does not count) and slice 1's result.

    python benchmarks/estimate_cost.py      # about 20 s
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from kilnd.config import DEFAULT_CONFIG, load_config
from kilnd.tools.csv_format import Recording
from kilnd.tools.estimate import estimate
from sim_hardware.plant.thermal import ThermalPlant


def recording(cfg, hours: float = 9.0) -> Recording:
    rc = cfg.slice_rc()
    plant = ThermalPlant(rc, 25.0, 25.0)
    n, m = int(hours * 3600), rc.n
    rng = np.random.default_rng(1)
    cols = {f"thermal/slice/{i}/{k}": np.empty(n) for i in range(1, m + 1) for k in ("t1", "t2", "t3")}
    heat = {f"sim/thermal/slice/{i}/q": np.empty(n) for i in range(1, m + 1)}
    for k in range(n):
        q = np.full(m, 800.0 + 200.0 * math.sin(2 * math.pi * k / 7200.0))
        plant.step(1.0, q)
        for i in range(m):
            for node, v in (("t1", plant.t1), ("t2", plant.t2), ("t3", plant.t3)):
                cols[f"thermal/slice/{i + 1}/{node}"][k] = v[i] + 0.5 * rng.standard_normal()
            heat[f"sim/thermal/slice/{i + 1}/q"][k] = q[i]
    return Recording.from_arrays(np.arange(1, n + 1, dtype=float), {**cols, **heat})


def main() -> int:
    cfg = load_config(DEFAULT_CONFIG)
    rec = recording(cfg)
    t0 = time.process_time()
    est = estimate(cfg, rec)
    cpu = time.process_time() - t0
    s = est.slices[0]
    print(f"kilnd estimate, {len(rec)} rows x {len(est.slices)} slices: {cpu:.2f} s CPU")
    print(
        "slice 1: " + ", ".join(f"{p} {s.value[p]:.5g} (+-{s.rel_se[p] * 100:.2g} %)" for p in ("r1", "c1", "r2", "c2"))
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
