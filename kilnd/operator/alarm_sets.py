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
    """Declares ``alarms/{name}`` for a board's alarms; publishes the due ones as JSON.

    An alarm republished as it was (the every-``republish_s`` round: most alarms are normal and
    stay so) is sent as its last payload with the new ``ts`` (``Publisher.republish``): no dict,
    no JSON encoding. Nothing is published when the publisher keeps none of the alarms."""

    def __init__(self, board: AlarmBoard, publisher: Publisher) -> None:
        self.board = board
        self.pub = publisher
        self._handles = {a.name: publisher.declare(ALARM_PREFIX + a.name, a.unit) for a in board}
        self._said: dict[str, tuple] = {}  # what each alarm's last payload said, but its ts
        self._same: list[tuple[int, Alarm]] = []  # this round's alarms unchanged since then
        self._silent = not any(publisher.wants(h) for h in self._handles.values())
        self._wall_offset = 0.0  # wall - monotonic, to stamp 'since' in wall time
        self._wall = 0.0

    def publish(self, t: float, wall: float) -> None:
        if self._silent:
            return
        self._wall_offset = wall - t
        self._wall = wall
        self._same = []
        self.board.publish(t, self._emit)
        if self._same:
            missing = set(self.pub.republish_many([h for h, _ in self._same], wall))
            for h, alarm in self._same:
                if h in missing:
                    self._put(h, alarm)

    def _emit(self, alarm: Alarm) -> None:
        handle = self._handles[alarm.name]
        if self._said.get(alarm.name) == self._key(alarm):
            self._same.append((handle, alarm))  # as last sent: republished with the new ts
        else:
            self._put(handle, alarm)

    def _key(self, alarm: Alarm) -> tuple:
        since = None if alarm.since is None else alarm.since + self._wall_offset
        return (alarm.state, alarm.active, alarm.value, since, alarm.limit)

    def _put(self, handle: int, alarm: Alarm) -> None:
        key = self._said[alarm.name] = self._key(alarm)
        self.pub.put_json(handle, alarm.to_json(key[3], self._wall))
