"""Plausibility checks on inputs, alarm limits and the drive's safe state (issue 'keeps the kiln
safe'). Defaults suit the lab kiln; a production kiln sets its own limits."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from kilnd.config.base import Finite, Strict

NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class Range(Strict):
    """Physically possible values; outside them the reading is BAD ('out_of_range')."""

    low: Finite
    high: Finite

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if not self.low < self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")
        return self


class InputChecks(Strict):
    """Checks applied to every input after its device read, in the task's own cycle.

    ``frozen_s``: a good value that stays bit-identical this long is BAD ('frozen'): a real
    thermocouple or current reading always moves in its last bits, a hung register does not.
    0 turns the check off. The encoder is exempt (a stopped kiln's count does not move).
    """

    frozen_s: NonNegative = 30.0
    # degC; narrowed further to the range of each thermocouple's type (K: -270 .. 1372, ...)
    thermocouple: Range = Range(low=-50.0, high=2400.0)
    tc_type_range: bool = True
    armature_current: Range = Range(low=-60.0, high=60.0)  # A
    drive_frozen_s: NonNegative = 5.0  # frozen_s for the drive's armature current


class AlarmLimit(Strict):
    """A high alarm: active when the value exceeds ``limit`` for ``delay_s``; it clears below
    ``limit - deadband``. A latched alarm stays (``rtn_unack``) until acknowledged."""

    enabled: bool = True
    limit: Finite
    deadband: NonNegative = 0.0
    delay_s: NonNegative = 0.0
    latch: bool = True
    severity: Literal["alarm", "warning"] = "alarm"


class SensorAlarm(Strict):
    """One alarm per input, 'sensor/<signal>': active while its quality is BAD for delay_s."""

    enabled: bool = True
    delay_s: NonNegative = 2.0
    latch: bool = False
    severity: Literal["alarm", "warning"] = "warning"


class Alarms(Strict):
    # The burning zone: the hottest slice's T1 hat (with good or uncertain quality).
    bzt_high: AlarmLimit = AlarmLimit(limit=1500.0, deadband=10.0, delay_s=5.0)
    # The shell: the hottest outer-layer thermocouple (T4) of any slice.
    shell_high: AlarmLimit = AlarmLimit(limit=400.0, deadband=5.0, delay_s=5.0)
    # The drive: load torque at the motor shaft as a fraction of drive.rated_torque_nm.
    drive_overload: AlarmLimit = AlarmLimit(limit=1.1, deadband=0.05, delay_s=1.0)
    sensor: SensorAlarm = SensorAlarm()
    republish_s: Annotated[float, Field(gt=0)] = 1.0  # every alarm again, for late subscribers


class SafeState(Strict):
    """What the drive does when it can no longer be trusted to follow its reference.

    Triggers: the encoder or the armature current BAD for longer than ``stale_s``, or
    the drive task overrunning every cycle for ``max_overrun_s`` of wall time (a sustained overload, not one
    stall of the machine, which costs one overrun however long it is). Then, while the kiln is
    hot (its hottest temperature above ``hot_above_c``, or unknown; cold again only 20 degC
    below it), the drive creeps at ``creep_rpm`` -- a stopped hot kiln bends its shell -- and it
    stops when cold or on an explicit operator stop. Creep needs the encoder: without it the
    drive coasts (see kilnd.tasks.drive_modes). A measured speed above 1.25 x
    drive.speed_max_rpm for stale_s (overspeed) is a cause too. The safe state is latched until an operator
    sends auto or manual once the cause is gone. At shutdown the drive writes zero current.
    """

    creep_rpm: Annotated[float, Field(gt=0, le=2)] = 0.3
    hot_above_c: Finite = 150.0
    # Longer than a device's reopen after a lost reply (drivers.hardware reopens at once).
    stale_s: Annotated[float, Field(gt=0)] = 0.5
    max_overrun_s: Annotated[float, Field(gt=0)] = 1.0
    initial_mode: Literal["auto", "manual", "creep", "stop"] = "auto"
