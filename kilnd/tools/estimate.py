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

Offline details: each step uses the recorded time between rows; the heat rate is taken as held
over the step that ends at its sample (how the plant and the burner apply it); a bad or missing
sample holds the last good one (counted in a notice). The estimator runs in coordinates scaled
by the config's values (theta / theta_config, which leaves its information measure unchanged)
with no normalisation (gamma = 0) and a weak prior at the config's values, so the result is
the least-squares fit of the whole recording.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kilnd.algorithms.least_squares import Layer2LeastSquares, ThermalLeastSquares
from kilnd.config.root import KilndConfig
from kilnd.signals.names import BURNER_FUEL, slice_key, truth
from kilnd.tools.common import Tool, ToolError, fraction, run
from kilnd.tools.csv_format import BAD, Recording

__all__ = ["Estimate", "EstimateError", "SliceEstimate", "build_parser", "estimate", "format_toml", "main"]

PARAMS = ("r1", "c1", "r2", "c2")
_P0 = 100.0  # prior variance in scaled coordinates: a standard deviation of 10x the config's value
_THETA_MIN = 1e-6  # in scaled coordinates
_SIGMA_FLOOR = 1e-4  # residual taken as at least this fraction of the regressor terms


class EstimateError(ToolError):
    """The recording cannot give an estimate as asked (a user's mistake); the message says why."""


@dataclass
class SliceEstimate:
    slice: int
    value: dict[str, float]  # r1, c1, r2, c2: the estimate (NaN where not identified)
    rel_se: dict[str, float]  # relative standard error of each (inf: no information)
    identified: dict[str, bool]
    held: dict[str, int] = field(default_factory=dict)  # bad or missing samples held, per input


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


def _held_series(rec: Recording, name: str, rows: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(values at ``rows`` with bad/missing ones replaced by the last good one, index of the
    first good one, number replaced after it)."""
    v = rec.values[name][rows].copy()
    q = rec.quality[name][rows]
    good = (q >= 0) & (q != BAD) & np.isfinite(v)
    if not good.any():
        return v, len(v), 0
    first = int(np.argmax(good))
    idx = np.where(good, np.arange(len(v)), 0)
    np.maximum.accumulate(idx, out=idx)
    v = v[idx]
    return v, first, int((~good[first:]).sum())


def _corr_time(r: np.ndarray, dt: float) -> float:
    """Integrated autocorrelation time of a residual series (>= dt), summed to the first lag
    where the autocorrelation drops below 0.05."""
    r = r - r.mean()
    n = len(r)
    var = float(r @ r) / n if n else 0.0
    if n < 4 or var <= 0.0:
        return dt
    spec = np.fft.rfft(r, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[: n // 4] / (var * n)
    below = np.nonzero(acf < 0.05)[0]
    k = int(below[0]) if below.size else len(acf)
    return dt * max(1.0, 1.0 + 2.0 * float(acf[1:k].sum()))


def _identify(
    ls, wf1: np.ndarray, wf2: np.ndarray, af: np.ndarray, dt: float, rel_err: float
) -> tuple[np.ndarray, np.ndarray]:
    """(identified (N, 2), relative standard error (N, 2)) of an estimator after its run, from
    the residual of the filtered derivative at the final estimate."""
    th = ls.theta
    terms1, terms2 = wf1 * th[:, 0], wf2 * th[:, 1]
    resid = terms1 + terms2 - af  # (rows, N)
    sigma = np.sqrt(np.mean(resid**2, axis=0))
    floor = _SIGMA_FLOOR * np.sqrt(np.mean(terms1**2 + terms2**2, axis=0))
    sigma = np.maximum(sigma, floor)
    t_corr = np.array([_corr_time(resid[:, i], dt) for i in range(resid.shape[1])])
    noise = sigma**2 * t_corr  # (a_f units)^2 s
    identified = ls.identified((noise / rel_err**2)[:, None])
    with np.errstate(divide="ignore"):
        rel_se = np.sqrt(noise[:, None] / ls.excitation())
    return identified, rel_se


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
    inputs = {
        i: [slice_key(i, "t1"), slice_key(i, "t2")] + ([slice_key(i, "t3")] if i in with_t3 else []) for i in usable
    }
    names = sorted({n for v in inputs.values() for n in v} | set(q_cols))
    rows = np.nonzero(rec.rows_with(names))[0]
    series, held, start = {}, {}, 0
    for name in names:
        v, first, n_held = _held_series(rec, name, rows)
        if first >= len(rows):
            raise EstimateError(f"{name}: no good sample in the recording")
        series[name], held[name] = v, n_held
        start = max(start, first)
    rows = rows[start:]
    series = {k: v[start:] for k, v in series.items()}
    t = rec.t[rows]
    if len(t) < 10:
        raise EstimateError(f"only {len(t)} rows with every input good: too few to estimate from")
    dts = np.diff(t)
    if np.any(dts <= 0):
        k = int(np.argmax(dts <= 0)) + 1
        raise EstimateError(f"two rows at the same time t={t[k]!r} (line {rec.line_of(int(rows[k]))})")
    dt_med = float(np.median(dts))
    beta = 0.2 / dt_med if beta is None else float(beta)
    if not (beta > 0 and math.isfinite(beta)):
        raise EstimateError("--beta must be a positive number (rad/s)")

    rc = cfg.slice_rc()
    sel = np.array(usable) - 1
    t1 = np.column_stack([series[slice_key(i, "t1")] for i in usable])
    t2 = np.column_stack([series[slice_key(i, "t2")] for i in usable])
    if q_source == "profile":
        q = np.column_stack([series[c] for c in q_cols])
    else:
        q = np.outer(series["burner/fuel_flow"], b.heating_value_w_per_unit * b.wall_fraction * shares[sel])
    # Scaled coordinates: theta' = theta / theta_config, regressors multiplied by theta_config.
    s1, s2 = 1.0 / rc.c1[sel], 1.0 / (rc.r1[sel] * rc.c1[sel])
    w1, w2 = q * s1, (t2 - t1) * s2
    m = len(usable)
    power = float(np.mean(w1**2 + w2**2)) or 1.0
    k_ls = 1.0 / (dt_med * power)  # each sample adds about one unit of information
    ls = ThermalLeastSquares(m, beta, 0.0, k_ls, _P0, [1.0, 1.0], theta_min=_THETA_MIN, q_w_held=True)
    ls.reset(t1[0])
    n_steps = len(t) - 1
    rec_f = {name: np.empty((n_steps, m)) for name in ("wf1", "wf2", "af")}
    l2 = None
    if with_t3:
        j3 = [usable.index(i) for i in with_t3]
        sel3 = np.array(with_t3) - 1
        t3 = np.column_stack([series[slice_key(i, "t3")] for i in with_t3])
        u1, u2 = 1.0 / (rc.r1[sel3] * rc.c2[sel3]), 1.0 / (rc.r2[sel3] * rc.c2[sel3])
        v1, v2 = (t1[:, j3] - t2[:, j3]) * u1, (t3 - t2[:, j3]) * u2
        k2 = 1.0 / (dt_med * (float(np.mean(v1**2 + v2**2)) or 1.0))
        l2 = Layer2LeastSquares(len(with_t3), beta, 0.0, k2, _P0, [1.0, 1.0], theta_min=_THETA_MIN)
        y2 = t2[:, j3]
        l2.reset(y2[0])
        rec_2 = {name: np.empty((n_steps, len(with_t3))) for name in ("wf1", "wf2", "af")}
    for k in range(1, len(t)):
        dt = float(dts[k - 1])
        ls.update(t1[k], w1[k], w2[k], dt)
        rec_f["wf1"][k - 1], rec_f["wf2"][k - 1], rec_f["af"][k - 1] = ls.wf1, ls.wf2, ls.a_f
        if l2 is not None:
            l2.update(y2[k], v1[k], v2[k], dt)
            rec_2["wf1"][k - 1], rec_2["wf2"][k - 1], rec_2["af"][k - 1] = l2.wf1, l2.wf2, l2.a_f

    ident1, se1 = _identify(ls, rec_f["wf1"], rec_f["wf2"], rec_f["af"], dt_med, rel_err)
    theta1 = ls.theta[:, 0] * s1  # 1/C1
    theta2 = ls.theta[:, 1] * s2  # 1/(R1 C1)
    c1, r1 = 1.0 / theta1, theta1 / theta2
    out = []
    if l2 is not None:
        ident2, se2 = _identify(l2, rec_2["wf1"], rec_2["wf2"], rec_2["af"], dt_med, rel_err)
        phi1 = l2.theta[:, 0] * u1  # 1/(R1 C2)
        phi2 = l2.theta[:, 1] * u2  # 1/(R2 C2)
    for j, i in enumerate(usable):
        r1_ok, c1_ok = bool(ident1[j, 1]), bool(ident1[j, 0])
        value = {
            "r1": float(r1[j]) if r1_ok else math.nan,
            "c1": float(c1[j]) if c1_ok else math.nan,
            "r2": math.nan,
            "c2": math.nan,
        }
        se = {"r1": float(se1[j, 1]), "c1": float(se1[j, 0]), "r2": math.inf, "c2": math.inf}
        ok = {"r1": r1_ok, "c1": c1_ok, "r2": False, "c2": False}
        if l2 is not None and i in with_t3:
            j2 = with_t3.index(i)
            # C2 = 1/(R1 phi1) and R2 = R1 phi1/phi2 need R1 too.
            se["c2"] = math.hypot(float(se2[j2, 0]), se["r1"])
            se["r2"] = math.hypot(float(se2[j2, 1]), se["r1"])
            ok["c2"] = bool(ident2[j2, 0]) and r1_ok and se["c2"] < rel_err
            ok["r2"] = bool(ident2[j2, 1]) and r1_ok and se["r2"] < rel_err
            r1_hat = float(r1[j])
            if ok["c2"]:
                value["c2"] = 1.0 / (r1_hat * float(phi1[j2]))
            if ok["r2"]:
                value["r2"] = r1_hat * float(phi1[j2]) / float(phi2[j2])
        own_q = [truth(slice_key(i, "q"))] if q_source == "profile" else q_cols
        h = {n: held[n] for n in inputs[i] + own_q if held.get(n)}
        out.append(SliceEstimate(i, value, se, ok, h))
    for s in out:
        for name, count in s.held.items():
            note(f"slice {s.slice}: {count} bad or missing sample(s) of {name} held at the last good value")
    return Estimate(out, q_source, q_desc, len(t), float(t[-1] - t[0]), dt_med, beta, rel_err, rec.path)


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
        help="TOML config (default: the shipped lab kiln): slices, burner, starting values",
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
    n = len(cfg.thermal.slices)
    cols = {slice_key(i, node) for i in range(1, n + 1) for node in ("t1", "t2", "t3")}
    cols |= {truth(slice_key(i, "q")) for i in range(1, n + 1)} | {BURNER_FUEL}
    rec = tool.recording(args.recording, cfg, args.column_map, cols)
    est = estimate(cfg, rec, args.q_source, args.beta, args.rel_err, args.slices, note=tool.note)
    sys.stdout.write(format_toml(est, cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
