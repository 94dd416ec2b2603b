"""``kilnd check-config [CONFIG]``: validate a config, print every error with its field path
(exit 2), or what it derives: the slices' (or a production kiln's sections') R and C, each
observer's gains (as configured or derived) and noise gain, which kernels the thermal step runs,
the Kalman filter's steady T1 std, the speed loop's margins."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from kilnd.algorithms import jit
from kilnd.config import DEFAULT_CONFIG
from kilnd.config.checks import noise_gains
from kilnd.config.root import KilndConfig
from kilnd.config.scanner import ScannerOpcua, ScannerSectors, describe
from kilnd.tools.common import Tool, run

__all__ = ["build_parser", "main"]


def build_parser(prog: str = "kilnd check-config") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Validate a config file; print every error, or what "
        "the config derives (slice R and C, observer noise gains).",
    )
    p.add_argument(
        "config",
        nargs="?",
        default=None,
        help=f"TOML config (default: the shipped simulated lab kiln, {DEFAULT_CONFIG.name})",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd check-config", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    cfg = tool.config(args.config)
    if cfg.sections is not None:
        return _sections(args, cfg)
    rc = cfg.slice_rc()
    out = sys.stdout
    out.write(
        f"{args.config or DEFAULT_CONFIG}: ok — {rc.n} slices, backend '{cfg.backend.kind}', "
        f"drive {cfg.loop.drive.rate_hz:g} Hz, thermal {cfg.loop.thermal.rate_hz:g} Hz, "
        f"prefix '{cfg.zenoh.prefix}'\n"
    )
    th = cfg.thermal
    out.write(f"  {jit.choose(th.kernels, rc.n)[1]}\n")
    noise = noise_gains(cfg)
    t1, q = th.observer_gains(rc, 1.0 / cfg.loop.thermal.rate_hz)
    kalman = _kalman_std(cfg, rc) if th.method == "kalman" else None
    for i in range(rc.n):
        out.write(
            f"  slice {i + 1}: R1={rc.r1[i]:.4g} R2={rc.r2[i]:.4g} R3={rc.r3[i]:.4g} K/W  "
            f"C1={rc.c1[i]:.4g} C2={rc.c2[i]:.4g} C3={rc.c3[i]:.4g} J/K  r_air={rc.r_air[i]:.4g} K/W  "
            f"R1*C2={rc.r1[i] * rc.c2[i]:.4g} s\n"
        )
        filt = f", filter {t1.filter_rad_s[i]:.4g} rad/s" if t1.filter_rad_s[i] > 0 else ""
        use = "" if th.method == "rise" else " (not in use: method kalman)"
        out.write(
            f"    RISE{use}: T1 observer k1={t1.k1[i]:.6g} k2={t1.k2[i]:.3g} tau={t1.tau[i]:.5g} s{filt}"
            f"{' (derived)' if th.t1_observer is None else ''}: noise gain {noise.t1_hat[i]:.3g} degC/degC; "
            f"q observer k1={q.k1[i]:.6g} tau={q.tau[i]:.5g} s{' (derived)' if th.q_observer is None else ''}: "
            f"noise gain {noise.q_hat[i]:.3g} W/degC\n"
        )
        if kalman is not None:
            sigma, q_heat, std = kalman
            out.write(
                f"    Kalman: sigma_tc {sigma[i]:.3g} degC, q_heat {q_heat[i]:.3g} W^2/s: T1 std {std[i]:.3g} degC "
                "at the steady state\n"
            )
    _drive(cfg, out, noise.torque_hat)
    _scanners(cfg)
    return 0


def _scanners(cfg: KilndConfig) -> None:
    for name, dev in cfg.devices.items():
        if isinstance(dev, (ScannerOpcua, ScannerSectors)):
            sys.stdout.write(f"  {describe(name, dev)}\n")


def _sections(args: argparse.Namespace, cfg: KilndConfig) -> int:
    """A production kiln: every section's R and C, its position, what the scanner cannot see."""
    s = cfg.sections
    assert s is not None
    rc = cfg.section_rc()
    out = sys.stdout
    out.write(
        f"{args.config or DEFAULT_CONFIG}: ok — {rc.n} sections over {s.length_m:g} m, method '{s.method}', "
        f"backend '{cfg.backend.kind}', drive {cfg.loop.drive.rate_hz:g} Hz, thermal {cfg.loop.thermal.rate_hz:g} Hz, "
        f"prefix '{cfg.zenoh.prefix}'\n"
    )
    e, blocked, tyre = s.edges(), s.blocked_fraction(), s.tyre_sections()
    g = s.ti_observer
    for i in range(rc.n):
        rho = f"{rc.rho_b[i]:.4g}" if i < rc.n - 1 else "-"
        notes = ([f"{blocked[i] * 100:.0f} % hidden"] if blocked[i] > 0 else []) + (["tyre"] if tyre[i] else [])
        line = (
            f"  section {i + 1} ({e[i]:g}-{e[i + 1]:g} m): R1={rc.r1[i]:.4g} R2={rc.r2[i]:.4g} K/W  "
            f"Cs={rc.c_s[i]:.4g} CI={rc.c_i[i]:.4g} J/K  rho_B(next)={rho} W/K  R1*Cs={rc.r1[i] * rc.c_s[i]:.4g} s"
        )
        if s.method == "rise":
            line += f"  noise gain T_I hat {rc.r1[i] * rc.c_s[i] * (g.k1 + 1.0):.3g} degC/degC"
        out.write(line + (f"  ({', '.join(notes)})" if notes else "") + "\n")
    _drive(cfg, out)
    _scanners(cfg)
    return 0


def _kalman_std(cfg, rc) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each slice's Kalman settings and the T1 std it settles at (the Riccati solution)."""
    from kilnd.algorithms.slice_kalman import SliceKalman
    from kilnd.config.thermal import per_slice

    k = cfg.thermal.kalman
    sigma = per_slice(k.sigma_tc_c, rc.n)
    q_heat = per_slice(k.q_heat if k.q_heat is not None else np.nan, rc.n)
    kf = SliceKalman(
        rc, 1.0 / cfg.loop.thermal.rate_hz, sigma, model=k.model, q_t1=k.q_t1, q_rate=k.q_rate, q_heat=k.q_heat
    )
    return sigma, q_heat, kf.steady_t1_std


def _drive(cfg: KilndConfig, out, torque_noise_gain: float | None = None) -> None:
    """The drive's line: inertia, current limit, the speed loop's margins, the torque observer."""
    d, rate = cfg.drive, cfg.loop.drive.rate_hz
    m = d.speed_loop(rate).margins()
    f_hz = d.feedback_filter_hz
    fb = f"feedback {d.speed_feedback}" + ("" if f_hz is None else f" through a {f_hz:g} Hz low-pass")
    tq = d.torque_gains(rate)
    noise_gain = d.j_eq * (tq.k1 + 1.0) if torque_noise_gain is None else torque_noise_gain
    out.write(
        f"  drive: J_eq={d.j_eq:.4g} kg m2, current limit {d.current_limit_a:.3g} A; speed loop: phase margin "
        f"{m.phase_margin_deg:.0f} deg, crossover {m.crossover_hz:.2g} Hz, gain margin {m.gain_margin_db:.3g} dB "
        f"({fb}, tracking loop {d.encoder_bandwidth_hz:g} Hz, one sample of I/O delay); torque observer "
        f"({d.torque_method}) k1={tq.k1:.4g} tau={tq.tau_s:.4g} s{' (derived)' if d.torque_observer is None else ''}: "
        f"noise gain {noise_gain:.3g} N m per rad/s\n"
    )
