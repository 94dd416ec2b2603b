"""``kilnd check-config [CONFIG]``: validate a config, print every error with its field path
(exit 2), or the slices' (or a production kiln's sections') derived R and C and each observer's
noise gain."""

from __future__ import annotations

import argparse
import sys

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
    noise = noise_gains(cfg)
    for i in range(rc.n):
        out.write(
            f"  slice {i + 1}: R1={rc.r1[i]:.4g} R2={rc.r2[i]:.4g} R3={rc.r3[i]:.4g} K/W  "
            f"C1={rc.c1[i]:.4g} C2={rc.c2[i]:.4g} C3={rc.c3[i]:.4g} J/K  r_air={rc.r_air[i]:.4g} K/W  "
            f"R1*C2={rc.r1[i] * rc.c2[i]:.4g} s  noise gain T1 hat {noise.t1_hat[i]:.3g} degC/degC, "
            f"q hat {noise.q_hat[i]:.3g} W/degC\n"
        )
    out.write(
        f"  drive: J_eq={cfg.drive.j_eq:.4g} kg m2, current limit {cfg.drive.current_limit_a:.3g} A, "
        f"noise gain torque hat {noise.torque_hat:.3g} N m per rad/s\n"
    )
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
    out.write(
        f"  drive: J_eq={cfg.drive.j_eq:.4g} kg m2, current limit {cfg.drive.current_limit_a:.3g} A, "
        f"noise gain torque hat {cfg.drive.j_eq * (cfg.drive.torque_observer.k1 + 1.0):.3g} N m per rad/s\n"
    )
    _scanners(cfg)
    return 0
