"""The 'sim' backend for a config with ``[sections]``: the simulated production kiln
(sim_hardware/production_kiln.py) and the drive train (the lab's, with the config's Table 1
numbers), with the in-process hardware the tasks of such a config get.

The thermal hardware advances the kiln by the time since its last read (lockstep with the task's
clock, real or virtual) and, when the scanner has a new revolution, writes it into the image's
preallocated AxialProfile; the scalar inputs (flows, inlet, outlet) go through the wiring. The
scanner counts the kiln's revolutions from the drive plant's angle (a float written by the drive
task's thread), so its revolution period follows the kiln speed. Faults on the scanner's channel
([[sim.faults]] or ``backend.faults``): ``freeze`` makes it stuck (the same image again),
``open`` stops it.
"""

from __future__ import annotations

import numpy as np

from kilnd.config.root import KilndConfig
from kilnd.io import scaling
from kilnd.io.hardware import TruthSignal
from kilnd.io.image import IOImage
from kilnd.runtime.backends import BackendError
from kilnd.signals.names import (
    BURNER_AIR,
    BURNER_FUEL,
    INLET_TEMPERATURE,
    OUTLET_TEMPERATURE,
    SHELL_PROFILE,
    section_key,
)
from kilnd.signals.points import Point
from kilnd.signals.quality import Quality
from sim_hardware.kiln import SimDrive
from sim_hardware.production_kiln import DriveRotation, ProductionKiln, SpeedProfileRotation
from sim_hardware.sensor_faults import SensorFaultError
from sim_hardware.wiring import Source, Wiring

__all__ = ["ProductionBackend", "ProductionThermalHardware", "ProductionWiring"]

GOOD, BAD = int(Quality.GOOD), int(Quality.BAD)


class ProductionWiring(Wiring):
    """The lab wiring's drive channels, and the production kiln's thermal ones."""

    def __init__(self, cfg: KilndConfig, kiln: ProductionKiln, drive: SimDrive) -> None:
        self.kiln = kiln
        super().__init__(cfg, kiln, drive)  # type: ignore[arg-type]  # a production kiln for SimThermal

    def snapshot_thermal(self) -> None:
        pass  # the production kiln's sources read the plant directly

    def _thermal_source(self, p: Point):
        k = self.kiln
        if p.signal == SHELL_PROFILE:
            return "profile", lambda: float(k.scanner.counter)
        if p.signal in (BURNER_FUEL, BURNER_AIR):
            loop, mfc = (k.fuel_loop, k.fuel) if p.signal == BURNER_FUEL else (k.air_loop, k.air)
            return "current", lambda: loop.current_ma(mfc.flow)
        if p.signal == INLET_TEMPERATURE and k.inlet_loop is not None:
            loop_in = k.inlet_loop
            return "current", lambda: loop_in.current_ma(float(k.t_drv[0]))
        if p.signal == OUTLET_TEMPERATURE and k.outlet_loop is not None:
            loop_out = k.outlet_loop
            return "current", lambda: loop_out.current_ma(float(k.t_drv[-1]))
        raise ValueError(f"the simulated production kiln has no sensor for '{p.signal}'")


class ProductionThermalHardware:
    """The thermal task's hardware on the simulated production kiln: the scalar inputs through
    the wiring, the scanner's profile into the image's preallocated AxialProfile."""

    def __init__(self, wiring: ProductionWiring, inputs: list[Point]) -> None:
        self.wiring = wiring
        self.kiln = wiring.kiln
        self._t_last: float | None = None
        self._sources: list[tuple[int, Source]] = []
        self._profile: tuple[int, Point] | None = None
        for i, p in enumerate(inputs):
            if p.kind == "shell_profile":
                self._profile = (i, p)
                continue
            src = wiring.source(p.device, p.channel)
            if src is None:
                raise ValueError(f"the simulated kiln has nothing on {p.device}:{p.channel} ({p.signal})")
            self._sources.append((i, src))
        self.truth = self._truth_signals()
        self._status = "ok"
        self._order = np.argsort(self.kiln.scanner.positions_m, kind="stable")

    def _truth_signals(self) -> list[TruthSignal]:
        k, out = self.kiln, []
        cache: dict[str, tuple[float, np.ndarray]] = {}

        def per_section(name: str, fn):
            def read(i: int) -> float:
                hit = cache.get(name)
                if hit is None or hit[0] != k.t:
                    hit = cache[name] = (k.t, fn())
                return float(hit[1][i])

            return read

        ti, q, ts = per_section("ti", k.section_ti), per_section("q", k.section_q), per_section("ts", k.section_ts)
        for i in range(k.n):
            out.append(TruthSignal(section_key(i + 1, "ti"), "degC", lambda i=i: ti(i)))
            out.append(TruthSignal(section_key(i + 1, "q"), "W", lambda i=i: q(i)))
            out.append(TruthSignal(section_key(i + 1, "ts"), "degC", lambda i=i: ts(i)))
        centres = k.cfg.sections.centres() if k.cfg.sections is not None else np.zeros(k.n)
        out.append(TruthSignal("thermal/bzt", "degC", lambda: float(np.max(k.section_ti()))))
        out.append(TruthSignal("thermal/bzt_position", "m", lambda: float(centres[int(np.argmax(k.section_ti()))])))
        out.append(TruthSignal("kiln/flame_position", "m", lambda: float(k.zone.z_f)))
        out.append(TruthSignal(BURNER_FUEL, k.cfg.burner.fuel.span.unit, lambda: k.fuel.flow))
        return out

    def open(self) -> None:
        pass

    def read(self, t: float, dt: float, image: IOImage) -> None:
        elapsed = 0.0 if self._t_last is None else max(t - self._t_last, 0.0)
        self._t_last = t
        k = self.kiln
        if self._profile is not None:
            i, p = self._profile
            fault = self.wiring.faults.fault_at(p.device, p.channel, k.t)
            k.scanner.fault = {"freeze": "stuck", "open": "stopped"}.get(fault.mode) if fault is not None else None
        img = k.advance(elapsed)
        value, quality, stamp = image.value, image.quality, image.stamp
        for i, src in self._sources:
            value[i], quality[i] = _engineering(src)
            stamp[i] = t
        if self._profile is not None:
            i, p = self._profile
            if img is not None:  # in kiln metres, increasing (as a scanner driver hands it over)
                prof = image.profiles[p.signal]
                o = self._order
                q = np.where(img.valid[o], GOOD, BAD).astype(np.int8)
                prof.set(k.scanner.positions_m[o], img.mean[o], q, img.counter, img.time_s)
                stamp[i] = t - (k.t - img.time_s)  # when the revolution ended, on the task's clock
            # The point's value is the revolution counter; a stopped scanner reports a fault (a
            # stuck one does not know it is stuck: the task's gate finds out).
            value[i] = float(k.scanner.counter)
            quality[i] = BAD if k.scanner.fault == "stopped" else GOOD
            self._status = "ok" if k.scanner.fault is None else f"scanner {k.scanner.fault}"

    def write(self, t: float, dt: float, image: IOImage) -> None:
        pass

    def close(self) -> None:
        pass

    def health(self) -> dict[str, str]:
        return {"sim": "ok", "scanner": self._status}


def _engineering(src: Source) -> tuple[float, int]:
    p, raw = src.point, src.read()
    return scaling.current_to_value(raw, p.params["low"], p.params["high"])


class ProductionBackend:
    """The 'sim' backend for a config with [sections]. speed_profile ([[t_s, kiln rpm], ...]):
    turn the kiln at that speed instead of the drive plant's (a thermal task alone, for hours)."""

    def __init__(self, cfg: KilndConfig, speed_profile: list[tuple[float, float]] | None = None) -> None:
        from sim_hardware.inprocess import SimDriveHardware

        assert cfg.sim is not None
        seeds = np.random.SeedSequence(cfg.sim.seed).spawn(2)
        self.cfg = cfg
        self.drive = SimDrive(cfg, np.random.default_rng(seeds[1]))
        rotation = (
            DriveRotation(self.drive, cfg.drive.gear_ratio)
            if speed_profile is None
            else SpeedProfileRotation(speed_profile)
        )
        self.kiln = ProductionKiln(cfg, rotation, np.random.default_rng(seeds[0]))
        self.wiring = ProductionWiring(cfg, self.kiln, self.drive)
        self.faults = self.wiring.faults
        try:
            self.faults.schedule_config(cfg.sim.faults)
        except SensorFaultError as exc:
            raise BackendError(str(exc)) from None
        self._drive_hw = SimDriveHardware

    def hardware(self, task: str, inputs: list[Point], outputs: list[Point]):
        if task == "thermal":
            return ProductionThermalHardware(self.wiring, inputs)
        if task == "drive":
            return self._drive_hw(self.wiring, inputs, outputs, self.cfg.drive.gear_ratio)
        raise ValueError(f"the simulated production kiln has no hardware for task '{task}'")
