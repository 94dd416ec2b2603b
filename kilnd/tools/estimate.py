"""``kilnd estimate``: identify the slices' R1, C1 (and R2, C2) from a recording, offline.

    kilnd estimate RECORDING [CONFIG] [--q-source auto|profile|burner] [--column-map FILE.toml]
                   [--slices 1,3] [--beta RAD_S] [--rel-err FRACTION]

The least-squares estimators of thesis eqs 6-21 (:class:`ThermalLeastSquares` for eq 3,
:class:`Layer2LeastSquares` for eq 4) run over the recording's rows. They need per slice the
validation thermocouple T1 (``thermal/slice/n/t1``), T2, T3 (for R2, C2), and the wall heat rate
q_w, from one of:

- ``profile``: the recorded heat rate ``sim/thermal/slice/n/q`` (a known test profile; the
  simulated kiln records it as ground truth);
- ``burner``: ``burner/fuel_flow`` x ``burner.heating_value_w_per_unit`` x ``burner.wall_fraction``
  x the slice's ``heat_share`` over the sum of all slices' shares;
- ``auto`` (default): ``profile`` when every slice has it, else ``burner``.

The output is a TOML snippet, one ``[[thermal.slices]]`` per slice with ``rc = {...}``: r1, c1,
r2, c2 as identified, r3, c3 and r_air from the config (the estimators do not see them). A
parameter the data do not excite is written ``nan`` and said to be not identified: the snippet
never shows a number for it as if it were known (and a config with ``nan`` is refused, so it
cannot be used by accident). With a constant heat rate at a steady state, R1 = theta1/theta2 is
fixed by the data but C1 is not (erratum 12).

Identified means: the estimator's information about the parameter's logarithm
(``excitation()``) exceeds ``sigma^2 t_corr / rel_err^2`` (``identified()``), with sigma the RMS of
the residual of the filtered derivative at the final estimate, t_corr the residual's integrated
autocorrelation time, and ``rel_err`` the relative standard error asked for (``--rel-err``,
5 %). The residual is taken as at least 1e-4 of the regressor terms, so that noise-free data
do not make a direction the data leave unexcited look identified. Each parameter's relative
standard error is printed next to it.

Offline details: the pipeline is the thermal task's own (:class:`SliceEstimation`,
kilnd/algorithms/slice_estimation.py), with its one rule for bad samples and gaps: a row with a
slice's input bad or missing is not used for that slice (counted in a notice), a slice steps
over the recorded time since its last used row, and after a gap longer than half the derivative
filter's time constant (1/(2 beta): 2.5 sample intervals at the default beta) its filters
restart, keeping the estimate. The heat rate is taken as held over the step that ends at its
sample (how the plant and the burner apply it). The estimator runs in coordinates scaled by the
config's values (theta / theta_config, which leaves its information measure unchanged) with no
normalisation (gamma = 0) and a weak prior at the config's values, so the result is the
least-squares fit of the whole recording.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kilnd.algorithms.slice_estimation import SliceEstimation
from kilnd.config.root import KilndConfig
from kilnd.signals.names import BURNER_FUEL, slice_key, truth
from kilnd.tools.common import Tool, ToolError, fraction, run
from kilnd.tools.csv_format import BAD, Recording

__all__ = ["Estimate", "EstimateError", "SliceEstimate", "build_parser", "estimate", "format_toml", "main"]

PARAMS = ("r1", "c1", "r2", "c2")
_P0 = 100.0  # prior variance in scaled coordinates: a standard deviation of 10x the config's value
_THETA_MIN = 1e-6  # in scaled coordinates
_MIN_STEPS = 10  # steps of eq 3 a slice needs to be estimated at all


class EstimateError(ToolError):
    """The recording cannot give an estimate as asked (a user's mistake); the message says why."""


@dataclass
class SliceEstimate:
    slice: int
    value: dict[str, float]  # r1, c1, r2, c2: the estimate (NaN where not identified)
    rel_se: dict[str, float]  # relative standard error of each (inf: no information)
    identified: dict[str, bool]
    skipped: int = 0  # rows with an input of the slice bad or missing, not used (eq 3)
    restarts: int = 0  # gaps after which the filters restarted (eq 3)


@dataclass
class Estimate:
    slices: list[SliceEstimate]
    q_source: str  # "profile" or "burner"
    q_description: str
    rows: int
    duration_s: float
    dt_s: float
    beta: float
    rel_err: float
    path: str
    max_gap_s: float = math.inf


def _usable(rec: Recording, name: str, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values, usable) at ``rows``: usable = carried, finite and not bad (the pipeline's rule)."""
    v = rec.values[name][rows]
    q = rec.quality[name][rows]
    return v, (q >= 0) & (q != BAD) & np.isfinite(v)


def estimate(
    cfg: KilndConfig,
    rec: Recording,
    q_source: str = "auto",
    beta: float | None = None,
    rel_err: float = 0.05,
    slices: list[int] | None = None,
    note: Callable[[str], None] = lambda msg: None,
) -> Estimate:
    n_cfg = len(cfg.thermal.slices)
    wanted = list(range(1, n_cfg + 1)) if slices is None else list(slices)
    for i in wanted:
        if not 1 <= i <= n_cfg:
            raise EstimateError(f"slice {i}: the config has slices 1..{n_cfg}")

    usable = []
    for i in wanted:
        lacking = [slice_key(i, n) for n in ("t1", "t2") if slice_key(i, n) not in rec]
        if lacking:
            note(
                f"slice {i}: not estimated: the recording lacks {', '.join(lacking)}"
                + (" (the validation thermocouple on the inner tube)" if slice_key(i, "t1") in lacking else "")
            )
        else:
            usable.append(i)
    if not usable:
        raise EstimateError("no slice has the validation T1 and T2 (thermal/slice/<n>/t1, t2) the estimator needs")
    has_profile = all(truth(slice_key(i, "q")) in rec for i in usable)
    if q_source == "auto":
        q_source = "profile" if has_profile else "burner"
    b = cfg.burner
    shares = np.array([s.heat_share for s in cfg.thermal.slices])
    shares = shares / shares.sum()
    if q_source == "profile":
        if not has_profile:
            missing = [truth(slice_key(i, "q")) for i in usable if truth(slice_key(i, "q")) not in rec]
            raise EstimateError(
                f"--q-source profile needs the recorded heat rate of every slice; missing "
                f"{', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''} "
                "(use --q-source burner)"
            )
        q_cols = [truth(slice_key(i, "q")) for i in usable]
        q_desc = "the recorded heat-rate profile (sim/thermal/slice/<n>/q)"
    elif q_source == "burner":
        if "burner/fuel_flow" not in rec:
            raise EstimateError("--q-source burner needs burner/fuel_flow in the recording")
        q_cols = ["burner/fuel_flow"]
        q_desc = (
            f"the burner: burner/fuel_flow x {b.heating_value_w_per_unit:g} W/unit x wall_fraction "
            f"{b.wall_fraction:g} x heat_share (normalised over the {n_cfg} slices)"
        )
    else:
        raise EstimateError(f"unknown --q-source {q_source!r} (auto, profile or burner)")

    with_t3 = [i for i in usable if slice_key(i, "t3") in rec]
    for i in usable:
        if i not in with_t3:
            note(f"slice {i}: no {slice_key(i, 't3')}: R2 and C2 are not estimated")
    names = sorted({slice_key(i, n) for i in usable for n in ("t1", "t2")} | {slice_key(i, "t3") for i in with_t3})
    names += q_cols
    rows = np.nonzero(rec.rows_with(names))[0]
    series, ok = {}, {}
    for name in names:
        series[name], ok[name] = _usable(rec, name, rows)
        if not ok[name].any():
            raise EstimateError(f"{name}: no good sample in the recording")
    m = len(usable)
    none = np.zeros(len(rows), dtype=bool)

    def cols(node: str, slices_: list[int]) -> tuple[np.ndarray, np.ndarray]:
        keys = [slice_key(i, node) for i in slices_]
        v = np.column_stack([series[k] if k in series else np.full(len(rows), np.nan) for k in keys])
        return v, np.column_stack([ok[k] if k in ok else none for k in keys])

    t1, ok1 = cols("t1", usable)
    t2, ok2 = cols("t2", usable)
    t3, ok3 = cols("t3", usable)
    sel = np.array(usable) - 1
    if q_source == "profile":
        q = np.column_stack([series[c] for c in q_cols])
        okq = np.column_stack([ok[c] for c in q_cols])
    else:
        q = np.outer(series["burner/fuel_flow"], b.heating_value_w_per_unit * b.wall_fraction * shares[sel])
        okq = np.repeat(ok["burner/fuel_flow"][:, None], m, axis=1)
    ok_eq3 = ok1 & ok2 & okq
    ok_eq4 = ok1 & ok2 & ok3
    used = int(ok_eq3.any(axis=1).sum())
    if used < _MIN_STEPS:
        raise EstimateError(f"only {used} rows with a slice's inputs all good: too few to estimate from")
    t = rec.t[rows]
    dts = np.diff(t)
    if np.any(dts <= 0):
        k = int(np.argmax(dts <= 0)) + 1
        raise EstimateError(f"two rows at the same time t={t[k]!r} (line {rec.line_of(int(rows[k]))})")
    dt_med = float(np.median(dts))
    beta = 0.2 / dt_med if beta is None else float(beta)
    if not (beta > 0 and math.isfinite(beta)):
        raise EstimateError("--beta must be a positive number (rad/s)")

    # Scaled coordinates: theta' = theta / theta_config, regressors multiplied by theta_config.
    rc = cfg.slice_rc()
    scale = np.stack(
        [
            1.0 / rc.c1[sel],
            1.0 / (rc.r1[sel] * rc.c1[sel]),
            1.0 / (rc.r1[sel] * rc.c2[sel]),
            1.0 / (rc.r2[sel] * rc.c2[sel]),
        ],
        axis=1,
    )
    # Each sample adds about one unit of information: k_ls from the regressors' power.
    with np.errstate(invalid="ignore"):
        p1 = (q * scale[:, 0]) ** 2 + ((t2 - t1) * scale[:, 1]) ** 2
        p2 = ((t1 - t2) * scale[:, 2]) ** 2 + ((t3 - t2) * scale[:, 3]) ** 2
    power = [float(np.mean(p[okm])) if okm.any() else 0.0 for p, okm in ((p1, ok_eq3), (p2, ok_eq4))]
    k_ls = [1.0 / (dt_med * (pw or 1.0)) for pw in power]
    ls = SliceEstimation(m, beta, 0.0, k_ls, _P0, 1.0, scale, theta_min=_THETA_MIN, keep_residuals=True)
    for k in range(len(t)):
        ls.step(float(t[k]), t1[k], t2[k], t3[k], q[k], ok_eq3[k], ok_eq4[k])
    identified, rel_se = ls.residual_report(rel_err, dt_med)
    params = ls.parameters()  # [C1, R1, C2, R2]
    col = {"c1": 0, "r1": 1, "c2": 2, "r2": 3}
    out = []
    for j, i in enumerate(usable):
        if ls.steps[0, j] < _MIN_STEPS:
            note(f"slice {i}: not estimated: only {ls.steps[0, j]} rows with its T1, T2 and heat rate all good")
            identified[j] = False
        ok_p = {p: bool(identified[j, col[p]]) for p in PARAMS}
        value = {p: float(params[j, col[p]]) if ok_p[p] else math.nan for p in PARAMS}
        se = {p: float(rel_se[j, col[p]]) for p in PARAMS}
        out.append(SliceEstimate(i, value, se, ok_p, int(ls.skipped[0, j]), int(ls.restarts[0, j])))
    for s_ in out:
        if s_.skipped:
            note(
                f"slice {s_.slice}: {s_.skipped} row(s) with a bad or missing T1, T2 or heat rate not used"
                + (
                    f"; {s_.restarts} gap(s) longer than {ls.max_gap_s:.3g} s: the filters restarted there"
                    if s_.restarts
                    else ""
                )
            )
    return Estimate(out, q_source, q_desc, used, float(t[-1] - t[0]), dt_med, beta, rel_err, rec.path, ls.max_gap_s)


def _num(x: float) -> str:
    """A TOML float with 5 significant digits (never an integer literal; nan for unknown)."""
    if math.isnan(x):
        return "nan"
    s = f"{x:.5g}"
    return s if any(c in s for c in ".en") else s + ".0"


def _pct(x: float) -> str:
    if not math.isfinite(x):
        return "no information"
    return f"±{x * 100:.2g} %" if x < 10 else f"±{x:.2g}x"


def format_toml(est: Estimate, cfg: KilndConfig) -> str:
    rc = cfg.slice_rc()
    lines = [
        f"# kilnd estimate: {est.path}: {est.rows} rows over {est.duration_s / 3600:.3g} h "
        f"({est.duration_s:.6g} s), sample interval {est.dt_s:.6g} s",
        f"# heat rate q_w: {est.q_description}",
        f"# least squares, thesis eqs 6-21 (beta = {est.beta:.3g} rad/s); identified = relative standard "
        f"error below {est.rel_err * 100:g} %; nan = not identified by this recording (give your own value)",
        "# r3, c3 and r_air are the config's: the estimators do not see them",
    ]
    for s in est.slices:
        k = s.slice - 1
        notes = []
        for p in PARAMS:
            if s.identified[p]:
                notes.append(f"{p} {_pct(s.rel_se[p])}")
            else:
                notes.append(f"{p} NOT identified ({_pct(s.rel_se[p])})")
        lines.append("")
        lines.append(f"[[thermal.slices]]  # slice {s.slice}")
        lines.append("# " + ", ".join(notes))
        cells = [f"{p} = {_num(s.value[p])}" for p in PARAMS]
        cells += [
            f"r3 = {_num(float(rc.r3[k]))}",
            f"c3 = {_num(float(rc.c3[k]))}",
            f"r_air = {_num(float(rc.r_air[k]))}",
        ]
        lines.append("rc = { " + ", ".join(cells) + " }")
    unexcited = [p for p in PARAMS if any(not s.identified[p] for s in est.slices)]
    if unexcited:
        lines.append("")
        lines.append(
            f"# not identified: {', '.join(unexcited)}: the recording does not pin them down to "
            f"{est.rel_err * 100:g} %. A longer recording or a varying heat rate (fuel steps, a "
            "heat-up) helps; a capacitance needs the latter; R2 and C2 also need R1."
        )
    return "\n".join(lines) + "\n"


def _slices(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected slice numbers like 1,3,4, got {text!r}") from None
    if not out:
        raise argparse.ArgumentTypeError("no slice numbers")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kilnd estimate",
        description="Identify the slices' R1, C1, R2, C2 from a recording (least squares, thesis eqs "
        "6-21) and print them as a config snippet; parameters the data do not excite are "
        "marked not identified.",
    )
    p.add_argument(
        "recording",
        metavar="RECORDING",
        help="recording CSV (kilnd record's format), or the historian's database: "
        "postgresql://USER@HOST/DB?prefix=kiln/2&from=T0[&to=T1] (T: RFC 3339 or now(-1h))",
    )
    p.add_argument(
        "config",
        nargs="?",
        default=None,
        metavar="CONFIG",
        help="TOML config (default: the shipped lab kiln): slices, burner, starting values; with a "
        "production kiln's [sections], each section's R1 and C_I from its shell temperature and the fuel",
    )
    p.add_argument(
        "--q-source",
        choices=("auto", "profile", "burner"),
        default="auto",
        help="heat rate: the recorded sim/thermal/slice/<n>/q profile, or the burner's fuel "
        "flow split over the slices (default: profile when recorded)",
    )
    p.add_argument("--column-map", metavar="FILE.toml", help="rename the recording's columns")
    p.add_argument("--slices", type=_slices, metavar="N,N", help="only these slices (1-based)")
    p.add_argument(
        "--beta", type=float, metavar="RAD_S", help="bandwidth of the derivative filter (default 0.2 / sample interval)"
    )
    p.add_argument(
        "--rel-err",
        type=fraction,
        default=0.05,
        metavar="FRACTION",
        help="relative standard error below which a parameter counts as identified (0.05)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd estimate", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    cfg = tool.config(args.config)
    if cfg.sections is not None:  # a production kiln: its sections' linings (estimate_sections)
        from kilnd.tools.estimate_sections import main_sections

        return main_sections(args, cfg, tool)
    n = len(cfg.thermal.slices)
    cols = {slice_key(i, node) for i in range(1, n + 1) for node in ("t1", "t2", "t3")}
    cols |= {truth(slice_key(i, "q")) for i in range(1, n + 1)} | {BURNER_FUEL}
    rec = tool.recording(args.recording, cfg, args.column_map, cols)
    est = estimate(cfg, rec, args.q_source, args.beta, args.rel_err, args.slices, note=tool.note)
    sys.stdout.write(format_toml(est, cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
