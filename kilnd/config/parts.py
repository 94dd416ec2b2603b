"""The part of the config each task takes: a task sees its own tables, not the whole file."""

from __future__ import annotations

from dataclasses import dataclass

from kilnd.algorithms.kiln_sections import SectionRC
from kilnd.algorithms.rc_model import SliceRC
from kilnd.config.drive import Drive
from kilnd.config.loop import TaskRate
from kilnd.config.process import Burner
from kilnd.config.safety import Alarms, InputChecks
from kilnd.config.sections import Sections
from kilnd.config.thermal import Thermal
from kilnd.signals.points import Point

__all__ = ["DrivePart", "SectionsPart", "ThermalPart"]


@dataclass(frozen=True)
class DrivePart:
    drive: Drive
    rate: TaskRate
    signals: InputChecks
    alarms: Alarms
    inputs: list[Point]
    outputs: list[Point]
    publish_truth: bool = False  # publish the backend's ground truth under sim/


@dataclass(frozen=True)
class ThermalPart:
    thermal: Thermal
    rate: TaskRate
    rc: SliceRC  # every slice's R and C, given or derived from its geometry
    burner: Burner
    signals: InputChecks
    alarms: Alarms
    inputs: list[Point]
    digital_devices: frozenset[str] = frozenset()  # devices whose readings are rounded (no frozen check)
    publish_truth: bool = False


@dataclass(frozen=True)
class SectionsPart:
    """The production kiln's thermal task (kilnd.tasks.sections)."""

    sections: Sections
    rate: TaskRate
    rc: SectionRC  # every section's R and C, given or derived from the geometry
    burner: Burner
    signals: InputChecks
    alarms: Alarms
    inputs: list[Point]
    revolution_s: float  # the nominal revolution period: the Kalman filter's nominal dt
    publish_truth: bool = False
