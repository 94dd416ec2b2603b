"""The alarms each task raises, built from ``[alarms]``, and their publication on the bus
(``alarms/{name}``, JSON; see :mod:`kilnd.operator.alarms` for the states)."""

from __future__ import annotations

from kilnd.config.safety import AlarmLimit, Alarms
from kilnd.operator.alarms import Alarm, AlarmBoard
from kilnd.signals.names import ALARM_PREFIX
from kilnd.signals.points import Point
from kilnd.signals.publisher import Publisher


def _limit(name: str, spec: AlarmLimit, message: str, unit: str) -> list[Alarm]:
    if not spec.enabled:
        return []
    return [
        Alarm(
            name,
            message,
            unit,
            limit=spec.limit,
            deadband=spec.deadband,
            delay_s=spec.delay_s,
            latch=spec.latch,
            severity=spec.severity,
        )
    ]


def sensor_alarms(alarms: Alarms, inputs: list[Point]) -> list[Alarm]:
    s = alarms.sensor
    if not s.enabled:
        return []
    return [
        Alarm(
            f"sensor/{p.signal}",
            f"{p.signal} ({p.device} {p.channel}) has failed",
            p.unit,
            delay_s=s.delay_s,
            latch=s.latch,
            severity=s.severity,
        )
        for p in inputs
    ]


def drive_alarms(alarms: Alarms, inputs: list[Point]) -> list[Alarm]:
    return _limit(
        "drive_overload",
        alarms.drive_overload,
        "drive overload: load torque above its limit (x rated torque)",
        "x rated",
    ) + sensor_alarms(alarms, inputs)


def thermal_alarms(alarms: Alarms, inputs: list[Point]) -> list[Alarm]:
    a = alarms
    return (
        _limit("bzt_high", a.bzt_high, "burning-zone temperature high (hottest slice's T1 hat)", "degC")
        + _limit("shell_high", a.shell_high, "shell temperature high (hottest T4)", "degC")
        + sensor_alarms(alarms, inputs)
    )


def alarm_names(alarms: Alarms, drive_inputs: list[Point], thermal_inputs: list[Point]) -> frozenset[str]:
    return frozenset(a.name for a in drive_alarms(alarms, drive_inputs) + thermal_alarms(alarms, thermal_inputs))


class AlarmOutput:
    """Declares ``alarms/{name}`` for a board's alarms; publishes the due ones as JSON."""

    def __init__(self, board: AlarmBoard, publisher: Publisher) -> None:
        self.board = board
        self.pub = publisher
        self._handles = {a.name: publisher.declare(ALARM_PREFIX + a.name, a.unit) for a in board}
        self._wall_offset = 0.0  # wall - monotonic, to stamp 'since' in wall time
        self._wall = 0.0

    def publish(self, t: float, wall: float) -> None:
        self._wall_offset = wall - t
        self._wall = wall
        self.board.publish(t, self._emit)

    def _emit(self, alarm: Alarm) -> None:
        since = None if alarm.since is None else alarm.since + self._wall_offset
        self.pub.put_json(self._handles[alarm.name], alarm.to_json(since, self._wall))
