"""``kilnd tune RECORDING [CONFIG] --out TUNED.toml``: choose the observers' gains from the data.

    kilnd tune RECORDING [CONFIG] --out TUNED.toml [--column-map FILE.toml] [--force]

From the recording: each slice's thermocouple noise (the residual of a local fit) and how fast its
heat rate moves (a random-walk density fitted to the spectrum of T2, T3 and, where recorded, the
validation T1); from a drive recording (drive/encoder_count and drive/armature_current, 1 kHz)
the count quantisation the tracking loop sees, the current sensor's noise and how fast the load
moves.  From CONFIG: each slice's R and C, the tasks' periods, the speed loop.  The RISE gains
(k1, tau, our output filter; k2 where it helps on a recorded validation T1) and the Kalman noise
densities are those with the least expected error under the criterion of
kilnd.algorithms.gains (noise gain x measured noise plus tracking error at the measured process
density), each checked for sampled stability at 1.5x the period.  Where the recording has a
validation T1 (or the simulation's torque), the gains are also tuned on its first half and scored
on the second: the cross-validated RMS, beside the config's own observers'.

TUNED.toml is an overlay: ``extends`` CONFIG (relative to TUNED.toml) and sets only the gain tables
(``thermal.t1_observer``, ``q_observer``, ``kalman``; ``drive.torque_observer``,
``torque_kalman``), one value per slice, with a comment header of what was measured.  CONFIG and its
comments are left as they are; the method in use (``thermal.method``, ``drive.torque_method``) is
CONFIG's.  The same recording and CONFIG give the same file (nothing random, no time stamp), and
tuning again with TUNED.toml as CONFIG gives the same gains.  An existing TUNED.toml is only
replaced if ``kilnd tune`` wrote it (or with --force).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from kilnd.algorithms.gains import RiseDesign, default_q_gains
from kilnd.config import DEFAULT_CONFIG
from kilnd.config.load import load_config
from kilnd.config.root import KilndConfig
from kilnd.config.thermal import per_slice
from kilnd.tools.common import Tool, ToolError, run
from kilnd.tools.tune_drive import DriveTuning, tune_drive
from kilnd.tools.tune_thermal import ThermalTuning, tune_thermal

__all__ = ["build_parser", "main", "overlay_text"]

MARKER = "# kilnd tune: this file is written by kilnd tune"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kilnd tune",
        description="Choose the observers' gains from a recording: measure the noise and how fast the "
        "process moves, pick the gains with the least expected error, write them as a config overlay.",
    )
    p.add_argument("recording", metavar="RECORDING", help="recording CSV (kilnd record's format, or a DAQ export)")
    p.add_argument(
        "config", nargs="?", default=None, metavar="CONFIG", help="TOML config (default: the shipped lab kiln)"
    )
    p.add_argument("--out", "-o", required=True, metavar="TUNED.toml", help="the overlay to write (extends CONFIG)")
    p.add_argument(
        "--column-map", metavar="FILE.toml", help='rename the recording\'s columns: "vendor name" = "kilnd name" pairs'
    )
    p.add_argument("--force", action="store_true", help="replace TUNED.toml even if kilnd tune did not write it")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd tune", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    cfg_path = Path(args.config) if args.config is not None else DEFAULT_CONFIG
    out = Path(args.out)
    _check_out(out, cfg_path, Path(args.recording), args.force)
    cfg = tool.config(cfg_path)
    rec = tool.recording(args.recording, cfg, args.column_map)
    thermal = tune_thermal(cfg, rec, tool.note)
    drive = tune_drive(cfg, rec, tool.note)
    if thermal is None and drive is None:
        raise ToolError(
            f"{args.recording}: nothing to tune: it has neither T2 and T3 of a configured slice "
            "(thermal/slice/<n>/t2, t3) nor drive/encoder_count and drive/armature_current"
        )
    _report(sys.stdout, args.recording, cfg, thermal, drive)
    text = overlay_text(cfg, cfg_path, out, args.recording, thermal, drive)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text)
    try:
        load_config(tmp)  # the overlay loads, and passes every check, before it replaces anything
    except Exception:
        tmp.unlink()
        raise
    os.replace(tmp, out)
    sys.stdout.write(
        f"wrote {out} (extends {cfg_path}); methods in use: thermal '{cfg.thermal.method}', "
        f"drive '{cfg.drive.torque_method}'\n"
    )
    return 0


def _check_out(out: Path, cfg_path: Path, recording: Path, force: bool) -> None:
    if out.resolve() == cfg_path.resolve():
        raise ToolError(f"--out {out} is CONFIG itself: the overlay extends it, write it beside it")
    if out.resolve() == recording.resolve():
        raise ToolError(f"--out {out} is the recording itself")
    if out.exists() and not force:
        try:
            head = out.read_text(errors="replace")[: len(MARKER)]
        except OSError as exc:
            raise ToolError(f"--out {out}: {exc.strerror}") from None
        if head != MARKER:
            raise ToolError(f"--out {out} exists and kilnd tune did not write it (--force replaces it)")
    if not out.parent.is_dir():
        raise ToolError(f"--out {out}: no directory {out.parent}")


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------
def _report(f, recording: str, cfg: KilndConfig, th: ThermalTuning | None, dr: DriveTuning | None) -> None:
    if th is not None:
        f.write(
            f"kilnd tune {recording}: thermal, {len(th.slices)} slice(s), {th.rows} rows every {th.recorded_dt:.4g} s "
            f"({th.rows * th.recorded_dt / 3600:.2f} h), gains for a {th.dt:g} s period"
            + (f"; {th.filled} bad or empty cells held" if th.filled else "")
            + "\n"
        )
        f.write(
            "slice  TC noise T2/T3  q_heat W^2/s | RISE k1       k2      tau s    filter rad/s  expected (noise, "
            "tracking) | Kalman expected"
            + (f" | cross-validated vs {th.cv_against}: RISE / Kalman / config" if th.cv_against else "")
            + "\n"
        )
        for s in th.slices:
            m, d = s.measured, s.rise
            cv = ""
            if s.cv:
                cv = (
                    " | "
                    + " / ".join(f"{s.cv[k]:.2f}" if k in s.cv else "-" for k in ("rise", "kalman", "config"))
                    + " degC"
                )
            f.write(
                f"{s.slice:5d}  {m.sigma2:.3f}/{m.sigma3:.3f}    {m.q_heat:10.3g}{'*' if m.used_t1 else ' '} | "
                f"{d.k1[0]:<12.7g} {d.k2[0]:<7.3g} {d.tau[0]:<8.5g} {d.filter_rad_s[0]:<12.4g}  "
                f"{s.rise_expected:5.2f} ({s.rise_noise:.2f}, {s.rise_tracking:.2f}) degC | "
                f"{s.kalman_expected:5.2f} degC{cv}\n"
            )
        if any(s.measured.used_t1 for s in th.slices):
            f.write("  * fitted with the validation T1 as well as T2 and T3\n")
        rise = np.mean([s.rise_expected for s in th.slices])
        kal = np.mean([s.kalman_expected for s in th.slices])
        better = "Kalman" if kal < rise else "RISE"
        f.write(
            f"  expected T1 hat RMS, mean over the slices: RISE {rise:.2f} degC, Kalman {kal:.2f} degC ({better} "
            f"better by {100 * abs(rise - kal) / max(rise, kal):.0f} %); thermal.method is '{cfg.thermal.method}'\n"
        )
    if dr is not None:
        rated = cfg.drive.rated_torque_nm
        cv = ""
        if dr.cv:
            cv = "; cross-validated vs the simulation's torque: " + ", ".join(
                f"{k} {100 * v / rated:.2f} %" for k, v in dr.cv.items()
            )
        f.write(
            f"kilnd tune {recording}: drive, {dr.seconds:.1f} s every {dr.dt * 1e3:.4g} ms; count noise "
            f"{dr.sigma_count:.3g} counts, current noise {dr.sigma_current:.3g} A, load density {dr.q_torque:.3g} "
            f"(N m)^2/s\n"
            f"  RISE k1 {dr.rise_k1:.5g}, tau {dr.rise_tau:.4g} s: expected {100 * dr.rise_expected / rated:.2f} % of "
            f"rated torque (noise {100 * dr.rise_noise / rated:.2f}, tracking {100 * dr.rise_tracking / rated:.2f}); "
            f"Kalman sigma_omega {dr.kalman_sigma_omega:.3g} rad/s, q_torque {dr.kalman_q_torque:.3g}: expected "
            f"{100 * dr.kalman_expected / rated:.2f} %{cv}; drive.torque_method is '{cfg.drive.torque_method}'\n"
        )


# ---------------------------------------------------------------------------------------------
# the overlay
# ---------------------------------------------------------------------------------------------
def _num(x: float) -> str:
    text = f"{float(x):.7g}"
    return text if any(c in text for c in ".en") else text + ".0"


def _values(a) -> str:
    vals = [float(x) for x in np.atleast_1d(a)]
    if all(v == vals[0] for v in vals):
        return _num(vals[0])
    return "[" + ", ".join(_num(v) for v in vals) + "]"


def _table(items: dict[str, object]) -> str:
    return "{ " + ", ".join(f"{k} = {v}" for k, v in items.items()) + " }"


def overlay_text(
    cfg: KilndConfig, cfg_path: Path, out: Path, recording: str, th: ThermalTuning | None, dr: DriveTuning | None
) -> str:
    """The overlay's text: extends CONFIG, sets the gain tables."""
    try:
        base = os.path.relpath(cfg_path.resolve(), out.resolve().parent)
    except ValueError:  # another drive
        base = str(cfg_path.resolve())
    lines = [
        MARKER + " (edit CONFIG instead; run it again to re-tune)",
        f"# from {Path(recording).name} for {cfg_path.name}; the criterion: noise gain x measured noise plus",
        "# tracking error at the measured process density (docs/commands.md, kilnd tune).",
    ]
    body: list[str] = []
    if th is not None:
        rc = cfg.slice_rc()
        n = rc.n
        t1, _ = cfg.thermal.observer_gains(rc, th.dt)
        k1, k2, tau, wf = (np.array(getattr(t1, f), dtype=float) for f in ("k1", "k2", "tau", "filter_rad_s"))
        k = cfg.thermal.kalman
        sig = per_slice(k.sigma_tc_c, n) if k is not None else np.full(n, np.nan)
        qh = per_slice(k.q_heat, n) if k is not None and k.q_heat is not None else np.full(n, np.nan)
        for s in th.slices:
            i = s.slice - 1
            k1[i], k2[i], tau[i], wf[i] = s.rise.k1[0], s.rise.k2[0], s.rise.tau[0], s.rise.filter_rad_s[0]
            sig[i], qh[i] = s.kalman_sigma, s.measured.q_heat
            m = s.measured
            lines.append(
                f"#   slice {s.slice}: TC noise {m.sigma2:.3f}/{m.sigma3:.3f} degC, q_heat {m.q_heat:.3g} W^2/s; "
                f"expected T1 hat RMS: RISE {s.rise_expected:.2f} degC, Kalman {s.kalman_expected:.2f} degC"
                + (f"; cross-validated RISE {s.cv['rise']:.2f} degC" if "rise" in s.cv else "")
            )
        tuned = {s.slice - 1 for s in th.slices}
        # a slice not in the recording keeps the config's (or, for Kalman, the tuned slices' median)
        sig = np.where(np.isnan(sig), np.median([s.kalman_sigma for s in th.slices]), sig)
        qh = np.where(np.isnan(qh), np.median([s.measured.q_heat for s in th.slices]), qh)
        q = default_q_gains(RiseDesign(k1, k2, tau, wf), th.dt)
        q_own = cfg.thermal.observer_gains(rc, th.dt)[1]
        qk1 = np.where([i in tuned for i in range(n)], q.k1, q_own.k1)
        qtau = np.where([i in tuned for i in range(n)], q.tau, q_own.tau)
        qk2 = np.where([i in tuned for i in range(n)], 0.0, q_own.k2)
        body += [
            "[thermal]",
            "t1_observer = "
            + _table({"k1": _values(k1), "k2": _values(k2), "tau_s": _values(tau), "filter_rad_s": _values(wf)}),
            "q_observer = " + _table({"k1": _values(qk1), "k2": _values(qk2), "tau_s": _values(qtau)}),
            "kalman = " + _table({"model": '"heat_random_walk"', "sigma_tc_c": _values(sig), "q_heat": _values(qh)}),
            "",
        ]
    if dr is not None:
        rated = cfg.drive.rated_torque_nm
        lines.append(
            f"#   drive: count noise {dr.sigma_count:.3g}, current noise {dr.sigma_current:.3g} A, load density "
            f"{dr.q_torque:.3g} (N m)^2/s; expected torque RMS: RISE {100 * dr.rise_expected / rated:.2f} %, "
            f"Kalman {100 * dr.kalman_expected / rated:.2f} % of rated"
        )
        body += [
            "[drive]",
            "torque_observer = " + _table({"k1": _num(dr.rise_k1), "k2": "0.0", "tau_s": _num(dr.rise_tau)}),
            "torque_kalman = "
            + _table({"sigma_omega": _num(dr.kalman_sigma_omega), "q_torque": _num(dr.kalman_q_torque)}),
            "",
        ]
    return "\n".join(lines + [f'extends = "{base}"', ""] + body)
