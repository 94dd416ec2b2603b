"""The thermal task's cycle with every observer input good takes a path without masks: it must
give what the general path gives, cycle by cycle, on a run where inputs come and go."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import load_config, parse_config
from kilnd.tasks.thermal import ThermalTask

pytestmark = pytest.mark.unit


class Readings:
    """Hardware that fills the image with steady temperatures plus noise and a heat-rate swing;
    some cycles lose inputs (quality bad), most have all of them."""

    truth: list = []

    def __init__(self, task: ThermalTask, rc, seed: int) -> None:
        nodes = dict(zip(("t1", "t2", "t3", "t4"), rc.steady_state(np.full(rc.n, 500.0), 25.0)))
        base = []
        for p in task.image.inputs:
            if p.signal.startswith("thermal/slice/"):
                k, node = p.signal.split("/")[2:4]
                base.append(nodes[node][int(k) - 1])
            else:
                base.append({"burner/fuel_flow": 18.0, "burner/air_flow": 180.0}.get(p.signal, 1000.0))
        self.base = np.array(base)
        self.rng = np.random.default_rng(seed)
        self.fuel = [i for i, p in enumerate(task.image.inputs) if p.signal == "burner/fuel_flow"]

    def open(self) -> None: ...
    def close(self) -> None: ...
    def write(self, t, dt, image) -> None: ...

    def read(self, t, dt, image) -> None:
        v = self.base + 0.5 * self.rng.standard_normal(self.base.shape)
        v[self.fuel] += 4.0 * np.sin(t / 7.0)
        q = np.zeros(len(v), dtype=np.int8)
        if self.rng.random() < 0.3:
            q[self.rng.random(len(v)) < 0.05] = 2  # bad
        image.value[:] = v
        image.quality[:] = q


def _task(cfg, seed, fast: bool) -> ThermalTask:
    task = ThermalTask(cfg.thermal_part(), None, MemoryPublisher())  # type: ignore[arg-type]
    task.hw = Readings(task, cfg.slice_rc(), seed)
    if not fast:
        task._step_all_good = lambda *a: False  # the general path every cycle
    task.start(0.0)
    return task


@pytest.mark.parametrize("method", ["rise", "kalman"])
def test_the_all_good_cycle_matches_the_general_path(method):
    raw = load_config(None).model_dump()
    tmpl = raw["thermal"]["slices"][0]
    raw["thermal"]["slices"] = [copy.deepcopy(tmpl) for _ in range(5)]
    for k, s in enumerate(raw["thermal"]["slices"]):
        for j, node in enumerate(("t1", "t2", "t3", "t4")):
            s[node] = dict(s[node], channel=f"AIN{1000 + 4 * k + j}")
    for p in raw["pyrometers"]:
        p["slice"] = min(p["slice"], 5)
    if method == "kalman":
        raw["thermal"]["method"] = "kalman"
        raw["thermal"]["kalman"] = {"q_heat": 3.0}
    raw["thermal"]["estimator"].update(enabled=True, beta=0.5)
    raw["sim"]["faults"] = []
    cfg = parse_config(raw)
    fast, general = _task(cfg, 4, True), _task(cfg, 4, False)
    taken = 0
    for c in range(300):
        t = float(c)
        for task in (fast, general):
            task.read(t, 1.0)
            task.compute(t, 1.0)
        taken += fast._all_running and not (np.asarray(fast.image.quality) == 2).any()
        for name in ("t1_hat", "q_hat", "q_virtual", "q_virtual_q", "hottest_c"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(general, name), err_msg=name)
        for name in ("values", "info"):
            np.testing.assert_array_equal(getattr(fast.estimation, name), getattr(general.estimation, name))
    assert 100 < taken < 300  # both paths were taken
