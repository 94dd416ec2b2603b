"""Checks across a config's tables, after each table is valid on its own: references between
tables, channels used twice, loop rates that cannot carry a loop, a speed loop without phase
margin through the encoder's tracking loop, observer gains that the sampled loop cannot run
stably, and a T1 observer that would pass too much thermocouple noise (the gain maths:
kilnd.algorithms.gains, speed_loop). Each problem is one 'field.path: message' line.

Field paths index lists from 0, like pydantic's own messages (thermal.slices[2] is the third
slice, slice 3 on the bus).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kilnd.algorithms.gains import DT_MARGIN, NOISE_GAIN_MAX, RiseDesign, default_t1_gains, t1_noise_gain
from kilnd.algorithms.rise import rise_stability
from kilnd.algorithms.speed_loop import MIN_PHASE_MARGIN_DEG
from kilnd.config.scanner import scanner_problems

__all__ = ["DT_MARGIN", "NoiseGains", "gain_problem", "noise_gains", "problems", "speed_loop_problem"]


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
    fast = False
    for name in ("speed_crossover_hz", "encoder_bandwidth_hz"):
        value = getattr(d, name)
        if value > rate / 20:
            fast = True
            out.append(f"drive.{name}: {value:g} Hz needs loop.drive.rate_hz >= {20 * value:g} Hz (got {rate:g} Hz)")
    if not fast:  # the loop through the tracking loop, once each fits the rate
        msg = speed_loop_problem(cfg)
        if msg:
            out.append(msg)
    return out


def speed_loop_problem(cfg) -> str | None:
    """Why the speed loop (PI, plant, encoder tracking loop, feedback filter, one sample of I/O
    delay) keeps less than MIN_PHASE_MARGIN_DEG of phase margin, with what would fix it; None if
    it keeps enough."""
    d, rate = cfg.drive, cfg.loop.drive.rate_hz
    m = d.speed_loop(rate).margins()
    if m.phase_margin_deg >= MIN_PHASE_MARGIN_DEG:
        return None
    # The highest crossover that keeps the margin, by bisection on this config's loop.
    lo, hi = 0.0, d.speed_crossover_hz
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        pm = d.model_copy(update={"speed_crossover_hz": mid}).speed_loop(rate).margins().phase_margin_deg
        lo, hi = (mid, hi) if pm >= MIN_PHASE_MARGIN_DEG else (lo, mid)
    fixes = [f"speed_crossover_hz <= {math.floor(lo * 100) / 100:g} Hz"]
    if d.speed_feedback == "omega":
        fixes.insert(0, 'speed_feedback = "rate" (the tracking loop\'s angle rate, low-passed)')
    else:
        fixes.append(f"a faster tracking loop (encoder_bandwidth_hz above {d.encoder_bandwidth_hz:g} Hz)")
    pm_text = "no crossover" if math.isnan(m.phase_margin_deg) else f"{m.phase_margin_deg:.0f} deg of phase margin"
    return (
        f"drive.speed_crossover_hz: the speed loop through the encoder's tracking loop "
        f"({d.encoder_bandwidth_hz:g} Hz, feedback '{d.speed_feedback}') keeps {pm_text} at "
        f"{m.crossover_hz:.3g} Hz with one sample of I/O delay at {rate:g} Hz; it needs "
        f">= {MIN_PHASE_MARGIN_DEG:g} deg (with less, an unramped speed step overshoots strongly): "
        + ", or ".join(fixes)
    )


def _observer_gains(cfg) -> list[str]:
    out = []
    period = 1.0 / cfg.loop.thermal.rate_hz
    rc = None
    if cfg.thermal.slices:  # a production kiln's are checked with [sections] (config/sections.py)
        try:
            rc = cfg.slice_rc()
        except (KeyError, ValueError):  # an unknown geometry or material: reported by _references
            rc = None
    if rc is not None:
        out += _thermal_gains(cfg, rc, period)
    gains = cfg.drive.torque_gains(cfg.loop.drive.rate_hz)
    msg = gain_problem(DT_MARGIN / cfg.loop.drive.rate_hz, gains.k1, gains.tau_s)
    if msg:
        out.append(f"drive.torque_observer: {msg}")
    return out


def _thermal_gains(cfg, rc, period: float) -> list[str]:
    out = []
    th = cfg.thermal
    t1, q = th.observer_gains(rc, period)
    for where, given, design in (("thermal.t1_observer", th.t1_observer, t1), ("thermal.q_observer", th.q_observer, q)):
        seen: set[str] = set()
        for i in range(rc.n):
            msg = gain_problem(DT_MARGIN * period, float(design.k1[i]), float(design.tau[i]))
            if msg and msg not in seen:  # one line for gains shared by every slice
                seen.add(msg)
                whose = (
                    "" if given is not None and _shared(design) else f" (slice {i + 1}{'' if given else ', derived'})"
                )
                out.append(f"{where}{whose}: {msg}")
    if th.method == "rise" and not th.accept_high_noise_gain and not out:
        out += _noise_gain_problems(rc, period, t1, th.t1_observer is None)
    return out


def _shared(design: RiseDesign) -> bool:
    return bool(np.all(design.k1 == design.k1[0]) and np.all(design.tau == design.tau[0]))


def _noise_gain_problems(rc, period: float, t1: RiseDesign, derived: bool) -> list[str]:
    """A T1 hat that carries more than NOISE_GAIN_MAX x the thermocouple noise: refused, with the
    derived default as the suggestion (or the opt-out)."""
    gain = t1_noise_gain(rc, period, t1.k1, t1.tau, t1.filter_rad_s)
    bad = np.nonzero(gain > NOISE_GAIN_MAX)[0]
    if bad.size == 0:
        return []
    i = int(bad[np.argmax(gain[bad])])
    ref = default_t1_gains(rc.r1 * rc.c2, period)
    ng = t1_noise_gain(rc, period, ref.k1, ref.tau, ref.filter_rad_s)
    which = f"slice {i + 1}" if bad.size == 1 else f"{bad.size} slices, at most slice {i + 1}"
    hint = (
        "the derived default itself exceeds it at this sample time: sample faster"
        if derived
        else f"leave t1_observer out for the per-slice default (slice {i + 1}: k1 = {ref.k1[i]:.6g}, "
        f"tau_s = {ref.tau[i]:.5g}, filter_rad_s = {ref.filter_rad_s[i]:.4g}: noise gain {ng[i]:.3g}), run "
        "'kilnd tune' on a recording"
    )
    return [
        f"thermal.t1_observer: T1 hat would carry {gain[i]:.4g} x the thermocouple noise ({which}, "
        f"R1*C2 = {rc.r1[i] * rc.c2[i]:.4g} s; at most {NOISE_GAIN_MAX:g} is accepted): {hint}, or set "
        "thermal.accept_high_noise_gain = true to keep these gains"
    ]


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
    t1_hat: list[float]  # RMS degC of T1 hat per RMS degC of white thermocouple noise, per slice
    q_hat: list[float]  # W per degC of T1 hat noise (high-frequency gain), per slice
    torque_hat: float  # N m per rad/s of speed noise (high-frequency gain)


def noise_gains(cfg) -> NoiseGains:
    """How much measurement noise reaches each observer's estimate. T1 hat: the RMS gain of the
    sampled observer and its output filter from white noise on T2 and T3
    (kilnd.algorithms.gains.t1_noise_gain); q hat: C1 (k1 + 1); torque hat: J_eq (k1 + 1)."""
    rc = cfg.slice_rc()
    period = 1.0 / cfg.loop.thermal.rate_hz
    t1, q = cfg.thermal.observer_gains(rc, period)
    tq = cfg.drive.torque_gains(cfg.loop.drive.rate_hz)
    return NoiseGains(
        t1_hat=[float(x) for x in t1_noise_gain(rc, period, t1.k1, t1.tau, t1.filter_rad_s)],
        q_hat=[float(x) for x in rc.c1 * (q.k1 + 1.0)],
        torque_hat=cfg.drive.j_eq * (tq.k1 + 1.0),
    )
