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
from sim_hardware.plant import drive_kernels as dk
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.sensor_faults import SensorFaultError, SensorFaults
from sim_hardware.wiring import Source, Wiring

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
GOOD, BAD = scaling.GOOD, scaling.BAD
_TWO_PI = 2.0 * math.pi


def to_engineering(src: Source) -> tuple[float, int]:
    """One source's reading in engineering units with its quality, as a driver would scale it."""
    return _scaled(src, src.read())


def _scaled(src: Source, raw: float) -> tuple[float, int]:
    p = src.point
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


_NODES = ("t1", "t2", "t3", "t4")


class SimThermalHardware:
    """The thermal task's inputs. While no sensor fault is set, the leading run of slice
    thermocouples (the config lists them first) is read as one vector from the same noise stream
    as scalar reads give, so the values are the same either way."""

    def __init__(self, wiring: Wiring, inputs: list[Point]) -> None:
        self.wiring = wiring
        self.sim = wiring.thermal
        self.clock = _Lockstep()
        self._sources = _sources(wiring, inputs)
        self._faults = wiring.faults
        k = 0
        while k < len(self._sources) and self._sources[k].tc_at is not None:
            k += 1
        self._tc_run = k
        at = [src.tc_at for src in self._sources[:k] if src.tc_at is not None]
        self._tc_node = np.array([_NODES.index(node) for node, _ in at], dtype=np.intp)
        self._tc_slice = np.array([i for _, i in at], dtype=np.intp)
        self._good = [scaling.GOOD] * k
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

    def truth_values(self) -> list[float]:
        """Every truth signal's value now, in the order of `truth` (what each read gives)."""
        temps, sim = self.wiring.temps, self.sim
        q = sim.burner.heat_to_slices()
        per_slice = np.stack([temps["t1"], temps["t2"], temps["t3"], temps["t4"], q], axis=1).ravel()
        pyro = np.asarray(temps["t1"])[sim.pyrometer_slice] if sim.pyrometer_slice else np.zeros(0)
        return [*per_slice.tolist(), *pyro.tolist(), sim.burner.fuel.flow, sim.burner.air.flow]

    def open(self) -> None:
        self.wiring.snapshot_thermal()

    def read(self, t: float, dt: float, image: IOImage) -> None:
        self.sim.advance(self.clock.elapsed(t))
        self.wiring.snapshot_thermal()
        value, quality, stamp = image.value, image.quality, image.stamp
        k = self._tc_run if not self._faults.any_set() and self.sim.tc.open_circuit is False else 0
        if k:
            temps = self.wiring.temps
            true = np.stack([temps[node] for node in _NODES])[self._tc_node, self._tc_slice]
            v = self.sim.tc.read_each(true)
            bad = ~np.isfinite(v) | (v == scaling.TC_INVALID)
            if bad.any():  # what scaling.thermocouple makes of them
                v[bad] = math.nan
            if isinstance(value, list):
                value[:k] = v.tolist()
                quality[:k] = self._good if not bad.any() else np.where(bad, scaling.BAD, scaling.GOOD).tolist()
            else:
                value[:k] = v
                quality[:k] = np.where(bad, scaling.BAD, scaling.GOOD)
        for i in range(k, len(self._sources)):
            value[i], quality[i] = to_engineering(self._sources[i])
        stamp[:] = [t] * len(stamp) if isinstance(stamp, list) else t

    def write(self, t: float, dt: float, image: IOImage) -> None:
        pass

    def close(self) -> None:
        pass

    def health(self) -> dict[str, str]:
        return {"sim": "ok"}


_ENCODER, _LEM, _OTHER = 0, 1, 2


class SimDriveHardware:
    """The drive task's inputs and output. While no sensor fault is set, the sources are read
    without the fault table's wrapper and the encoder and the LEM sensor inline (what the
    wiring's sources and kilnd.io.scaling compute, in the same float operations); for the usual
    two inputs an exact plant step and both readings are one kernel call
    (drive_kernels.step_and_sense). The command goes to the drive as the wiring's sink would take
    it. The same values, fewer calls at 1 kHz."""

    def __init__(self, wiring: Wiring, inputs: list[Point], outputs: list[Point], gear: float) -> None:
        self.sim = wiring.drive
        self.clock = _Lockstep()
        self._t_last: float | None = None
        self._sources = _sources(wiring, inputs)
        self._faults = wiring.faults
        self._direct = []
        for i, src in enumerate(self._sources):
            p = src.point
            if p.kind == "encoder":  # Wiring._drive_source: the plant's count
                self._direct.append((i, _ENCODER, src.raw, p.params["counts_per_rev"], 0.0))
            elif p.kind == "analog" and p.signal == "drive/armature_current":  # the LEM's volts
                self._direct.append((i, _LEM, src.raw, p.params["scale"], p.params["offset_v"]))
            else:
                self._direct.append((i, _OTHER, src.raw, 0.0, 0.0))
        kinds = [k for _, k, _, _, _ in self._direct]
        self._pair = None
        if sorted(kinds) == [_ENCODER, _LEM]:
            (ie, _, _, cpr, _), (il, _, _, a, b) = sorted(self._direct, key=lambda d: d[1])
            self._pair = (ie, cpr, il, a, b)
            self._ie, self._il = ie, il
            lem = self.sim.current_sensor  # its parameters are fixed from here on
            if lem._gauss._block > dk.SENSOR_NOISE_MAX:
                raise ValueError(f"the LEM sensor's noise block is longer than {dk.SENSOR_NOISE_MAX}")
            self._gauss = lem._gauss
            r = math.inf if lem.range_a is None else lem.range_a
            # into the plant's vector (its sensors' region), which the plant keeps when it
            # replaces the vector
            self.sim.plant.x[dk.S_CPR : dk.S_NOISE0] = [
                float(cpr),
                lem.gain,
                lem.offset_a,
                lem.noise_std_a,
                r,
                float(a),
                float(b),
                0.0,
            ]
            self._sensed_block: object = None  # the LEM noise block copied into the plant's vector
            # compiled (or loaded) now, not in the loop; called without numba's type dispatch
            self._step_and_sense = dk.direct(dk.step_and_sense, self.sim.plant.x, 0, 0.0, 0.0)
        self._sinks = []
        for p in outputs:
            sink = wiring.sink(p.device, p.channel)
            if sink is None:
                raise ValueError(f"the simulated kiln has nothing on {p.device}:{p.channel} ({p.signal})")
            self._sinks.append((sink, p.params["full_scale"], p.params["full_scale_v"], p.params["zero_v"]))
        self._scales = [(i, fs, fs_v, zero) for i, (_sink, fs, fs_v, zero) in enumerate(self._sinks)]
        plant = self.sim.plant
        rpm = RPM_PER_RAD_S / gear
        self._rpm, self._gear = rpm, gear
        self.truth = [
            TruthSignal("drive/speed", "rpm", lambda: plant.omega_m * rpm),
            TruthSignal("drive/motor_speed", "rad/s", lambda: plant.omega_m),
            TruthSignal("drive/armature_current", "A", lambda: plant.i_a),
            TruthSignal("drive/torque", "N*m", lambda: plant.load_torque),
            TruthSignal("drive/kiln_torque", "N*m", lambda: plant.load_torque * gear),
        ]

    def truth_values(self) -> list[float]:
        """Every truth signal's value now, in the order of `truth`."""
        plant = self.sim.plant
        w, torque = plant.omega_m, plant.load_torque
        return [w * self._rpm, w, plant.i_a, torque, torque * self._gear]

    def open(self) -> None:
        pass

    def read(self, t: float, dt: float, image: IOImage) -> None:
        last, self._t_last = self._t_last, t  # lockstep: the plant advances to the read's time
        if last is not None and t > last:
            sim = self.sim
            plant = sim.plant
            pair = self._pair
            if pair is not None and self._faults.none_set and type(plant) is DrivePlant:
                # an exact step and both readings in one call; a substep falls through
                g = self._gauss
                if g._arr is not self._sensed_block:
                    self._copy_noise(g)
                command, h = sim.command, t - last
                code, count, amps = self._step_and_sense(plant.x, g._i, command, h)
                while code < 0:
                    if code == dk.NEED_SENSOR_NOISE:  # the plant draws before the sensor, as below
                        if plant.kiln.load_noise_std_nm > 0.0 and plant.x[dk.NOISE_I] >= dk.NOISE_BLOCK:
                            plant.prepare(dk.NEED_NOISE, h)
                        g._refill()
                        self._copy_noise(g)
                    else:
                        plant.prepare(code, h)
                    code, count, amps = self._step_and_sense(plant.x, g._i, command, h)
                if code:
                    g._i += 1
                    plant.command = command
                    ie, il = self._ie, self._il
                    value, quality, stamp = image.value, image.quality, image.stamp
                    value[ie] = count
                    quality[ie] = GOOD
                    stamp[ie] = t
                    value[il] = amps
                    quality[il] = GOOD if amps == amps else BAD
                    stamp[il] = t
                    return
            plant.step(t - last, sim.command)
        value, quality, stamp = image.value, image.quality, image.stamp
        if not self._faults.none_set:
            for i, src in enumerate(self._sources):
                value[i], quality[i] = to_engineering(src)
                stamp[i] = t
            return
        sim = self.sim
        plant = sim.plant
        pair = self._pair
        if pair is not None:  # the usual two: the encoder, the LEM sensor (the loop below, unrolled)
            ie, cpr, il, a, b = pair
            c = math.floor(plant.theta_m * cpr / _TWO_PI)
            value[ie] = float(((c + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000)
            quality[ie] = GOOD
            stamp[ie] = t
            x = sim.current_sensor.read(plant.i_a) / a + b
            if x - x == 0.0:
                value[il] = (x - b) * a
                quality[il] = GOOD
            else:
                value[il], quality[il] = math.nan, scaling.BAD
            stamp[il] = t
            return
        for i, kind, raw, a, b in self._direct:
            if kind == _ENCODER:  # DrivePlant.encoder_count: floor, wrapped to signed 32 bit
                c = math.floor(plant.theta_m * a / _TWO_PI)
                value[i], quality[i] = float(((c + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000), GOOD
            elif kind == _LEM:
                x = sim.current_sensor.read(plant.i_a) / a + b
                if x - x == 0.0:  # finite: scaling.analog
                    value[i], quality[i] = (x - b) * a, GOOD
                else:
                    value[i], quality[i] = math.nan, scaling.BAD
            else:
                value[i], quality[i] = _scaled(self._sources[i], raw())  # type: ignore[misc]
            stamp[i] = t

    def _copy_noise(self, g) -> None:
        """The LEM's noise block into the plant's vector, where step_and_sense reads it (once per
        block)."""
        n = len(g._buf)  # 0 before the first block, then its block length
        x = self.sim.plant.x
        x[dk.S_NOISE0 : dk.S_NOISE0 + n] = g._arr if dk.ENABLED else g._buf
        x[dk.S_NOISE_N] = n
        self._sensed_block = g._arr

    def write(self, t: float, dt: float, image: IOImage) -> None:
        out, out_quality, sim = image.out, image.out_quality, self.sim
        for i, fs, fs_v, zero in self._scales:
            # Every sink is the drive's command input (Wiring._command_sink): scaling.analog_out,
            # then what that input makes of the volts (clamped like an ADC, volts_to_value).
            value = out[i]
            if value - value == 0.0:
                v = value / fs * fs_v
                # zero + v within +-fs_v is already within the input's range: no second clamp
                volts = zero + (fs_v if v > fs_v else (-fs_v if v < -fs_v else v))
            else:
                volts = zero
            sim.command = (volts - zero) / fs_v * fs
            out_quality[i] = GOOD

    def close(self) -> None:
        pass

    def health(self) -> dict[str, str]:
        return {"sim": "ok"}
