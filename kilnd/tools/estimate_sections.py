"""``kilnd estimate RECORDING CONFIG`` with a production-kiln config ([sections]): identify each
section's lining - R_1, C_I and its share of the fuel heat - from the recorded shell
temperatures (``thermal/section/<n>/ts``) and fuel flow (``burner/fuel_flow``), by least squares
on the section model (kilnd.algorithms.section_ls). C_s, R_2 and rho_B are the config's (from
the geometry or given): fuel data alone cannot separate R_2 from the heat share.

The output is a TOML snippet: ``[sections]`` with ``rc = [...]`` one row per section (r1 and c_i
as identified, nan where the recording does not identify them to --rel-err; r2 and c_s from the
config) and ``rho_b`` from the config, and per section a comment with the relative standard
errors and the heat share. Inlet and outlet temperatures, if recorded, are not used: the gas
temperature along the kiln between them is not known. A recording of a steady kiln (constant
fuel) identifies the heat share only; fuel steps over a day or more identify R_1 and C_I.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from kilnd.algorithms.section_ls import SectionFit, fit_sections
from kilnd.config.root import KilndConfig
from kilnd.signals.names import BURNER_FUEL, section_key
from kilnd.tools.common import Tool, ToolError
from kilnd.tools.csv_format import BAD, Recording

__all__ = ["columns", "estimate_sections", "format_sections_toml", "main_sections"]

BETA = 1.0 / 7200.0  # rad/s: the state-variable filter (measured best on a 72 h test recording)


def columns(cfg: KilndConfig) -> set[str]:
    assert cfg.sections is not None
    return {section_key(i, "ts") for i in range(1, cfg.sections.n + 1)} | {BURNER_FUEL}


def _held(rec: Recording, name: str, rows: np.ndarray) -> tuple[np.ndarray, int]:
    v = rec.values[name][rows].copy()
    good = (rec.quality[name][rows] != BAD) & np.isfinite(v)
    if not good.any():
        raise ToolError(f"{name}: no good sample in the recording")
    idx = np.where(good, np.arange(len(v)), -1)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(good))
    idx[:first] = first
    return v[idx], int((~good).sum())


def estimate_sections(
    cfg: KilndConfig, rec: Recording, beta: float | None = None, rel_err: float = 0.05, note=lambda msg: None
) -> SectionFit:
    s = cfg.sections
    assert s is not None
    n = s.n
    names = [section_key(i, "ts") for i in range(1, n + 1)]
    missing = [x for x in names + [BURNER_FUEL] if x not in rec]
    if missing:
        raise ToolError(
            f"the recording lacks {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''} "
            "(the section task's ts per section and the fuel flow)"
        )
    rows = np.nonzero(rec.present(names[0]))[0]  # one row per revolution
    if len(rows) < 20:
        raise ToolError(f"only {len(rows)} revolutions in the recording: too few to estimate from")
    t = rec.t[rows]
    if np.any(np.diff(t) <= 0):
        raise ToolError("two revolutions at the same time in the recording")
    ts = np.empty((len(rows), n))
    for i, name in enumerate(names):
        ts[:, i], held = _held(rec, name, rows)
        if held:
            note(f"{name}: {held} bad or missing sample(s) held at the last good value")
    ft, fv, fq = rec.samples(BURNER_FUEL)
    ok = (fq != BAD) & np.isfinite(fv)
    if not ok.any():
        raise ToolError(f"{BURNER_FUEL}: no good sample in the recording")
    # the fuel flow at each revolution: its last good sample before (how the kiln had it)
    k = np.clip(np.searchsorted(ft[ok], t, side="right") - 1, 0, None)
    q_fuel = fv[ok][k] * cfg.burner.heating_value_w_per_unit
    b = BETA if beta is None else float(beta)
    if not (b > 0 and math.isfinite(b)):
        raise ToolError("--beta must be a positive number (rad/s)")
    try:
        return fit_sections(cfg.section_rc(), t, ts, q_fuel, s.ambient_c, b, rel_err)
    except ValueError as exc:
        raise ToolError(f"{rec.path}: {exc}") from None


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "nan"
    s = f"{x:.5g}"
    return s if any(c in s for c in ".en") else s + ".0"


def _pct(x: float) -> str:
    return "no information" if not math.isfinite(x) else (f"±{x * 100:.2g} %" if x < 10 else f"±{x:.2g}x")


def format_sections_toml(fit: SectionFit, cfg: KilndConfig, path: str, rel_err: float) -> str:
    rc = cfg.section_rc()
    lines = [
        f"# kilnd estimate: {path}: {fit.rows} revolutions used; section R_1 and C_I by least squares",
        "# (kilnd/algorithms/section_ls.py); r2, c_s and rho_b are the config's; identified = relative",
        f"# standard error below {rel_err * 100:g} %; nan = not identified by this recording",
        "[sections]",
        "rc = [",
    ]
    for i in range(rc.n):
        r1 = float(fit.r1[i]) if fit.identified["r1"][i] else math.nan
        ci = float(fit.c_i[i]) if fit.identified["c_i"][i] else math.nan
        notes = []
        for key, label in (("r1", "r1"), ("c_i", "c_i"), ("w", "heat share")):
            ok = fit.identified[key][i]
            notes.append(f"{label} {'' if ok else 'NOT identified '}({_pct(float(fit.rel_se[key][i]))})")
        share = f"{fit.w[i] * 100:.3g} %" if fit.identified["w"][i] else "?"
        lines.append(f"    # section {i + 1}: {', '.join(notes)}; {share} of the fuel heat")
        cells = f"r1 = {_num(r1)}, r2 = {_num(float(rc.r2[i]))}, c_s = {_num(float(rc.c_s[i]))}, c_i = {_num(ci)}"
        lines.append(f"    {{ {cells} }},")
    lines.append("]")
    lines.append("rho_b = [" + ", ".join(_num(float(x)) for x in rc.rho_b) + "]")
    if not (fit.identified["r1"].all() and fit.identified["c_i"].all()):
        lines.append(
            "# not identified: a recording needs the fuel rate to change (steps of ~10 % for hours, over a"
            " day or more) to pin the lining's R_1 and C_I down"
        )
    return "\n".join(lines) + "\n"


def main_sections(args: argparse.Namespace, cfg: KilndConfig, tool: Tool) -> int:
    """The production-kiln branch of ``kilnd estimate`` (see the module docstring)."""
    rec = tool.recording(args.recording, cfg, args.column_map, columns(cfg))
    fit = estimate_sections(cfg, rec, args.beta, args.rel_err, note=tool.note)
    sys.stdout.write(format_sections_toml(fit, cfg, rec.path, args.rel_err))
    return 0
