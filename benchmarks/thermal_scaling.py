"""Benchmark (not a test): the thermal task's cycle against the number of slices, with the
per-slice step in numpy and in compiled kernels (thermal.kernels; numba, the jit extra).

A config with N copies of the lab kiln's slice 1 on channels of their own; the task's image is
filled each cycle with the slices' steady temperatures plus 0.5 degC of noise, every input good
(a hardware object that only fills the image: the simulated plant is not what is measured).
For RISE, the Kalman filter on its steady-state gain, and each with the least-squares estimator,
numpy and compiled interleaved (each N and method in both before the next), repeated: per cycle
the minimum over the repeats of the median of the validator (in read), compute (the whole
`ThermalTask.compute`), the algorithm steps alone (`obs.step`, `estimation.step`, inside compute)
and publish into a MemoryPublisher; then compute compiled / numpy. `--startup`: the kernels'
start-up cost at 10 000 slices in fresh processes: numba's import, the first compile (an empty
cache) and the load from its cache.

    python benchmarks/thermal_scaling.py                 # N = 1, 10, 100, 1000, 10000
    python benchmarks/thermal_scaling.py 10 10000 --repeats 5
    python benchmarks/thermal_scaling.py --startup
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import load_config, parse_config
from kilnd.tasks.thermal import ThermalTask


def make_cfg(n: int, method: str, estimator: bool, kernels: str = "numpy"):
    raw = load_config(None).model_dump()
    raw["thermal"]["kernels"] = kernels
    tmpl = raw["thermal"]["slices"][0]
    slices = []
    for k in range(n):
        s = copy.deepcopy(tmpl)
        for j, node in enumerate(("t1", "t2", "t3", "t4")):
            s[node] = dict(s[node], channel=f"AIN{1000 + 4 * k + j}")
        s["heat_share"] = 1.0 / n
        slices.append(s)
    raw["thermal"]["slices"] = slices
    for p in raw["pyrometers"]:
        p["slice"] = min(p["slice"], n)
    if method == "kalman":
        raw["thermal"]["method"] = "kalman"
        raw["thermal"]["kalman"] = {"q_heat": 3.0}
    raw["thermal"]["estimator"]["enabled"] = estimator
    raw["sim"]["faults"] = []
    return parse_config(raw)


class FilledImage:
    """Hardware that fills the image with steady temperatures + noise (all good)."""

    truth: list = []

    def __init__(self, task: ThermalTask, cfg) -> None:
        rc = cfg.slice_rc()
        t1, t2, t3, t4 = rc.steady_state(np.full(rc.n, 500.0), 25.0)
        nodes = {"t1": t1, "t2": t2, "t3": t3, "t4": t4}
        base = []
        for p in task.image.inputs:
            if p.signal.startswith("thermal/slice/"):
                k, node = p.signal.split("/")[2:4]
                base.append(nodes[node][int(k) - 1])
            else:
                base.append({"burner/fuel_flow": 18.0, "burner/air_flow": 180.0}.get(p.signal, 1000.0))
        self.base = np.array(base)
        self.rng = np.random.default_rng(0)

    def open(self) -> None: ...
    def close(self) -> None: ...
    def write(self, t, dt, image) -> None: ...
    def health(self) -> dict:
        return {}

    def read(self, t, dt, image) -> None:
        v = self.base + 0.5 * self.rng.standard_normal(self.base.shape)
        if isinstance(image.value, list):  # (a list image: how the thermal task's was before)
            image.value[:] = v.tolist()
            image.quality[:] = [0] * len(v)
        else:
            image.value[:] = v
            image.quality[:] = 0


def bench(n: int, method: str, estimator: bool, cycles: int, steady: bool, kernels: str = "numpy") -> dict[str, float]:
    cfg = make_cfg(n, method, estimator, kernels)
    part = cfg.thermal_part()
    task = ThermalTask(part, None, MemoryPublisher())  # type: ignore[arg-type]
    task.hw = FilledImage(task, cfg)
    task.start(0.0)
    acc = {"obs": 0.0, "est": 0.0}

    def timed(obj, name, key):
        f = getattr(obj, name)

        def w(*a, **k):
            t0 = time.perf_counter()
            r = f(*a, **k)
            acc[key] += time.perf_counter() - t0
            return r

        setattr(obj, name, w)

    timed(task.obs, "step", "obs")
    if task.estimation is not None:
        timed(task.estimation, "step_estimated" if hasattr(task.estimation, "step_estimated") else "step", "est")
    rows: dict[str, list[float]] = {"validator": [], "compute": [], "obs.step": [], "estimator": [], "publish": []}
    for c in range(cycles):
        t = float(c)
        task.hw.read(t, 1.0, task.image)
        t0 = time.perf_counter()
        task.validator.apply(t)
        t1 = time.perf_counter()
        acc["obs"] = acc["est"] = 0.0
        task.compute(t, 1.0)
        t2 = time.perf_counter()
        task.publish(t, 1.7e9 + t)
        t3 = time.perf_counter()
        if c == 3 and steady and hasattr(task.obs, "kf"):
            kf = task.obs.kf  # straight to the steady state (it takes minutes of cycles to get there)
            kf._p[:] = kf._cur.p_filt
            kf.at_steady_state[:] = True
        if c < 5:
            continue
        rows["validator"].append(t1 - t0)
        rows["compute"].append(t2 - t1)
        rows["obs.step"].append(acc["obs"])
        rows["estimator"].append(acc["est"])
        rows["publish"].append(t3 - t2)
    out = {k: statistics.median(v) * 1e3 for k, v in rows.items()}
    out["compute min"] = min(rows["compute"]) * 1e3
    return out


COLS = ("validator", "compute", "compute min", "obs.step", "estimator", "publish")
CASES = (("rise", False, False), ("kalman", False, True), ("rise", True, False), ("kalman", True, True))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("n", nargs="*", type=int, default=[1, 10, 100, 1000, 10000])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--startup", action="store_true", help="the compiled kernels' start-up cost instead")
    args = p.parse_args()
    if args.startup:
        return startup()
    from kilnd.algorithms import jit

    modes = ("numpy", "compiled") if jit.ENABLED else ("numpy",)
    best: dict[tuple, dict[str, float]] = {}
    for _ in range(args.repeats):
        for method, est, steady in CASES:
            for n in args.n:
                for mode in modes:
                    r = bench(n, method, est, 40 if n <= 1000 else 20, steady, mode)
                    key = (method, est, steady, n, mode)
                    best[key] = {c: min(v, best.get(key, r)[c]) for c, v in r.items()}
    print(f"{'method':14s} {'N':>6s} {'kernels':>8s} " + " ".join(f"{c:>11s}" for c in COLS) + "    ratio")
    for method, est, steady in CASES:
        name = method + ("(ss)" if steady else "") + ("+LS" if est else "")
        for n in args.n:
            for mode in modes:
                r = best[(method, est, steady, n, mode)]
                ratio = r["compute"] / best[(method, est, steady, n, "numpy")]["compute"]
                print(f"{name:14s} {n:6d} {mode:>8s} " + " ".join(f"{r[c]:11.3f}" for c in COLS) + f"  {ratio:7.2f}")
    print(f"(ms per cycle: the minimum over {args.repeats} repeats of each median; ratio: compute / numpy's)")
    return 0


_STARTUP = """
import sys, time
sys.path.insert(0, "benchmarks")
t0 = time.perf_counter()
from kilnd.algorithms import jit, rise_kernels, slice_kernels
jit.compile_kernels()
t1 = time.perf_counter()
import thermal_scaling as ts
from kilnd.bus.memory import MemoryPublisher
from kilnd.tasks.thermal import ThermalTask
cfg = ts.make_cfg(10000, "rise", True, "compiled")
task = ThermalTask(cfg.thermal_part(), None, MemoryPublisher())
task.hw = ts.FilledImage(task, cfg)
task.start(0.0)
print(f"{t1 - t0:.3f} {task.warm_up_s:.3f}")
"""


def startup() -> int:
    """numba's import and the kernels' warm-up in fresh processes: an empty cache (compile),
    then the same cache (load), three times each."""
    rows = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            for what in ("compile", "cache load"):
                out = subprocess.run(
                    [sys.executable, "-c", _STARTUP], env=env, capture_output=True, text=True, check=True
                ).stdout.split()
                rows.append((what, float(out[0]), float(out[1])))
    print(f"{'':12s} {'numba import':>13s} {'warm-up':>9s}   (s, 10 000 slices, RISE + least squares)")
    for what in ("compile", "cache load"):
        sel = [r for r in rows if r[0] == what]
        print(f"{what:12s} " + f"{min(r[1] for r in sel):13.3f} {min(r[2] for r in sel):9.3f}  (min of {len(sel)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
