"""``kilnd plot``: PNG figures of a recording, in the style of the thesis's figures.

    kilnd plot RECORDING --out DIR [CONFIG] [--column-map FILE.toml]

Writes into DIR (created if missing; existing files of these names are replaced):

=================  ==========================================================================
file               what it shows
=================  ==========================================================================
temperatures.png   per slice, the measured T2 (middle of the refractory), T3 (shell inside),
                   T4 (shell outside), degC (cf. the thesis's Fig 14)
t1.png             per slice, the burning-zone temperature: T1 hat (observer; a +-2 sigma band
                   when a Kalman filter recorded its std) against the validation thermocouple
                   T1, the pyrometer aimed at that slice (CONFIG's ``[[pyrometers]] slice``)
                   and the simulation's ground truth, degC (Figs 20-21)
heat_rate.png      per slice, the wall heat rate q_w hat against the simulation's q, W (Fig 22)
torque.png         the load torque at the motor shaft, torque_hat against the simulation's
                   truth, N*m, and the observer's error when the truth is recorded (Figs 27-28)
speed.png          kiln speed against its reference (and the simulation's truth), rpm; the
                   speed PI's output (current reference) and the armature current, A (Figs 33-34)
=================  ==========================================================================

A figure whose signals the recording lacks (a thermal-only recording has no drive) is skipped
with one notice; a recording with none of them is an error (exit 2), as are a file that cannot
be read as a recording and a bad CONFIG or column map. A vendor export is read through a column
map, as for ``kilnd replay``. Samples of quality bad are not drawn, and a line is broken where
its signal has a gap.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from kilnd.config.root import KilndConfig
from kilnd.signals.names import pyrometer_key, slice_key, truth
from kilnd.tools.common import Tool, run
from kilnd.tools.csv_format import STD_SUFFIX, Recording
from kilnd.tools.figures import (
    PlotError,
    Sources,
    TimeAxis,
    decimate,
    figure_legend,
    new_figure,
    require_matplotlib,
    save,
    slice_grid,
    slices_of,
    time_axis,
)

__all__ = ["FIGURES", "build_parser", "draw_t1", "main", "plot_recording", "pyrometer_slices"]

Line = tuple[str, dict]  # a signal and its matplotlib line style
Pyrometers = dict[int, list[tuple[str, str, int]]]  # slice -> [(signal, pyrometer name, k)]

# Recording columns any figure draws (read only these: a long recording has many others).
_KNOWN = re.compile(
    r"(?:sim/)?thermal/slice/\d+/(?:t1|t2|t3|t4|t1_hat|q_hat|q)(?:#std)?"
    r"|pyrometer/\d+/temperature"
    r"|(?:sim/)?drive/(?:speed|speed_ref|torque_hat|torque|current_ref|armature_current)(?:#std)?"
)
DEG = "°C"


def pyrometer_slices(cfg: KilndConfig | None) -> Pyrometers:
    """Which pyrometer (``pyrometer/{k}/temperature``, k from 1 in config order) looks at which slice."""
    out: Pyrometers = {}
    for k, p in enumerate(cfg.pyrometers if cfg is not None else [], start=1):
        out.setdefault(p.slice, []).append((pyrometer_key(k), p.name, k))
    return out


# ---------------------------------------------------------------------------------------------
# drawing
# ---------------------------------------------------------------------------------------------
def _line(ax, src: Sources, axis: TimeAxis, name: str, **style) -> bool:
    x, v = src.series(name, axis.scale)
    if x.size:
        ax.plot(x, v, **style)
    return bool(x.size)


def _band(ax, src: Sources, axis: TimeAxis, name: str, color: str) -> None:
    """+-2 sigma around ``name`` where its ``#std`` (a Kalman filter's) is recorded."""
    t, v, std = src.values(name, name + STD_SUFFIX)
    if t.size:
        step = max(1, t.size // 8000)  # a band needs no more points than the axes has pixels
        x = (t[::step] - src.t0) / axis.scale
        ax.fill_between(
            x,
            v[::step] - 2 * std[::step],
            v[::step] + 2 * std[::step],
            color=color,
            alpha=0.2,
            lw=0,
            label="±2σ (Kalman)",
        )


def _per_slice(
    src: Sources,
    axis: TimeAxis,
    slices: list[int],
    ylabel: str,
    lines: Callable[[int], Iterator[Line]],
    band: str | None = None,
):
    fig, axes = slice_grid(slices, axis, ylabel)
    for n, ax in axes.items():
        if band is not None:
            _band(ax, src, axis, slice_key(n, band), "tab:blue")
        for name, style in lines(n):
            _line(ax, src, axis, name, **style)
    figure_legend(fig, axes.values())
    return fig


def _temperature_lines(n: int) -> Iterator[Line]:
    yield slice_key(n, "t2"), dict(color="tab:orange", lw=1.0, label="T2 refractory (measured)")
    yield slice_key(n, "t3"), dict(color="tab:green", lw=1.0, label="T3 shell inside (measured)")
    yield slice_key(n, "t4"), dict(color="tab:brown", lw=1.0, label="T4 shell outside (measured)")


def draw_t1(src: Sources, axis: TimeAxis, slices: list[int], pyrometers: Pyrometers, measured: bool = False):
    """Per slice T1 hat against its references; ``measured`` adds T2 and T3 (``replay --plot``)."""

    def lines(n: int) -> Iterator[Line]:
        # The observer first, so that the references it should follow stay visible on top.
        yield slice_key(n, "t1_hat"), dict(color="tab:blue", lw=1.2, alpha=0.85, label="T1 hat (observer)")
        yield slice_key(n, "t1"), dict(color="tab:red", lw=0.8, label="T1 validation TC")
        for sig, name, k in pyrometers.get(n, []):
            yield (
                sig,
                dict(
                    color=("tab:purple", "tab:pink", "tab:olive", "tab:cyan")[(k - 1) % 4],
                    lw=0.8,
                    label=f"pyrometer {name}",
                ),
            )
        yield truth(slice_key(n, "t1")), dict(color="black", lw=1.0, ls="--", label="T1 ground truth (sim)")
        if measured:
            yield from list(_temperature_lines(n))[:2]

    return _per_slice(src, axis, slices, DEG, lines, band="t1_hat")


def _heat_rate_lines(n: int) -> Iterator[Line]:
    yield slice_key(n, "q_hat"), dict(color="tab:blue", lw=1.2, alpha=0.85, label="q_w hat (observer)")
    yield truth(slice_key(n, "q")), dict(color="black", lw=1.0, ls="--", label="q_w ground truth (sim)")


def _panels(axis: TimeAxis, n: int):
    """A figure of ``n`` axes stacked over one time axis."""
    fig = new_figure(6.5, 2.3 * n + 1.0)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False).ravel()
    axes[-1].set_xlabel(axis.label)
    return fig, axes


def _panel(ax, src: Sources, axis: TimeAxis, ylabel: str, lines: list[Line], band: str | None = None) -> None:
    if band is not None:
        _band(ax, src, axis, band, "tab:blue")
    for name, style in lines:
        _line(ax, src, axis, name, **style)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def _torque(src: Sources, axis: TimeAxis, pyrometers: Pyrometers):
    hat, truth = "drive/torque_hat", "sim/drive/torque"
    t, a, b = src.values(hat, truth)
    fig, axes = _panels(axis, 2 if t.size else 1)
    _panel(
        axes[0],
        src,
        axis,
        "load torque, motor shaft (N·m)",
        [
            (hat, dict(color="tab:blue", lw=1.0, alpha=0.85, label="torque hat (observer)")),
            (truth, dict(color="black", lw=1.0, ls="--", label="load torque (sim truth)")),
        ],
        band=hat,
    )
    if t.size:  # Fig 28: the observer's error
        x, e = decimate((t - src.t0) / axis.scale, a - b)
        axes[1].plot(x, e, color="tab:red", lw=0.8, label="torque hat − truth")
        axes[1].set_ylabel("observer error (N·m)")
        axes[1].grid(alpha=0.3)
        axes[1].legend(fontsize=8, loc="best")
    return fig


def _speed(src: Sources, axis: TimeAxis, pyrometers: Pyrometers):
    panels = [
        p
        for p in (
            (
                "kiln speed (rpm)",
                [
                    ("drive/speed", dict(color="tab:blue", lw=1.0, label="kiln speed (encoder)")),
                    ("drive/speed_ref", dict(color="tab:red", lw=1.0, ls="--", label="speed reference (ramped)")),
                    ("sim/drive/speed", dict(color="black", lw=0.8, ls=":", label="kiln speed (sim truth)")),
                ],
            ),
            (
                "armature current (A)",
                [
                    ("drive/current_ref", dict(color="tab:green", lw=1.0, label="current reference (speed PI output)")),
                    (
                        "drive/armature_current",
                        dict(color="tab:gray", lw=0.8, alpha=0.8, label="armature current (measured)"),
                    ),
                ],
            ),
        )
        if src.any(name for name, _ in p[1])
    ]
    fig, axes = _panels(axis, len(panels))
    for ax, (ylabel, lines) in zip(axes, panels):
        _panel(ax, src, axis, ylabel, lines)
    return fig


def _slice_figure(nodes: tuple[str, ...], ylabel: str, lines, band: str | None = None):
    def draw(src: Sources, axis: TimeAxis, pyrometers: Pyrometers):
        return _per_slice(src, axis, slices_of(src, nodes), ylabel, lines, band)

    return draw


@dataclass(frozen=True)
class FigureSpec:
    file: str
    title: str
    needs: Callable[[Sources, Pyrometers], bool]  # has the recording anything of it?
    wants: str  # for the notice when it is skipped
    draw: Callable[[Sources, TimeAxis, Pyrometers], object]


def _t1_slices(src: Sources, pyrometers: Pyrometers) -> list[int]:
    pyro = [n for n, ps in pyrometers.items() if any(src.has(sig) for sig, _, _ in ps)]
    return sorted(set(slices_of(src, ("t1_hat", "t1"))) | set(pyro))


FIGURES = (
    FigureSpec(
        "temperatures.png",
        "Measured temperatures by slice",
        lambda s, p: bool(slices_of(s, ("t2", "t3", "t4"))),
        "thermal/slice/N/t2, t3 or t4",
        _slice_figure(("t2", "t3", "t4"), DEG, _temperature_lines),
    ),
    FigureSpec(
        "t1.png",
        "Burning-zone temperature T1: observed vs validation",
        lambda s, p: bool(_t1_slices(s, p)),
        "thermal/slice/N/t1_hat, t1 or a pyrometer",
        lambda s, a, p: draw_t1(s, a, _t1_slices(s, p), p),
    ),
    FigureSpec(
        "heat_rate.png",
        "Wall heat rate q_w by slice",
        lambda s, p: bool(slices_of(s, ("q_hat", "q"))),
        "thermal/slice/N/q_hat or sim/thermal/slice/N/q",
        _slice_figure(("q_hat", "q"), "W", _heat_rate_lines),
    ),
    FigureSpec(
        "torque.png",
        "Load torque: observed vs actual",
        lambda s, p: s.any(("drive/torque_hat", "sim/drive/torque")),
        "drive/torque_hat or sim/drive/torque",
        _torque,
    ),
    FigureSpec(
        "speed.png",
        "Kiln speed vs reference, speed PI output",
        lambda s, p: s.any(("drive/speed", "drive/speed_ref", "sim/drive/speed")),
        "drive/speed, drive/speed_ref or sim/drive/speed",
        _speed,
    ),
)


def plot_recording(
    rec: Recording,
    out_dir: str | Path,
    pyrometers: Pyrometers | None = None,
    note: Callable[[str], None] = lambda msg: None,
) -> list[Path]:
    """Write every figure of :data:`FIGURES` the recording has signals for into ``out_dir``;
    ``note`` gets one line per skipped figure. Raises :class:`PlotError` when there is none."""
    require_matplotlib("kilnd plot")
    pyrometers = pyrometers or {}
    src = Sources(rec)
    todo = [f for f in FIGURES if f.needs(src, pyrometers)]
    if not todo:
        known = ", ".join(f.wants for f in FIGURES)
        raise PlotError(
            f"nothing to plot: {rec.path} has none of the signals kilnd plot draws ({known}) "
            "with a sample that is not bad; a vendor export needs a column map (--column-map)"
        )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PlotError(f"--out {out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    axis = time_axis(src)
    name = Path(rec.path).name
    written = []
    for f in FIGURES:
        if f not in todo:
            note(f"{f.file} skipped: the recording has no {f.wants} with a sample that is not bad")
            continue
        path = out / f.file
        save(f.draw(src, axis, pyrometers), path, f"{f.title} — {name}")
        written.append(path)
    return written


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kilnd plot",
        description="Write PNG figures of a recording: temperatures by slice, T1 observed vs validation, "
        "heat rate, load torque, speed (temperatures.png, t1.png, heat_rate.png, torque.png, "
        "speed.png). A figure whose signals the recording lacks is skipped with a notice.",
    )
    p.add_argument(
        "recording",
        metavar="RECORDING",
        help="recording CSV (kilnd record's or replay's format), or the historian's database: "
        "postgresql://USER@HOST/DB?prefix=kiln/2&from=T0[&to=T1] (T: RFC 3339 or now(-1h))",
    )
    p.add_argument(
        "config",
        nargs="?",
        default=None,
        metavar="CONFIG",
        help="TOML config (default: the shipped lab kiln): which pyrometer looks at which slice, [recording] columns",
    )
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="directory for the PNG files")
    p.add_argument(
        "--column-map", metavar="FILE.toml", help='rename the recording\'s columns: "vendor name" = "kilnd name" pairs'
    )
    return p


def main(argv: list[str] | None = None) -> int:
    # Intermixed: CONFIG may come after --out DIR, as in the usage line.
    args = build_parser().parse_intermixed_args(argv)
    return run("kilnd plot", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    cfg = tool.config(args.config)
    rec = tool.recording(args.recording, cfg, args.column_map, lambda name: bool(_KNOWN.fullmatch(name)))
    written = plot_recording(rec, args.out, pyrometer_slices(cfg), note=tool.note)
    tool.say(f"wrote {len(written)} figure(s) to {args.out}: " + ", ".join(p.name for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
