"""What every device driver implements, and the error it raises for a device fault.

A driver serves one device for one task: it is built from the device's config table and the
task's points on that device (in the task's order) and is used from one thread at a time.
"""

from __future__ import annotations

from typing import Protocol

from kilnd.config.base import Device
from kilnd.signals.points import Point


class DeviceError(Exception):
    """A device fault: refused or lost connection, timeout, malformed reply, device error code.

    The composite hardware catches it, marks the device's points BAD and reopens the driver in
    the background; it never reaches the loop.
    """


class DeviceDriver(Protocol):
    name: str
    settings: Device
    inputs: list[Point]
    outputs: list[Point]

    def open(self) -> None:
        """Connect and configure the device (ranges, extended features). Raises DeviceError."""

    def read(self, values: list[float], quality: list[int]) -> None:
        """Fill `values`/`quality` (aligned with `inputs`) in engineering units with a quality
        per point (kilnd.io.scaling). A point-level problem (an open thermocouple) is a quality;
        a device-level one raises DeviceError. No call blocks past `settings.timeout_s` per
        transaction."""

    def write(self, values: list[float]) -> None:
        """Send `values` (aligned with `outputs`, engineering units). Raises DeviceError."""

    def close(self) -> None:
        """Release the device. Never raises."""

    # Optional: ``bind_image(image)``, to fill the task's image beyond ``values`` (a profile's
    # preallocated AxialProfile) or read other devices' points (``derived = True``), see
    # drivers.hardware.
