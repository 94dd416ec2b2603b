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
    stay so) is sent as its last payload with the new ``ts``, all such of a round in one
    ``Publisher.republish_many``: no dict, no JSON encoding. Nothing is published when the
    publisher keeps none of the alarms."""

    def __init__(self, board: AlarmBoard, publisher: Publisher) -> None:
        self.board = board
        self.pub = publisher
        self._handles = {a.name: publisher.declare(ALARM_PREFIX + a.name, a.unit) for a in board}
        self._items = [(a, self._handles[a.name]) for a in board]
        self._said: list[tuple | None] = [None] * len(self._items)  # each one's last payload, but its ts
        self._silent = not any(publisher.wants(h) for h in self._handles.values())

    def publish(self, t: float, wall: float) -> None:
        if self._silent:
            return
        offset = wall - t  # wall - monotonic, to stamp 'since' in wall time
        every = self.board.round_due(t)
        said = self._said
        same: list[int] = []  # this round's alarms as last sent: republished with the new ts
        for k, (a, h) in enumerate(self._items):
            if not (every or a.changed):
                continue
            a.changed = False
            since = a.since
            key = (a.state, a.active, a.value, None if since is None else since + offset, a.limit)
            if key == said[k]:
                same.append(h)
            else:
                said[k] = key
                self.pub.put_json(h, a.to_json(key[3], wall))
        missing = self.pub.republish_many(same, wall) if same else None
        if missing:  # none of the last payload kept to resend (a publisher without): sent whole
            for (a, h), last in zip(self._items, said):
                if h in missing and last is not None:
                    self.pub.put_json(h, a.to_json(last[3], wall))
