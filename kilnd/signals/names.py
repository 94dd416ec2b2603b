"""How signals are named on the bus (the key after the prefix), in one place.

Signals are named by place, then quantity, variable parts last: ``thermal/slice/3/t1_hat``,
``pyrometer/1/temperature``, ``drive/torque_hat``. The simulation's ground truth of a signal is
the same name under ``sim/``. Everything that builds or parses a name uses this module.
"""

from __future__ import annotations

import re

__all__ = [
    "ALARM_PREFIX",
    "BURNER_AIR",
    "BURNER_FUEL",
    "BURNER_HEAT",
    "COMMAND_STATUS",
    "DRIVE_COMMAND",
    "DRIVE_CURRENT",
    "DRIVE_ENCODER",
    "DRIVE_SIGNALS",
    "DRIVE_STATUS",
    "BZT_HAT",
    "INLET_TEMPERATURE",
    "OUTLET_TEMPERATURE",
    "SCANNER_STATUS",
    "SHELL_PROFILE",
    "SIM_PREFIX",
    "TI_PROFILE",
    "check_key",
    "parse_section_key",
    "parse_slice_key",
    "pyrometer_key",
    "sector_key",
    "section_key",
    "section_numbers",
    "slice_key",
    "slice_numbers",
    "truth",
]

SIM_PREFIX = "sim/"
ALARM_PREFIX = "alarms/"

DRIVE_ENCODER = "drive/encoder_count"
DRIVE_CURRENT = "drive/armature_current"
DRIVE_COMMAND = "drive/command"
COMMAND_STATUS = "status/commands"
DRIVE_STATUS = "status/drive"
BURNER_FUEL = "burner/fuel_flow"
BURNER_AIR = "burner/air_flow"
BURNER_HEAT = "burner/heat_rate"
# The production kiln (kilnd/tasks/sections.py): the shell scanner's profile and what the section
# task makes of it. A profile is one message per revolution (kilnd/signals/profiles.py).
SHELL_PROFILE = "shell/profile"  # the scanner's own profile (positions on the kiln, degC)
TI_PROFILE = "thermal/profile/ti_hat"  # every section's T_I estimate, at the section centres
BZT_HAT = "thermal/bzt_hat"  # the hottest section's T_I estimate, with its position_m
SCANNER_STATUS = "status/scanner"  # revolutions, missed, stuck images, rejected section means
INLET_TEMPERATURE = "inlet/temperature"  # gas at the feed end
OUTLET_TEMPERATURE = "outlet/temperature"  # the hood (burner end) pyrometer

# (name, unit) of everything the drive task publishes, in the order it puts them.
DRIVE_SIGNALS = (
    ("drive/speed", "rpm"),  # kiln speed
    ("drive/speed_ref", "rpm"),  # kiln speed reference after the ramp limiter
    ("drive/motor_speed", "rad/s"),
    ("drive/armature_current", "A"),
    ("drive/current_ref", "A"),
    ("drive/command", "V"),  # the analog output, as written
    ("drive/torque_hat", "N*m"),  # load torque at the motor shaft
    ("drive/kiln_torque_hat", "N*m"),  # the same at the kiln axis (x gear ratio)
)

_SLICE = re.compile(r"(?:sim/)?thermal/slice/(\d+)/([^/#]+)")
_SECTION = re.compile(r"(?:sim/)?thermal/section/(\d+)/([^/#]+)")


def slice_key(n: int, node: str) -> str:
    """``thermal/slice/{n}/{node}``: slice n (from 1) of the lab kiln, e.g. node t2 or t1_hat."""
    return f"thermal/slice/{n}/{node}"


def section_key(n: int, node: str) -> str:
    """``thermal/section/{n}/{node}``: section n (from 1, at the kiln's inlet) of a production
    kiln, e.g. node ts (the scanner's mean over the section), ti_hat or q_hat."""
    return f"thermal/section/{n}/{node}"


def parse_section_key(name: str) -> tuple[int, str] | None:
    """(section number, node) of ``[sim/]thermal/section/{n}/{node}``, else None."""
    m = _SECTION.fullmatch(name)
    return None if m is None else (int(m[1]), m[2])


def section_numbers(names, nodes: tuple[str, ...] | None = None) -> list[int]:
    """The section numbers, sorted, that occur in ``names`` (only with one of ``nodes`` if given)."""
    out = set()
    for name in names:
        parsed = parse_section_key(name)
        if parsed is not None and (nodes is None or parsed[1] in nodes):
            out.add(parsed[0])
    return sorted(out)


def truth(name: str) -> str:
    """The simulation's ground truth of a signal: ``sim/`` + its name."""
    return SIM_PREFIX + name


def pyrometer_key(k: int) -> str:
    """The k-th pyrometer (from 1, in config order)."""
    return f"pyrometer/{k}/temperature"


def sector_key(k: int, stat: str) -> str:
    """``shell/sector/{k}/{stat}``: a shell scanner's sector k (from 1) output, stat mean/min/max."""
    return f"shell/sector/{k}/{stat}"


def parse_slice_key(name: str) -> tuple[int, str] | None:
    """(slice number, node) of ``[sim/]thermal/slice/{n}/{node}``, else None."""
    m = _SLICE.fullmatch(name)
    return None if m is None else (int(m[1]), m[2])


def slice_numbers(names, nodes: tuple[str, ...] | None = None) -> list[int]:
    """The slice numbers, sorted, that occur in ``names`` (only with one of ``nodes`` if given)."""
    out = set()
    for name in names:
        parsed = parse_slice_key(name)
        if parsed is not None and (nodes is None or parsed[1] in nodes):
            out.add(parsed[0])
    return sorted(out)


# Zenoh key expressions: '/'-separated non-empty chunks; '#' and '?' are forbidden, '*' and '$'
# only appear in wildcards ('*', '**', '$*'). A publishing key must be concrete, so all four are
# rejected here; so is whitespace (legal for zenoh, but in a config file it is a typo).
_BAD_KEY_CHARS = re.compile(r"[*$#?\s]")


def check_key(key: str, what: str = "key") -> str:
    """Return ``key`` if it is a concrete zenoh key expression (no wildcard), else ValueError."""
    if not isinstance(key, str) or not key:
        raise ValueError(f"{what} must be a non-empty string")
    if key.startswith("/") or key.endswith("/"):
        raise ValueError(f"{what} {key!r} must not start or end with '/'")
    if "//" in key:
        raise ValueError(f"{what} {key!r} has an empty chunk ('//')")
    bad = _BAD_KEY_CHARS.search(key)
    if bad:
        raise ValueError(
            f"{what} {key!r} contains {bad.group()!r}: wildcards ('*', '**', '$*'), '#', '?' "
            "and whitespace are not allowed in a publishing key"
        )
    return key
