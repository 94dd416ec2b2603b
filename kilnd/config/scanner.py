"""Shell scanners as devices in ``[devices]``: an infrared line scanner read over OPC UA
(model ``scanner-opcua``), or its 4-20 mA sector outputs read on existing analog inputs (model
``scanner-sectors``). Either gives one axial profile, a ``shell_profile`` point (default signal
``shell/profile``), that the task reading it finds preallocated in its process image.

Positions are kiln metres from the inlet (the profile payload's convention). A scanner reports
its own positions (its scan angle turned into metres, or metres from its own origin); the
calibration maps them: ``z = offset_m + direction * scale * s``. ``direction = -1`` for a
scanner that counts from the burner end. The points are put in increasing ``z``.

What becomes quality (the driver's checks, ``[devices.NAME.checks]``):

- a point inside a ``blocked_m`` band (a tyre, the girth gear: hidden by design) or with no
  valid reading (NaN, outside ``valid_range_c``, flagged invalid by the scanner): BAD;
- a point at or above ``hot_spot_c``: UNCERTAIN (the value is kept: a hot spot is real, but the
  section model does not describe the shell over lost refractory);
- more than ``max_dropout`` of the points outside the blocked bands without a valid reading (dust,
  a blocked view): the profile UNCERTAIN; none valid: BAD;
- a revolution counter that jumps by more than one (missed revolutions): that revolution
  UNCERTAIN;
- ``stuck_revolutions`` identical images in a row while the counter advances (a stuck scanner):
  BAD until the image changes;
- no revolution for ``max_lap_s`` (the kiln stopped, the scanner no longer triggers): BAD.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from kilnd.config.base import CurrentLoopInput, Device, Finite, PositiveFloat, Strict
from kilnd.config.opcua_policies import DEFAULT_POLICIES, PolicyName
from kilnd.signals.names import SHELL_PROFILE, check_key, sector_key
from kilnd.signals.points import Point

__all__ = [
    "DEVICE_MODELS",
    "SCANNER_MODELS",
    "SECURITY_PATHS",
    "AnyDevice",
    "AxialCalibration",
    "ScannerChecks",
    "ScannerNodes",
    "ScannerOpcua",
    "ScannerSectors",
    "Sector",
    "SectorChecks",
    "describe",
    "scanner_inputs",
    "scanner_points",
    "scanner_problems",
]

SCANNER_MODELS = ("scanner-opcua", "scanner-sectors")
SECTOR_STATS = ("mean", "min", "max")


class AxialCalibration(Strict):
    """Scanner position ``s`` -> kiln metres from the inlet: ``offset_m + direction * scale * s``."""

    offset_m: Finite = 0.0
    scale: PositiveFloat = 1.0  # kiln metres per scanner unit
    direction: Literal[1, -1] = 1

    def apply(self, s: Any) -> Any:
        return self.offset_m + self.direction * self.scale * s


Band = tuple[Finite, Finite]


def _bands_ordered(bands: list[Band], what: str) -> None:
    for lo, hi in bands:
        if not hi > lo:
            raise ValueError(f"{what}: band [{lo}, {hi}] must have end > start")


class ScannerChecks(Strict):
    """How a revolution's points and the revolution itself become quality (module docstring)."""

    blocked_m: list[Band] = []  # kiln metres hidden by design (tyres, girth gear)
    valid_range_c: Band = (-50.0, 1000.0)  # a reading outside is no reading (scanners use sentinels)
    hot_spot_c: PositiveFloat | None = 400.0
    max_dropout: Annotated[float, Field(gt=0, le=1)] = 0.2
    stuck_revolutions: Annotated[int, Field(ge=2)] = 2
    max_lap_s: PositiveFloat = 120.0

    @model_validator(mode="after")
    def _bands(self) -> ScannerChecks:
        _bands_ordered(self.blocked_m, "blocked_m")
        _bands_ordered([self.valid_range_c], "valid_range_c")
        return self


class ScannerNodes(Strict):
    """The scanner server's NodeIds. A full NodeId string (``ns=2;s=...``, ``ns=3;i=1042``) is
    used as it is; any other string is a string identifier in ``namespace_uri`` (its index is
    looked up at connect). Positions come from ``positions`` (Double[n], one per temperature) or
    are spread evenly from ``start`` to ``end`` (Double nodes, scanner units) over the
    temperatures' count. ``valid`` (Boolean[n]) and ``end_time`` (DateTime of the revolution's
    end) are optional (``""``: the scanner has none)."""

    namespace_uri: str | None = "urn:kilnd:sim:shell-scanner"
    counter: str = "ShellScanner/Revolution/Counter"
    # "" for an optional node means "none" (TOML has no null); giving start and end without
    # positions leaves the default positions out
    temperatures: str = "ShellScanner/Profile/Mean"
    positions: str | None = "ShellScanner/Profile/Positions"
    start: str | None = None
    end: str | None = None
    valid: str | None = "ShellScanner/Profile/Valid"
    end_time: str | None = "ShellScanner/Revolution/EndTime"

    @model_validator(mode="before")
    @classmethod
    def _none(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = {
            k: (None if k in ("positions", "start", "end", "valid", "end_time") and v == "" else v)
            for k, v in data.items()
        }
        if ("start" in data or "end" in data) and "positions" not in data:
            data["positions"] = None
        return data

    @model_validator(mode="after")
    def _layout(self) -> ScannerNodes:
        span = (self.start is not None, self.end is not None)
        if self.positions is not None and any(span):
            raise ValueError("give 'positions' (an array) or 'start' and 'end', not both")
        if self.positions is None and not all(span):
            raise ValueError("give 'positions' (an array node) or both 'start' and 'end'")
        return self


def _profile_signal(signal: str) -> str:
    check_key(signal, "signal")
    return signal


_SECURITY_FILES = ("certificate", "private_key", "server_certificate")
SECURITY_PATHS = (*_SECURITY_FILES, "password_file")  # resolved against the config file's folder


class ScannerOpcua(Strict):
    """A line scanner's OPC UA server; the driver is a client. ``security_policy`` other than
    ``none`` connects with that policy and SignAndEncrypt, as the client ``certificate`` (its
    ``private_key`` beside it); ``server_certificate`` pins the server's (without it the client
    takes the one the server's endpoint offers). ``username`` logs in with the password read
    from ``password_file`` (never the config: the config is shown, copied and versioned)."""

    model: Literal["scanner-opcua"]
    description: str = ""
    transport: Literal["opcua"] | None = None
    endpoint: str | None = None  # opc.tcp://host:port[/path]
    # "none" by default: a scanner's server ships without security and every existing config
    # keeps working; check-config's line says "unsigned, unencrypted" for it.
    security_policy: Literal["none", PolicyName] = "none"
    certificate: Path | None = None  # the client's application certificate, PEM or DER
    private_key: Path | None = None  # its key, PEM or DER, unencrypted
    server_certificate: Path | None = None
    username: Annotated[str, Field(min_length=1)] | None = None
    password_file: Path | None = None  # its first line is the password
    timeout_s: Annotated[float, Field(gt=0, le=10)] = 1.0  # per request; connect within 2x
    backoff_s: PositiveFloat = 0.5
    backoff_max_s: PositiveFloat = 30.0
    publishing_interval_ms: Annotated[int, Field(ge=10, le=10_000)] = 100  # of the counter's subscription
    signal: str = SHELL_PROFILE
    unit: str = "degC"
    capacity: Annotated[int, Field(ge=1, le=100_000)] = 1024  # points a revolution may have
    nodes: ScannerNodes = ScannerNodes()
    calibration: AxialCalibration = AxialCalibration()
    checks: ScannerChecks = ScannerChecks()

    @model_validator(mode="before")
    @classmethod
    def _no_password(cls, data: Any) -> Any:
        if isinstance(data, dict) and "password" in data:
            raise ValueError("'password' is never in the config: put it in a file (mode 0600) named by 'password_file'")
        return data

    @model_validator(mode="after")
    def _endpoint(self) -> ScannerOpcua:
        _profile_signal(self.signal)
        if self.transport == "opcua" and not (self.endpoint and self.endpoint.startswith("opc.tcp://")):
            raise ValueError("transport 'opcua' needs 'endpoint' = \"opc.tcp://host:port[/path]\"")
        files = [f for f in _SECURITY_FILES if getattr(self, f) is not None]
        if self.security_policy == "none" and files:
            raise ValueError(
                f"'{files[0]}' is for a secured connection: set security_policy ({', '.join(DEFAULT_POLICIES)}) "
                "or leave it out"
            )
        missing = [f for f in ("certificate", "private_key") if getattr(self, f) is None]
        if self.security_policy != "none" and missing:
            raise ValueError(
                f"security_policy '{self.security_policy}' needs {' and '.join(repr(m) for m in missing)}: "
                "the client's application certificate and its private key (PEM or DER files)"
            )
        if (self.username is None) != (self.password_file is None):
            given, other = (
                ("username", "password_file") if self.password_file is None else ("password_file", "username")
            )
            raise ValueError(f"'{given}' needs '{other}' (a user logs in with the password read from password_file)")
        return self

    def security_line(self) -> str:
        """How the driver connects, for check-config and the status."""
        if self.security_policy == "none":
            how = "security none (unsigned, unencrypted)"
        else:
            pin = "pinned server certificate" if self.server_certificate else "the server's certificate as offered"
            how = f"security {self.security_policy} SignAndEncrypt, {pin}"
        return how + (f", user {self.username}" if self.username else ", anonymous")


class Sector(Strict):
    """One sector of the scanner's 4-20 mA outputs: its axial range in kiln metres and the loops
    that carry its mean (required), min and max, on analog inputs of other devices."""

    start_m: Finite
    end_m: Finite
    mean: CurrentLoopInput
    min: CurrentLoopInput | None = None
    max: CurrentLoopInput | None = None

    @model_validator(mode="after")
    def _range(self) -> Sector:
        if not self.end_m > self.start_m:
            raise ValueError(f"end_m ({self.end_m}) must be greater than start_m ({self.start_m})")
        return self

    @property
    def centre_m(self) -> float:
        return 0.5 * (self.start_m + self.end_m)


class SectorChecks(Strict):
    """A new 'revolution' is a change of any sector mean by more than ``change_c`` (the outputs
    hold between revolutions; the loops' noise is well below it); none for ``max_lap_s``: the
    profile BAD (stuck or stopped). A sector whose max (or mean) is at or above ``hot_spot_c``:
    UNCERTAIN. More than ``max_dropout`` of the sectors BAD (NE 43 failure currents): the profile
    UNCERTAIN; all: BAD. There is no counter, so missed revolutions cannot be seen."""

    change_c: PositiveFloat = 0.2
    hot_spot_c: PositiveFloat | None = 400.0
    max_dropout: Annotated[float, Field(gt=0, le=1)] = 0.2
    max_lap_s: PositiveFloat = 120.0


class ScannerSectors(Strict):
    """A scanner's sector outputs (min/max/mean per sector, 4-20 mA) on the analog inputs of other
    devices (an NI 9203, a T7 AIN with a shunt), presented as a coarse profile at the sector
    centres. The loops are points of their own (``shell/sector/{k}/mean``, ...), read and scaled
    (NE 43) by their devices' drivers."""

    model: Literal["scanner-sectors"]
    description: str = ""
    transport: Literal["analog-inputs"] | None = "analog-inputs"
    timeout_s: Annotated[float, Field(gt=0, le=10)] = 0.1
    backoff_s: PositiveFloat = 0.5
    backoff_max_s: PositiveFloat = 30.0
    signal: str = SHELL_PROFILE
    unit: str = "degC"
    sectors: Annotated[list[Sector], Field(min_length=1, max_length=256)]
    checks: SectorChecks = SectorChecks()

    @model_validator(mode="after")
    def _ordered(self) -> ScannerSectors:
        _profile_signal(self.signal)
        for k, (a, b) in enumerate(zip(self.sectors, self.sectors[1:]), start=1):
            if b.start_m < a.end_m:
                raise ValueError(
                    f"sectors[{k}] starts at {b.start_m} m, before sectors[{k - 1}] ends ({a.end_m} m): "
                    "sectors must be in axial order and must not overlap"
                )
        return self


AnyDevice = Annotated[Device | ScannerOpcua | ScannerSectors, Field(discriminator="model")]
DEVICE_MODELS = (*Device.model_fields["model"].annotation.__args__, *SCANNER_MODELS)  # type: ignore[union-attr]


def _loop_params(ref: CurrentLoopInput) -> dict[str, Any]:
    return {"low": ref.span.low, "high": ref.span.high, "shunt_ohm": ref.shunt_ohm}


def sector_refs(dev: ScannerSectors):
    """(sector number from 1, stat, loop) of every configured sector output."""
    for k, sec in enumerate(dev.sectors, start=1):
        for stat in SECTOR_STATS:
            ref = getattr(sec, stat)
            if ref is not None:
                yield k, stat, ref


def scanner_points(devices: dict[str, Any]) -> list[Point]:
    """The points every scanner in ``devices`` gives a task: its profile (kind
    ``shell_profile``) and, for a sector scanner, the sector loops it is made from (read by
    their own devices, so listed before it)."""
    pts: list[Point] = []
    for name, dev in devices.items():
        if isinstance(dev, ScannerOpcua):
            pts.append(Point(dev.signal, "shell_profile", name, "profile", dev.unit, {"capacity": dev.capacity}))
        elif isinstance(dev, ScannerSectors):
            for k, stat, ref in sector_refs(dev):
                pts.append(
                    Point(
                        sector_key(k, stat), "current_4_20", ref.device, ref.channel, ref.span.unit, _loop_params(ref)
                    )
                )
            pts.append(Point(dev.signal, "shell_profile", name, "sectors", dev.unit, {"capacity": len(dev.sectors)}))
    return pts


def scanner_inputs(devices: dict[str, Any]):
    """(field path, channel reference) of every analog input a sector scanner uses."""
    for name, dev in devices.items():
        if isinstance(dev, ScannerSectors):
            for k, stat, ref in sector_refs(dev):
                yield f"devices.{name}.sectors[{k - 1}].{stat}", ref


def describe(name: str, dev: ScannerOpcua | ScannerSectors) -> str:
    """One line for ``kilnd check-config``."""
    limit = dev.checks.hot_spot_c
    hot = f"hot spots from {limit:g} {dev.unit}" if limit is not None else "no hot-spot limit"
    if isinstance(dev, ScannerOpcua):
        c, k = dev.checks, dev.calibration
        sign = "+" if k.direction > 0 else "-"
        return (
            f"scanner {name}: OPC UA at {dev.endpoint or '(no endpoint)'} ({dev.security_line()}), "
            f"profile {dev.signal} of up to "
            f"{dev.capacity} points, kiln z = {k.offset_m:g} {sign} {k.scale:g} x s m, "
            f"{len(c.blocked_m)} blocked band(s), {hot}, BAD after {c.max_lap_s:g} s without a revolution"
        )
    devices = sorted({ref.device for _, _, ref in sector_refs(dev)})
    return (
        f"scanner {name}: {len(dev.sectors)} sector outputs over {dev.sectors[0].start_m:g}-"
        f"{dev.sectors[-1].end_m:g} m on {', '.join(devices)}, profile {dev.signal}, {hot}"
    )


def _missing_files(name: str, dev: ScannerOpcua) -> list[str]:
    """The security files the driver will read, on the 'hardware' backend (the 'sim' backend
    reads none)."""
    out = []
    for key in SECURITY_PATHS:
        path = getattr(dev, key)
        if path is not None and not path.is_file():
            what = "no such file" if not path.exists() else "not a file"
            out.append(f"devices.{name}.{key}: {path}: {what}")
    return out


def scanner_problems(cfg: Any) -> list[str]:
    """Checks across tables: a sector loop must be on an analog-input device; one profile signal
    per scanner; a scanner on the 'hardware' backend needs its transport."""
    out: list[str] = []
    analog = {n for n, d in cfg.devices.items() if isinstance(d, Device) and d.model in ("ni-9203", "labjack-t7")}
    signals: dict[str, str] = {}
    for name, dev in cfg.devices.items():
        if not isinstance(dev, (ScannerOpcua, ScannerSectors)):
            continue
        if dev.signal in signals:
            out.append(f"devices.{name}.signal: '{dev.signal}' is already the profile of devices.{signals[dev.signal]}")
        signals.setdefault(dev.signal, name)
        if cfg.backend.kind == "hardware" and dev.transport is None:
            out.append(f"devices.{name}.transport: the 'hardware' backend needs one ('opcua' for a scanner-opcua)")
        if cfg.backend.kind == "hardware" and isinstance(dev, ScannerOpcua):
            out += _missing_files(name, dev)
        if isinstance(dev, ScannerSectors):
            for where, ref in scanner_inputs({name: dev}):
                if ref.device in cfg.devices and ref.device not in analog:
                    out.append(
                        f"{where}.device: '{ref.device}' is a {cfg.devices[ref.device].model}; sector loops are "
                        "read on an ni-9203 or a labjack-t7"
                    )
    return out
