"""The 'sim' backend for a config with ``[sections]``: the simulated production kiln
(sim_hardware/production_kiln.py) and the drive train (the lab's, with the config's Table 1
numbers), with the in-process hardware the tasks of such a config get.

The thermal hardware advances the kiln by the time since its last read (lockstep with the task's
clock, real or virtual); the scalar inputs (flows, inlet, outlet, a sector scanner's loops) go
through the wiring. The scanner is the config's scanner device (kilnd.config.scanner), and the
task's profile point gets what that device's driver would hand it, by the driver's own rules:

- ``scanner-opcua``: each image the simulated scanner takes, its positions in the scanner's own
  coordinate (the inverse of the device's calibration, as the OPC UA emulator serves them),
  through the driver's checks and calibration (drivers.scanner.quality: blocked bands, hot
  spots, dropouts, missed revolutions, a stuck image); the point's value is the revolution
  counter, BAD once no revolution came for ``checks.max_lap_s`` of plant time.
- ``scanner-sectors``: its loops are the sector means (min, max) of the scanner's latest image
  as currents (sim_hardware.scanner_wiring), and the coarse profile is the sector driver's
  (drivers.scanner.sectors) on plant time.

The transport is ignored. The scanner counts the kiln's revolutions from the drive plant's angle
(a float written by the drive task's thread), so its revolution period follows the kiln speed.
Faults on the profile point's channel ([[sim.faults]] or ``backend.faults``): ``freeze`` makes
the scanner stuck (the same image again), ``open`` stops it.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.scanner.quality import RevolutionChecks, describe
from drivers.scanner.sectors import ScannerSectorsDriver
from kilnd.config.root import KilndConfig
from kilnd.config.scanner import ScannerOpcua, ScannerSectors
from kilnd.io import scaling
from kilnd.io.hardware import TruthSignal
from kilnd.io.image import PROFILE_KIND, IOImage
from kilnd.runtime.backends import BackendError
from kilnd.signals.names import (
    BURNER_AIR,
    BURNER_FUEL,
    INLET_TEMPERATURE,
    OUTLET_TEMPERATURE,
    section_key,
)
from kilnd.signals.points import Point
from kilnd.signals.profiles import AxialProfile
from kilnd.signals.quality import Quality
from sim_hardware.kiln import SimDrive
from sim_hardware.plant.scanner import ScanImage
from sim_hardware.production_kiln import (
    DriveRotation,
    KilnScannerSource,
    ProductionKiln,
    SpeedProfileRotation,
    no_advance,
)
from sim_hardware.scanner_wiring import sector_loops
from sim_hardware.sensor_faults import SensorFaultError
from sim_hardware.wiring import Source, Wiring

__all__ = ["ProductionBackend", "ProductionThermalHardware", "ProductionWiring", "production_wiring"]

GOOD, BAD = int(Quality.GOOD), int(Quality.BAD)


class ProductionWiring(Wiring):
    """The lab wiring's drive channels, and the production kiln's thermal ones."""

    def __init__(self, cfg: KilndConfig, kiln: ProductionKiln, drive: SimDrive) -> None:
        self.kiln = kiln
        # A sector scanner's loops, from the scanner's latest image (the kiln is advanced by
        # whoever reads the wiring: the task in-process, the emulators on the bench).
        self._sector_loops = sector_loops(cfg, KilnScannerSource(kiln, now=0.0, advance=no_advance))
        super().__init__(cfg, kiln, drive)  # type: ignore[arg-type]  # a production kiln for SimThermal

    def snapshot_thermal(self) -> None:
        pass  # the production kiln's sources read the plant directly

    def _thermal_source(self, p: Point):
        k = self.kiln
        if p.kind == PROFILE_KIND:
            return "profile", lambda: float(k.scanner.counter)
        loop_ma = self._sector_loops.get((p.device, p.channel))
        if loop_ma is not None:
            return "current", loop_ma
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


def production_wiring(cfg: KilndConfig, drive: SimDrive, rng: np.random.Generator) -> ProductionWiring:
    """The production kiln of ``cfg``, turned by ``drive``'s plant, and its wiring."""
    kiln = ProductionKiln(cfg, DriveRotation(drive, cfg.drive.gear_ratio), rng)
    return ProductionWiring(cfg, kiln, drive)


class _OpcuaScanner:
    """A scanner-opcua device on the simulated kiln (see the module docstring)."""

    def __init__(self, kiln: ProductionKiln, dev: ScannerOpcua) -> None:
        c = dev.calibration
        self.own_positions = (kiln.scanner.positions_m - c.offset_m) / (c.direction * c.scale)
        self.checks = RevolutionChecks(dev.checks, c, dev.capacity)
        self.max_lap_s = dev.checks.max_lap_s
        self.revolution: int | None = None
        self.quality = BAD
        self.arrival = -math.inf
        self.status = "no revolution yet"

    def take(self, img: ScanImage, profile: AxialProfile) -> None:
        a = self.checks.assess(self.own_positions, img.mean, img.valid, img.counter, img.time_s, profile)
        self.revolution, self.quality, self.arrival, self.status = img.counter, a.quality, img.time_s, describe(a)

    def point(self, t_plant: float) -> tuple[float, int]:
        if self.revolution is None:
            return math.nan, BAD
        return float(self.revolution), self.quality if t_plant - self.arrival <= self.max_lap_s else BAD


class ProductionThermalHardware:
    """The thermal task's hardware on the simulated production kiln: the scalar inputs through
    the wiring, the scanner device's profile into the image's preallocated AxialProfile."""

    def __init__(self, wiring: ProductionWiring, inputs: list[Point]) -> None:
        self.wiring = wiring
        self.kiln = wiring.kiln
        self._t_last: float | None = None
        self._sources: list[tuple[int, Source]] = []
        self._profile: tuple[int, Point] | None = None
        for i, p in enumerate(inputs):
            if p.kind == PROFILE_KIND:
                self._profile = (i, p)
                continue
            src = wiring.source(p.device, p.channel)
            if src is None:
                raise ValueError(f"the simulated kiln has nothing on {p.device}:{p.channel} ({p.signal})")
            self._sources.append((i, src))
        self._opcua: _OpcuaScanner | None = None
        self._sectors: ScannerSectorsDriver | None = None
        self._bound: IOImage | None = None
        self._buf_v, self._buf_q = [math.nan], [BAD]
        if self._profile is not None:
            p = self._profile[1]
            dev = wiring.cfg.devices.get(p.device)
            if isinstance(dev, ScannerOpcua):
                self._opcua = _OpcuaScanner(self.kiln, dev)
            elif isinstance(dev, ScannerSectors):
                k = self.kiln
                self._sectors = ScannerSectorsDriver(p.device, dev, [p], [], clock=lambda: k.t, wall=lambda: k.t)
            else:
                raise ValueError(f"'{p.device}' is not a scanner device the simulated kiln can serve")
        self.truth = self._truth_signals()
        self._status = "ok"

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
            self._read_profile(t, image, img)
            self._status = "ok" if k.scanner.fault is None else f"scanner {k.scanner.fault}"

    def _read_profile(self, t: float, image: IOImage, img: ScanImage | None) -> None:
        assert self._profile is not None
        i, p = self._profile
        k = self.kiln
        if self._opcua is not None:
            if img is not None:
                self._opcua.take(img, image.profiles[p.signal])
                image.stamp[i] = t - (k.t - img.time_s)  # when the revolution ended, on the task's clock
            image.value[i], image.quality[i] = self._opcua.point(k.t)
            return
        assert self._sectors is not None
        if image is not self._bound:  # after the loops: it reads them from the image
            self._sectors.bind_image(image)
            self._bound = image
        self._sectors.read(self._buf_v, self._buf_q)
        image.value[i], image.quality[i], image.stamp[i] = self._buf_v[0], self._buf_q[0], t

    def write(self, t: float, dt: float, image: IOImage) -> None:
        pass

    def close(self) -> None:
        pass

    def health(self) -> dict[str, str]:
        scanner = self._opcua.status if self._opcua is not None else self._sectors.status if self._sectors else "-"
        return {"sim": "ok" if self._status == "ok" else self._status, "scanner": scanner}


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
