"""The 'hardware' backend: each device through the driver its transport names."""

from __future__ import annotations

import importlib

from drivers.base import DeviceDriver
from drivers.hardware import DeviceHardware
from kilnd.config.root import KilndConfig
from kilnd.runtime.backends import BackendError
from kilnd.signals.points import Point

TRANSPORTS: dict[str, str] = {
    "modbus-tcp": "drivers.labjack.t7:T7Driver",
    "ljm": "drivers.labjack.t7:T7Driver",
    "nidaqmx": "drivers.ni.daqmx:Ni9203Driver",
    "serial": "drivers.mfc.alicat:AlicatDriver",
    "opcua": "drivers.scanner.opcua:ScannerOpcuaDriver",
    "analog-inputs": "drivers.scanner.sectors:ScannerSectorsDriver",
}


# Where one transport serves several models, the model names its class.
MODELS: dict[tuple[str, str], str] = {
    ("nidaqmx", "ni-daqmx"): "drivers.ni.daqmx:NiDaqmxDriver",
}


def driver_class(transport: str, model: str | None = None):
    module, _, attr = MODELS.get((transport, model), TRANSPORTS[transport]).partition(":")
    return getattr(importlib.import_module(module), attr)


class HardwareBackend:
    def __init__(self, cfg: KilndConfig) -> None:
        self.cfg = cfg

    def _make(self, device: str, inputs: list[Point], outputs: list[Point]) -> DeviceDriver:
        settings = self.cfg.devices[device]
        try:
            return driver_class(settings.transport, settings.model)(device, settings, inputs, outputs)
        except ValueError as exc:  # a point the device cannot serve: the user's wiring
            raise BackendError(f"devices.{device}: {exc}") from None

    def _backoff(self, device: str) -> tuple[float, float]:
        d = self.cfg.devices[device]
        return d.backoff_s, d.backoff_max_s

    def hardware(self, task: str, inputs: list[Point], outputs: list[Point]) -> DeviceHardware:
        return DeviceHardware(task, inputs, outputs, self._make, self._backoff)


def create(cfg: KilndConfig) -> HardwareBackend:
    return HardwareBackend(cfg)
