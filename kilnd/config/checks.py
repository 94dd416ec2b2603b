"""Checks across a config's tables, after each table is valid on its own: references between
tables, channels used twice, loop rates that cannot carry a loop, and observer gains that the
sampled loop cannot run stably. Each problem is one 'field.path: message' line.

Field paths index lists from 0, like pydantic's own messages (thermal.slices[2] is the third
slice, slice 3 on the bus).
"""

from __future__ import annotations

from dataclasses import dataclass

from kilnd.algorithms.rise import rise_stability
from kilnd.config.scanner import scanner_problems

# Gains are checked at 1.5x the nominal period: the loop hands the algorithms the measured dt,
# which jitters above the period.
DT_MARGIN = 1.5


def problems(cfg) -> list[str]:
    out: list[str] = []
    out += _references(cfg)
    out += _output_ranges_and_t7(cfg)
    out += _rates(cfg)
    out += _observer_gains(cfg)
    out += scanner_problems(cfg)
    return out


def _references(cfg) -> list[str]:
    out = []
    for gname, geo in cfg.geometries.items():
        for li, layer in enumerate(geo.layers):
            for pi, part in enumerate(layer.parts):
                if part.material not in cfg.materials:
                    out.append(
                        f"geometries.{gname}.layers[{li}].parts[{pi}].material: "
                        f"unknown material '{part.material}' (not in [materials])"
                    )
    used: dict[tuple[str, str], str] = {}
    for where, ref in cfg.inputs():
        if ref.device not in cfg.devices:
            out.append(f"{where}.device: unknown device '{ref.device}' (not in [devices])")
        key = (ref.device, ref.channel)
        if key in used:
            out.append(f"{where}.channel: {ref.device}:{ref.channel} is already used by {used[key]}")
        used.setdefault(key, where)
    for i, sl in enumerate(cfg.thermal.slices):
        if sl.geometry is not None and sl.geometry not in cfg.geometries:
            out.append(f"thermal.slices[{i}].geometry: unknown geometry '{sl.geometry}'")
    n = len(cfg.thermal.slices)
    for k, p in enumerate(cfg.pyrometers):
        if p.slice > n:
            out.append(f"pyrometers[{k}].slice: {p.slice} but there are {n} slices")
    if cfg.backend.kind == "hardware":
        missing = dict.fromkeys(
            ref.device
            for _, ref in cfg.inputs()
            if ref.device in cfg.devices and cfg.devices[ref.device].transport is None
        )
        out += [
            f"devices.{name}.transport: the 'hardware' backend needs one for every device in use" for name in missing
        ]
    if cfg.backend.kind == "sim" and cfg.sim is None:
        out.append("sim: the 'sim' backend needs a [sim] table")
    out += _sim_faults(cfg, used)
    return out


def _sim_faults(cfg, used: dict[tuple[str, str], str]) -> list[str]:
    """[[sim.faults]] must name an input the config reads (by signal, or device and channel)."""
    if cfg.sim is None or not cfg.sim.faults:
        return []
    signals = {p.signal for p in cfg.thermal_points() + cfg.drive_points()[0]}
    out = []
    for i, f in enumerate(cfg.sim.faults):
        if f.signal is not None and f.signal not in signals:
            out.append(f"sim.faults[{i}].signal: no input {f.signal!r} in this config")
        elif f.signal is None and (f.device, f.channel) not in used:
            out.append(f"sim.faults[{i}].channel: {f.device}:{f.channel} is not an input of this config")
    return out


def _ain_number(channel: str) -> int | None:
    return int(channel[3:]) if channel.startswith("AIN") and channel[3:].isdigit() else None


def _output_ranges_and_t7(cfg) -> list[str]:
    """A Mux80 on a T7 multiplexes AIN4-13 to reach AIN48-127, so those become unavailable;
    a T7 DAC gives 0-5 V only, a DAQmx AO channel (NI 9263) -10..10 V."""
    out = []
    t7s = {n for n, d in cfg.devices.items() if d.model == "labjack-t7"}
    for dev in t7s:
        refs = [(w, r) for w, r in cfg.inputs() if r.device == dev]
        if any((_ain_number(r.channel) or 0) >= 48 for _, r in refs):
            for where, r in refs:
                n = _ain_number(r.channel)
                if n is not None and 4 <= n <= 13:
                    out.append(
                        f"{where}.channel: {r.channel} is taken by the Mux80 (AIN48-127 are in use "
                        f"on {dev}); use AIN0-3"
                    )
    cmd = cfg.drive.command
    ni = {n for n, d in cfg.devices.items() if d.model == "ni-daqmx"}
    if cmd.device in ni and (cmd.zero_v - cmd.full_scale_v < -10.0 or cmd.zero_v + cmd.full_scale_v > 10.0):
        out.append(
            f"drive.command: a DAQmx AO channel gives -10..10 V; zero_v {cmd.zero_v:g} +- "
            f"full_scale_v {cmd.full_scale_v:g} leaves it"
        )
    if cmd.device in t7s and (cmd.zero_v - cmd.full_scale_v < 0.0 or cmd.zero_v + cmd.full_scale_v > 5.0):
        out.append(
            f"drive.command: a T7 DAC gives 0-5 V; zero_v {cmd.zero_v:g} +- full_scale_v "
            f"{cmd.full_scale_v:g} leaves it (for a bipolar command set both to 2.5)"
        )
    return out


def _rates(cfg) -> list[str]:
    out = []
    d, rate = cfg.drive, cfg.loop.drive.rate_hz
    if d.current_loop == "daemon":
        if rate < 10 * d.current_crossover_hz:
            out.append(
                f"drive.current_loop: 'daemon' needs loop.drive.rate_hz >= 10 x current_crossover_hz "
                f"({10 * d.current_crossover_hz:g} Hz), got {rate:g} Hz; let the drive close the current "
                f'loop (current_loop = "drive") or lower current_crossover_hz'
            )
        if d.command.full_scale < d.voltage_limit_v:
            out.append(
                f"drive.command.full_scale: {d.command.full_scale:g} V is below voltage_limit_v "
                f"({d.voltage_limit_v:g} V): the output would clip inside the current PI's range"
            )
    # A twentieth of the sample rate: the sampled loops then keep their shape (and the encoder
    # tracking loop its stability) through a period that jitters to twice its nominal length.
    for name in ("speed_crossover_hz", "encoder_bandwidth_hz"):
        value = getattr(d, name)
        if value > rate / 20:
            out.append(f"drive.{name}: {value:g} Hz needs loop.drive.rate_hz >= {20 * value:g} Hz (got {rate:g} Hz)")
    return out


def _observer_gains(cfg) -> list[str]:
    out = []
    dt_thermal = DT_MARGIN / cfg.loop.thermal.rate_hz
    dt_drive = DT_MARGIN / cfg.loop.drive.rate_hz
    observers = []
    if cfg.thermal.slices:  # a production kiln's are checked with [sections] (config/sections.py)
        observers += [
            ("thermal.t1_observer", cfg.thermal.t1_observer, dt_thermal),
            ("thermal.q_observer", cfg.thermal.q_observer, dt_thermal),
        ]
    observers.append(("drive.torque_observer", cfg.drive.torque_observer, dt_drive))
    for where, gains, dt in observers:
        msg = gain_problem(dt, gains.k1, gains.tau_s)
        if msg:
            out.append(f"{where}: {msg}")
    return out


def gain_problem(dt: float, k1: float, tau: float) -> str | None:
    """Why (k1, tau) is unstable at sample time dt, with a stable alternative; None if stable."""
    stable, g = rise_stability(dt, k1, tau)
    if stable:
        return None
    g_max = 4.0 / (2.0 + dt / tau)
    k1_max = g_max / dt - 1.0
    k1_safe = 0.5 * g_max / dt - 1.0  # half the limiting gain
    return (
        f"unstable at dt = {dt:g} s: g (2 + dt/tau) = {g * (2.0 + dt / tau):.3g} >= 4 "
        f"(g = dt (k1 + 1), k1 = {k1:g}, tau = {tau:g} s); stable for k1 < {k1_max:.4g} at this "
        f"tau, e.g. k1 = {k1_safe:.4g}, or a faster loop rate"
    )


@dataclass(frozen=True)
class NoiseGains:
    t1_hat: list[float]  # degC per degC of thermocouple noise, per slice
    q_hat: list[float]  # W per degC of T1 hat noise, per slice
    torque_hat: float  # N m per rad/s of speed noise


def noise_gains(cfg) -> NoiseGains:
    """How much measurement noise reaches each observer's estimate: S (k1 + 1) with S = R1 C2
    (T1 hat, per degC of thermocouple noise), C1 (q hat, W per degC of T1 hat noise), J_eq
    (torque hat, N m per rad/s of speed noise)."""
    rc = cfg.slice_rc()
    t1, q, tq = cfg.thermal.t1_observer, cfg.thermal.q_observer, cfg.drive.torque_observer
    return NoiseGains(
        t1_hat=[float(x) for x in rc.r1 * rc.c2 * (t1.k1 + 1.0)],
        q_hat=[float(x) for x in rc.c1 * (q.k1 + 1.0)],
        torque_hat=cfg.drive.j_eq * (tq.k1 + 1.0),
    )
