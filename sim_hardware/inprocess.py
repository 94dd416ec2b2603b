"""The in-process simulated backend ('sim' in kilnd's registry).

Each task gets a Hardware object on one shared simulated kiln. read() advances the task's part
of the plant to the time of the read (lockstep with whatever clock drives the loop, real or
virtual), then samples the wiring's sources in device units (deg C, loop mA, volts, counts) and
scales them to engineering units with the functions the real drivers use (kilnd.io.scaling).
write() turns the command into output volts and hands them to the wiring's sink.

Sensor faults for fault-injection tests: `backend.faults` (a sim_hardware.sensor_faults table,
one per backend, reached from a test as `load_backend(cfg).faults` or `Daemon(...).backend.faults`)
takes `set(device, channel, mode, value)`, `set_signal(signal, mode, value)` and
`schedule(..., at_s=, until_s=)`; the config's [[sim.faults]] entries are scheduled on it at
construction, so a `kilnd run` subprocess on the 'sim' backend can have them too.
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.config.root import KilndConfig
from kilnd.io import scaling
from kilnd.io.hardware import TruthSignal
from kilnd.io.image import IOImage
from kilnd.runtime.backends import BackendError
from kilnd.signals.names import slice_key
from kilnd.signals.points import Point
from sim_hardware.kiln import SimDrive, SimThermal
from sim_hardware.sensor_faults import SensorFaultError, SensorFaults
from sim_hardware.wiring import Source, Wiring

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


def to_engineering(src: Source) -> tuple[float, int]:
    """One source's reading in engineering units with its quality, as a driver would scale it."""
    p, raw = src.point, src.read()
    if src.kind == "thermocouple":
        return scaling.thermocouple(raw)
    if src.kind == "current":
        return scaling.current_to_value(raw, p.params["low"], p.params["high"])
    if src.kind == "voltage":
        return scaling.analog(raw, p.params["scale"], p.params["offset_v"])
    return raw, scaling.GOOD  # counter


class SimBackend:
    def __init__(self, cfg: KilndConfig) -> None:
        seeds = np.random.SeedSequence(cfg.sim.seed).spawn(2)
        self.cfg = cfg
        self.thermal = SimThermal(cfg, np.random.default_rng(seeds[0]))
        self.drive = SimDrive(cfg, np.random.default_rng(seeds[1]))
        self.wiring = Wiring(cfg, self.thermal, self.drive)
        self.faults: SensorFaults = self.wiring.faults
        try:
            self.faults.schedule_config(cfg.sim.faults)
        except SensorFaultError as exc:
            raise BackendError(str(exc)) from None

    def hardware(self, task: str, inputs: list[Point], outputs: list[Point]):
        if task == "thermal":
            return SimThermalHardware(self.wiring, inputs)
        if task == "drive":
            return SimDriveHardware(self.wiring, inputs, outputs, self.cfg.drive.gear_ratio)
        raise ValueError(f"the simulated kiln has no hardware for task '{task}'")


def create(cfg: KilndConfig):
    """The simulated lab kiln, or for a config with [sections] the production kiln
    (sim_hardware/production.py)."""
    if cfg.sections is not None:
        from sim_hardware.production import ProductionBackend

        return ProductionBackend(cfg)
    return SimBackend(cfg)


class _Lockstep:
    """Advance the plant by the time elapsed since the previous read."""

    def __init__(self) -> None:
        self._t_last: float | None = None

    def elapsed(self, t: float) -> float:
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        return max(dt, 0.0)


def _sources(wiring: Wiring, points: list[Point]) -> list[Source]:
    out = []
    for p in points:
        src = wiring.source(p.device, p.channel)
        if src is None:
            raise ValueError(f"the simulated kiln has nothing on {p.device}:{p.channel} ({p.signal})")
        out.append(src)
    return out


class SimThermalHardware:
    def __init__(self, wiring: Wiring, inputs: list[Point]) -> None:
        self.wiring = wiring
        self.sim = wiring.thermal
        self.clock = _Lockstep()
        self._sources = _sources(wiring, inputs)
        self.truth = self._truth_signals(self.sim.rc.n)

    def _truth_signals(self, n: int) -> list[TruthSignal]:
        sim, temps, out = self.sim, self.wiring, []
        for i in range(n):
            for node in ("t1", "t2", "t3", "t4"):
                out.append(
                    TruthSignal(slice_key(i + 1, node), "degC", lambda node=node, i=i: float(temps.temps[node][i]))
                )
            # The heat going in over the coming step (what the plant's next step will apply).
            out.append(TruthSignal(slice_key(i + 1, "q"), "W", lambda i=i: float(sim.burner.heat_to_slices()[i])))
        for k, sl in enumerate(sim.pyrometer_slice):
            out.append(
                TruthSignal(f"pyrometer/{k + 1}/temperature", "degC", lambda sl=sl: float(temps.temps["t1"][sl]))
            )
        out.append(TruthSignal("burner/fuel_flow", "SLPM", lambda: sim.burner.fuel.flow))
        out.append(TruthSignal("burner/air_flow", "SLPM", lambda: sim.burner.air.flow))
        return out

    def open(self) -> None:
        self.wiring.snapshot_thermal()

    def read(self, t: float, dt: float, image: IOImage) -> None:
        self.sim.advance(self.clock.elapsed(t))
        self.wiring.snapshot_thermal()
        value, quality, stamp = image.value, image.quality, image.stamp
        for i, src in enumerate(self._sources):
            value[i], quality[i] = to_engineering(src)
            stamp[i] = t

    def write(self, t: float, dt: float, image: IOImage) -> None:
        pass

    def close(self) -> None:
        pass

    def health(self) -> dict[str, str]:
        return {"sim": "ok"}


class SimDriveHardware:
    def __init__(self, wiring: Wiring, inputs: list[Point], outputs: list[Point], gear: float) -> None:
        self.sim = wiring.drive
        self.clock = _Lockstep()
        self._sources = _sources(wiring, inputs)
        self._sinks = []
        for p in outputs:
            sink = wiring.sink(p.device, p.channel)
            if sink is None:
                raise ValueError(f"the simulated kiln has nothing on {p.device}:{p.channel} ({p.signal})")
            self._sinks.append((sink, p.params["full_scale"], p.params["full_scale_v"], p.params["zero_v"]))
        plant = self.sim.plant
        rpm = RPM_PER_RAD_S / gear
        self.truth = [
            TruthSignal("drive/speed", "rpm", lambda: plant.omega_m * rpm),
            TruthSignal("drive/motor_speed", "rad/s", lambda: plant.omega_m),
            TruthSignal("drive/armature_current", "A", lambda: plant.i_a),
            TruthSignal("drive/torque", "N*m", lambda: plant.load_torque),
            TruthSignal("drive/kiln_torque", "N*m", lambda: plant.load_torque * gear),
        ]

    def open(self) -> None:
        pass

    def read(self, t: float, dt: float, image: IOImage) -> None:
        self.sim.advance(self.clock.elapsed(t))
        value, quality, stamp = image.value, image.quality, image.stamp
        for i, src in enumerate(self._sources):
            value[i], quality[i] = to_engineering(src)
            stamp[i] = t

    def write(self, t: float, dt: float, image: IOImage) -> None:
        for i, (sink, fs, fs_v, zero) in enumerate(self._sinks):
            sink.write(scaling.analog_out(image.out[i], fs, fs_v, zero))
            image.out_quality[i] = scaling.GOOD

    def close(self) -> None:
        pass

    def health(self) -> dict[str, str]:
        return {"sim": "ok"}
