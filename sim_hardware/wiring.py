"""The simulated kiln's wiring: what each configured device channel carries, in device units.

Built from the daemon's own config, so the channel a thermocouple is configured on is the channel
the simulation puts that thermocouple's signal on. Sources give what the device's input sees:

    kind "thermocouple"  deg C, linearised (what a T7's AIN#_EF_READ_A returns), noise included
    kind "current"       loop current in mA (pyrometers, mass-flow transmitters)
    kind "voltage"       volts at an analog input (the LEM armature-current sensor's output)
    kind "counter"       a signed 32-bit quadrature count (the motor encoder)

and sinks take what the device's output drives (kind "voltage": the drive command in volts).
The in-process backend and the protocol emulators (Modbus TCP T7, DAQmx gRPC, serial MFC) read
the same sources, so every backend sees one plant through one wiring. Every source reads through
the wiring's per-channel fault table (`faults`, sim_hardware.sensor_faults), so a fault set on it
shows in every backend on this plant.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kilnd.config.root import KilndConfig
from kilnd.io import scaling
from kilnd.signals.points import Point
from sim_hardware.kiln import SimDrive, SimThermal
from sim_hardware.sensor_faults import SensorFaults

_SLICE = re.compile(r"^thermal/slice/(\d+)/(t[1-4])$")
_PYRO = re.compile(r"^pyrometer/(\d+)/temperature$")


@dataclass(frozen=True)
class Source:
    point: Point
    kind: str
    read: Callable[[], float]
    part: str  # "thermal" or "drive": which part of the plant a read needs advanced
    raw: Callable[[], float] | None = None  # the same read without the fault table (none set)
    tc_at: tuple[str, int] | None = None  # a slice thermocouple: (node, slice index)


@dataclass(frozen=True)
class Sink:
    point: Point
    kind: str
    write: Callable[[float], None]


class Wiring:
    def __init__(self, cfg: KilndConfig, thermal: SimThermal, drive: SimDrive) -> None:
        self.cfg = cfg
        self.thermal = thermal
        self.drive = drive
        self.temps: dict[str, object] = {}
        self.snapshot_thermal()
        self.faults = SensorFaults()
        d_in, d_out = cfg.drive_points()
        self.sources: dict[tuple[str, str], Source] = {}
        clocks = {"thermal": lambda: thermal.t, "drive": lambda: drive.plant.time_s}
        for part, points, make in (
            ("thermal", cfg.thermal_points(), self._thermal_source),
            ("drive", d_in, self._drive_source),
        ):
            for p in points:
                kind, raw = make(p)
                read = self.faults.wrap(p.device, p.channel, p.signal, kind, raw, clocks[part])
                m = _SLICE.match(p.signal)
                tc_at = (m[2], int(m[1]) - 1) if m else None
                self.sources[(p.device, p.channel)] = Source(p, kind, read, part, raw, tc_at)
        self.sinks = {(p.device, p.channel): Sink(p, "voltage", self._command_sink(p)) for p in d_out}

    def source(self, device: str, channel: str) -> Source | None:
        return self.sources.get((device, channel))

    def sink(self, device: str, channel: str) -> Sink | None:
        return self.sinks.get((device, channel))

    def channels(self, device: str) -> list[str]:
        return [c for d, c in list(self.sources) + list(self.sinks) if d == device]

    def snapshot_thermal(self) -> None:
        """Take the slice temperatures once per thermal read (the plant's arrays are copies)."""
        p = self.thermal.plant
        self.temps = {"t1": p.t1, "t2": p.t2, "t3": p.t3, "t4": p.t4}

    def _thermal_source(self, p: Point) -> tuple[str, Callable[[], float]]:
        sim = self.thermal
        m = _SLICE.match(p.signal)
        if m:
            i, node = int(m[1]) - 1, m[2]
            return "thermocouple", lambda: float(sim.tc.read(self.temps[node][i]))
        m = _PYRO.match(p.signal)
        if m:
            k = int(m[1]) - 1
            pyro, sl = sim.pyrometers[k], sim.pyrometer_slice[k]
            return "current", lambda: pyro.current_ma(self.temps["t1"][sl])
        if p.signal in ("burner/fuel_flow", "burner/air_flow"):
            loop, mfc = (
                (sim.fuel_loop, sim.burner.fuel) if p.signal == "burner/fuel_flow" else (sim.air_loop, sim.burner.air)
            )
            return "current", lambda: loop.current_ma(mfc.flow)
        raise ValueError(f"the simulated kiln has no sensor for '{p.signal}'")

    def _drive_source(self, p: Point) -> tuple[str, Callable[[], float]]:
        sim = self.drive
        if p.kind == "encoder":
            cpr = p.params["counts_per_rev"]
            return "counter", lambda: float(sim.plant.encoder_count(cpr))
        if p.kind == "analog" and p.signal == "drive/armature_current":
            scale, offset = p.params["scale"], p.params["offset_v"]
            # The LEM sensor's output voltage: the driver's (v - offset) * scale gives amps.
            return "voltage", lambda: sim.current_sensor.read(sim.plant.i_a) / scale + offset
        raise ValueError(f"the simulated drive has no sensor for '{p.signal}'")

    def _command_sink(self, p: Point) -> Callable[[float], None]:
        fs, fs_v, zero = p.params["full_scale"], p.params["full_scale_v"], p.params["zero_v"]
        sim = self.drive

        def write(volts: float) -> None:
            # What the drive's command input makes of the volts it receives (clamped like an ADC).
            v = max(zero - fs_v, min(zero + fs_v, volts))
            sim.command = scaling.volts_to_value(v, fs, fs_v, zero)

        return write


class WallClockKiln:
    """The plant for the protocol emulators: advanced to the wall clock on demand, under a lock.

    Emulators call `sync(now)` once per request, so the plant runs exactly as far as time has
    passed whether the daemon polls at 1 kHz or not at all (a long gap is just a long step).
    The plant is the config's: the lab kiln, or for a config with [sections] the production kiln
    (sim_hardware/production.py's wiring: its thermal part is the ProductionKiln, whose scanner
    sim_hardware.scanner_wiring serves). Plant time 0 is monotonic time `t0`.
    """

    def __init__(self, wiring: Wiring, now: float) -> None:
        self.wiring = wiring
        self.faults = self.wiring.faults  # per-channel sensor faults, seen by every emulator
        self.lock = threading.RLock()
        self.t0 = now
        self._t_thermal = now
        self._t_drive = now

    @classmethod
    def from_config(cls, cfg: KilndConfig, seed: int | None = None) -> WallClockKiln:
        """The config's simulated kiln from now on: thermal and drive parts with their own random
        streams from ``seed`` (default the config's ``sim.seed``)."""
        if cfg.sim is None:
            raise ValueError("the simulated kiln needs the config's [sim] table")
        streams = np.random.SeedSequence(cfg.sim.seed if seed is None else seed).spawn(2)
        drive = SimDrive(cfg, np.random.default_rng(streams[1]))
        if cfg.sections is not None:
            from sim_hardware.production import production_wiring

            return cls(production_wiring(cfg, drive, np.random.default_rng(streams[0])), time.monotonic())
        thermal = SimThermal(cfg, np.random.default_rng(streams[0]))
        return cls(Wiring(cfg, thermal, drive), time.monotonic())

    def sync(self, now: float, parts: tuple[str, ...] = ("thermal", "drive")) -> None:
        with self.lock:
            if "drive" in parts and now > self._t_drive:
                self.wiring.drive.advance(now - self._t_drive)
                self._t_drive = now
            if "thermal" in parts and now > self._t_thermal:
                self.wiring.thermal.advance(now - self._t_thermal)
                self._t_thermal = now
                self.wiring.snapshot_thermal()
