"""Hours of the production kiln in seconds: the section task (kilnd.tasks.sections) against the
simulated production kiln on virtual time, without the drive train (the kiln turns at a speed
profile), recording per revolution what the observers were fed and the plant's truth. For the
accuracy benchmark (benchmarks/production.py) and the slow tests.

    rec = run_sections(cfg, hours=8, speed=[(0, 2.0)])
    rec.ti_hat, rec.ti_true          # (revolutions, N)
    replay(rec, observers)           # another estimator on the same inputs
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kilnd.bus.memory import MemoryPublisher
from kilnd.config.root import KilndConfig
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.tasks.sections import SectionTask
from sim_hardware.production import ProductionBackend

__all__ = ["Record", "replay", "run_sections"]


@dataclass
class Record:
    """Per revolution the observers stepped on (the first row is their reset)."""

    t: list[float] = field(default_factory=list)  # plant time, s
    dt: list[float] = field(default_factory=list)
    ts_in: list[np.ndarray] = field(default_factory=list)  # what the observers were fed
    fresh: list[np.ndarray] = field(default_factory=list)  # sections with a usable mean
    ti_hat: list[np.ndarray] = field(default_factory=list)
    q_hat: list[np.ndarray] = field(default_factory=list)
    ti_std: list[np.ndarray] = field(default_factory=list)
    q_ts: list[np.ndarray] = field(default_factory=list)  # quality of the published ts
    q_est: list[np.ndarray] = field(default_factory=list)  # quality of the published estimates
    ti_true: list[np.ndarray] = field(default_factory=list)
    q_true: list[np.ndarray] = field(default_factory=list)
    ts_true: list[np.ndarray] = field(default_factory=list)
    ts_seen: list[np.ndarray] = field(default_factory=list)  # the true mean of what the scanner sees
    flame_m: list[float] = field(default_factory=list)
    ambient: float = 25.0
    task: SectionTask | None = None
    backend: ProductionBackend | None = None
    publisher: MemoryPublisher | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.array(v) for k, v in self.__dict__.items() if isinstance(v, list)}


def _record(rec: Record, task: SectionTask, backend: ProductionBackend) -> None:
    """After each revolution the observers stepped on: what they got, what they gave, the truth."""
    k = backend.kiln
    rec.t.append(k.t)
    rec.dt.append(task.step_dt)
    rec.ts_in.append(task.ts.copy())
    rec.fresh.append(task.fresh.copy())
    rec.ti_true.append(k.section_ti())
    rec.q_true.append(k.section_q())
    rec.ts_true.append(k.section_ts())
    rec.ts_seen.append(k.section_ts_seen())
    rec.flame_m.append(k.zone.z_f)
    rec.ti_hat.append(task.ti_hat.copy())
    rec.q_hat.append(task.q_hat.copy())
    std = task.obs.ti_std
    rec.ti_std.append(np.full(task.n, np.nan) if std is None else np.array(std))
    rec.q_ts.append(task.q_ts.copy())
    rec.q_est.append(task.q_est.copy())


def run_sections(
    cfg: KilndConfig,
    hours: float,
    speed: list[tuple[float, float]],
    rate_hz: float = 0.2,
    keep_history: bool = False,
) -> Record:
    """Run the section task for `hours` of kiln time; the task looks for a revolution every
    1/rate_hz s (the observers' dt is the scanner's, whatever the task's rate). keep_history:
    the memory publisher keeps every sample (rec.publisher.history)."""
    data = cfg.model_dump()
    data["loop"]["thermal"] = {"rate_hz": rate_hz}
    cfg = KilndConfig.model_validate(data)
    backend = ProductionBackend(cfg, speed_profile=speed)
    part = cfg.sections_part()
    pub = MemoryPublisher(keep_history=keep_history)
    task = SectionTask(part, backend.hardware("thermal", part.inputs, []), pub)
    rec = Record(ambient=part.sections.ambient_c, task=task, backend=backend, publisher=pub)
    task.on_revolution = lambda task: _record(rec, task, backend)
    clock = VirtualClock()
    VirtualScheduler([TaskRunner(task, clock)], clock).run(hours * 3600.0)
    return rec


def replay(rec: Record, observers) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_I hat, q hat, T_I std (NaN for RISE)) of another estimator (the section task's
    observer interface: kilnd.tasks.section_observers) on the recorded inputs."""
    ti, q, std = [], [], []
    for k, (ts, dt, ok) in enumerate(zip(rec.ts_in, rec.dt, rec.fresh)):
        if k == 0:
            observers.reset(ts, rec.ambient)
        else:
            observers.step(ts, rec.ambient, dt, ok)
        ti.append(np.array(observers.ti_hat))
        q.append(np.array(observers.q_hat))
        s = observers.ti_std
        std.append(np.full(len(ts), np.nan) if s is None else np.array(s))
    return np.array(ti), np.array(q), np.array(std)
