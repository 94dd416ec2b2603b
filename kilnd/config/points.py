"""The points each task reads and writes, named as on the bus and bound to the configured
device channels: what a config makes a task read, in one place (used by the tasks, the
checks, the backends and the offline tools)."""

from __future__ import annotations

from kilnd.config.drive import Drive
from kilnd.config.process import Burner, Pyrometer
from kilnd.config.thermal import Thermal
from kilnd.signals.names import (
    BURNER_AIR,
    BURNER_FUEL,
    DRIVE_COMMAND,
    DRIVE_CURRENT,
    DRIVE_ENCODER,
    pyrometer_key,
    slice_key,
)
from kilnd.signals.points import Point

__all__ = ["drive_points", "thermal_points"]


def _loop_params(ref) -> dict:
    return {"low": ref.span.low, "high": ref.span.high, "shunt_ohm": ref.shunt_ohm}


def thermal_points(thermal: Thermal, pyrometers: list[Pyrometer], burner: Burner) -> list[Point]:
    """The thermal task's inputs: slice thermocouples, pyrometers, fuel and air flows."""
    pts: list[Point] = []
    for n, sl in enumerate(thermal.slices, start=1):
        for node in ("t1", "t2", "t3", "t4"):
            ref = getattr(sl, node)
            if ref is not None:
                pts.append(Point(slice_key(n, node), "thermocouple", ref.device, ref.channel, "degC", {"tc": ref.tc}))
    for k, p in enumerate(pyrometers, start=1):
        pts.append(
            Point(
                pyrometer_key(k),
                "current_4_20",
                p.input.device,
                p.input.channel,
                p.input.span.unit,
                _loop_params(p.input),
            )
        )
    for key, ref in ((BURNER_FUEL, burner.fuel), (BURNER_AIR, burner.air)):
        pts.append(Point(key, "current_4_20", ref.device, ref.channel, ref.span.unit, _loop_params(ref)))
    return pts


def drive_points(drive: Drive) -> tuple[list[Point], list[Point]]:
    """The drive task's inputs (encoder, armature current) and output (the drive command)."""
    enc, cur, cmd = drive.encoder, drive.armature_current, drive.command
    inputs = [
        Point(DRIVE_ENCODER, "encoder", enc.device, enc.channel, "count", {"counts_per_rev": enc.counts_per_rev}),
        Point(DRIVE_CURRENT, "analog", cur.device, cur.channel, "A", {"scale": cur.scale, "offset_v": cur.offset_v}),
    ]
    unit = "A" if drive.current_loop == "drive" else "V"
    outputs = [
        Point(
            DRIVE_COMMAND,
            "analog_out",
            cmd.device,
            cmd.channel,
            unit,
            {"full_scale": cmd.full_scale, "full_scale_v": cmd.full_scale_v, "zero_v": cmd.zero_v},
        )
    ]
    return inputs, outputs
