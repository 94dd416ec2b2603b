"""`kilnd sim-hardware [CONFIG]`: the simulated kiln behind real protocol servers, for
hardware-in-the-loop bench tests of the unmodified daemon.

For every device of the config that has a transport it starts the matching emulator on one
shared plant advanced to the wall clock: a Modbus TCP LabJack T7 (transport modbus-tcp, on the
configured host:port), an NI-DAQmx gRPC device server (nidaqmx, on grpc_address), a serial
mass-flow controller on a pseudo-terminal linked at the configured serial_port. It prints one
line per device and then `ready`, and takes control lines on standard input:

    stop DEVICE | start DEVICE | fault DEVICE ok|silent|garbage|truncated|error
    latency DEVICE SECONDS | status | quit
    fault SCANNER ok|silent|stuck|skip|dust | lap SCANNER SECONDS   (a shell scanner, OPC UA)
    sensor DEVICE CHANNEL MODE [VALUE] | sensor SIGNAL MODE [VALUE] | sensor list | sensor clear-all
    watchdog DEVICE     (a T7's watchdog: on/off, timeout, mode, how often it ran out)

`sensor` sets a fault on one simulated sensor (sim_hardware.sensor_faults), seen through every
protocol: MODE is open, current MA (loops), value X, offset X (X in the input's units: degC, mA,
V, counts), freeze or clear; e.g. `sensor t7 AIN50 open`, `sensor ni ai0 current 2.0`,
`sensor thermal/slice/3/t2 freeze`, `sensor t7 AIN50 clear`. The config's [[sim.faults]] are
scheduled at start, in seconds since the bench started.

The plant is the config's kiln: the lab kiln, or for a config with [sections] the production
kiln (sim_hardware/production.py), whose NI cDAQ channels (flows, inlet and outlet temperatures,
the drive's current, encoder and command) the DAQmx emulators serve. A shell scanner (model
scanner-opcua, transport opcua) is served as an OPC UA server at its configured endpoint; its
sector outputs (scanner-sectors) are loop currents on the analog inputs the config names. Both
show one revolution source (sim_hardware.scanner_wiring): the production kiln's own scanner,
whose revolutions follow the kiln's rotation, or for the lab kiln a stand-in whose period `lap`
sets (30 s at start); `fault SCANNER stuck|skip|dust|silent` sets its faults.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from kilnd.config import ConfigError, KilndConfig, load_config
from kilnd.config.examples import example_path
from sim_hardware.emulators.faults import Faults
from sim_hardware.sensor_faults import SensorFaultError
from sim_hardware.wiring import WallClockKiln

DEFAULT_BENCH = example_path("bench")
MODES = ("ok", "silent", "garbage", "truncated", "error")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago, for a server another process will
    bind. It is drawn below the kernel's ephemeral range: the source port of any process's
    outgoing connection comes from that range, so a port from it (bind to port 0) can be taken
    by a client (a zenoh session connecting) before the server binds it."""
    import random
    import socket

    try:
        low = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        low = 32768
    for _ in range(100):
        port = random.randrange(max(1024, low - 12000), low)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket() as s:  # a machine with no free port below the range: any free one
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def isolated_bench_config(
    directory: Path, prefix: str, zenoh_port: int, extra: str = "", base: Path = DEFAULT_BENCH
) -> Path:
    """A copy of a bench config (config/bench.toml unless `base`) that shares nothing with another
    run on this machine: its own key prefix, Zenoh port, device ports and pty links (for tests
    and benchmarks). `extra` is appended (TOML tables other than [zenoh] and [devices.*])."""
    devices = []
    for name, dev in load_config(base).devices.items():
        if dev.transport == "modbus-tcp":
            devices.append(f"[devices.{name}]\nport = {free_port()}")
        elif dev.transport == "nidaqmx" and dev.grpc_address:
            devices.append(f'[devices.{name}]\ngrpc_address = "127.0.0.1:{free_port()}"')
        elif dev.transport == "serial":
            devices.append(f'[devices.{name}]\nserial_port = "{Path(directory) / name.replace("_", "-")}"')
        elif dev.transport == "opcua":
            devices.append(f'[devices.{name}]\nendpoint = "opc.tcp://127.0.0.1:{free_port()}"')
    path = Path(directory) / Path(base).name
    path.write_text(f'''extends = "{Path(base).resolve()}"
[zenoh]
prefix = "{prefix}"
listen = ["tcp/127.0.0.1:{zenoh_port}"]
{chr(10).join(devices)}
{extra}''')
    return path


def _host_port(address: str) -> tuple[str, int]:
    host, _, port = address.rpartition(":")
    return host or "127.0.0.1", int(port)


def _scanner_security(name: str, dev):
    """The scanner server a secured scanner-opcua device expects: its policy, a certificate the
    device pins (the key beside it, same name with the suffix .key) or else a throwaway one made
    now, trusting the device's own certificate only, and the device's user with the password
    of its password_file."""
    if dev.security_policy == "none":
        return None
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    from sim_hardware.emulators.opcua_certs import application_certificate
    from sim_hardware.emulators.scanner_opcua import EmulatorSecurity

    if dev.server_certificate is not None:
        key_path = dev.server_certificate.with_suffix(".key")
        if not key_path.is_file():
            raise ValueError(
                f"devices.{name}.server_certificate: the bench serves it and needs its key, {key_path}: no such file"
            )
        cert: Path | bytes = dev.server_certificate
        key: Path | bytes = key_path
    else:
        made, key = application_certificate(f"kilnd bench scanner {name}", f"urn:kilnd:sim:scanner:{name}")
        cert = made.public_bytes(serialization.Encoding.DER)
    own = dev.certificate.read_bytes()
    client = x509.load_pem_x509_certificate(own) if own.lstrip().startswith(b"-----BEGIN") else None
    trusted = client.public_bytes(serialization.Encoding.DER) if client is not None else own
    users = {}
    if dev.username is not None:
        lines = dev.password_file.read_text().splitlines()
        users[dev.username] = lines[0] if lines else ""
    return EmulatorSecurity(dev.security_policy, cert, key, trusted=(trusted,), users=users)


class Bench:
    def __init__(self, cfg: KilndConfig) -> None:
        if cfg.sim is None:
            raise ValueError("the bench needs the config's [sim] table to build the simulated kiln")
        self.cfg = cfg
        self.kiln = WallClockKiln.from_config(cfg)  # the lab kiln, or the production kiln ([sections])
        self.sensors = self.kiln.faults
        from sim_hardware.scanner_wiring import scanner_source, wire_sectors

        self.scanner = scanner_source(cfg, self.kiln)  # one shell scanner's revolutions, for every view of it
        if self.scanner is not None:
            wire_sectors(self.kiln.wiring, self.scanner)
        self.faults: dict[str, Faults] = {}
        self.emulators: dict[str, object] = {}
        for name, dev in cfg.devices.items():
            emu = self._emulator(name, dev)
            if emu is not None:
                self.emulators[name] = emu
        self.sensors.schedule_config(cfg.sim.faults)  # SensorFaultError is a ValueError

    def _emulator(self, name: str, dev):
        faults = self.faults.setdefault(name, Faults())
        if dev.transport == "modbus-tcp":
            from sim_hardware.emulators.t7_modbus import T7ModbusEmulator

            return T7ModbusEmulator(self.kiln, name, host=dev.host, port=dev.port, faults=faults)
        if dev.transport == "nidaqmx":
            from sim_hardware.emulators.daqmx_grpc import DaqmxGrpcEmulator

            if dev.grpc_address is None:
                raise ValueError(f"devices.{name}: the bench serves NI-DAQmx over gRPC; set grpc_address")
            host, port = _host_port(dev.grpc_address)
            return DaqmxGrpcEmulator(self.kiln, name, module=dev.module, host=host, port=port, faults=faults)
        if dev.transport == "serial":
            from sim_hardware.emulators.mfc_serial import MfcSerialEmulator

            b = self.cfg.burner
            which = "fuel" if b.fuel.device == name else "air" if b.air.device == name else None
            if which is None:
                raise ValueError(f"devices.{name}: a serial MFC must carry burner.fuel or burner.air")
            self.sensors.exclude(
                name,
                f"the serial MFC emulator answers from the plant's flow itself; `fault {name} ...` gives device faults",
            )
            Path(dev.serial_port).parent.mkdir(parents=True, exist_ok=True)
            # The pty's /dev/pts/N changes on every start; the daemon opens the stable link.
            return MfcSerialEmulator(self.kiln, which, unit_id=dev.unit_id, faults=faults, link=dev.serial_port)
        if dev.transport == "opcua":
            from urllib.parse import urlsplit

            from sim_hardware.emulators.scanner_opcua import ScannerOpcuaEmulator

            assert self.scanner is not None and dev.endpoint is not None
            url = urlsplit(dev.endpoint)
            c = dev.calibration
            return ScannerOpcuaEmulator(
                self.scanner,
                name,
                host=url.hostname or "127.0.0.1",
                port=url.port or 4840,
                path=url.path,
                faults=faults,
                calibration=(c.offset_m, c.scale, c.direction),
                security=_scanner_security(name, dev),
            )
        return None  # ljm (native library) and devices without a transport: nothing to serve

    def start(self, name: str | None = None) -> dict[str, str]:
        return {n: self.emulators[n].start() for n in ([name] if name else list(self.emulators))}

    def stop(self, name: str | None = None) -> None:
        for n in [name] if name else list(self.emulators):
            self.emulators[n].stop()

    def control(self, line: str) -> str:
        """Apply one control line; return the reply to print."""
        words = line.split()
        if not words:
            return ""
        cmd, args = words[0], words[1:]
        if cmd == "sensor":
            return self._sensor(args, line)
        if cmd == "watchdog" and len(args) == 1:
            wd = getattr(self.emulators.get(args[0]), "watchdog", None)
            if wd is None:
                return f"error: {args[0]} is not an emulated T7"
            return f"ok {args[0]} watchdog {wd.describe()}"
        if cmd == "status":
            return " ".join(
                f"{n}={'up' if e.running else 'down'}/{self.faults[n].mode}/{self.faults[n].latency_s:g}s"
                for n, e in self.emulators.items()
            )
        if cmd in ("stop", "start", "fault", "latency", "lap") and (not args or args[0] not in self.emulators):
            return f"error: unknown device {args[0] if args else '(none)'}; have {', '.join(self.emulators)}"
        if cmd == "stop" and len(args) == 1:
            self.stop(args[0])
            return f"ok {args[0]} stopped"
        if cmd == "start" and len(args) == 1:
            ep = self.start(args[0])[args[0]]
            return f"ok {args[0]} {ep}"
        if cmd == "lap" and self.cfg.sections is not None:
            return "error: the production kiln's scanner turns with the kiln: set the drive's speed reference"
        if cmd == "lap" and len(args) == 2 and hasattr(self.scanner, "set_lap"):
            try:
                seconds = float(args[1])
            except ValueError:
                seconds = -1.0
            if 0.05 <= seconds <= 600.0:
                self.scanner.set_lap(seconds)  # type: ignore[union-attr]
                return f"ok {args[0]} lap {seconds:g}"
        if cmd == "fault" and len(args) == 2 and args[1] in getattr(self.emulators[args[0]], "modes", MODES):
            self.faults[args[0]].mode = args[1]
            return f"ok {args[0]} fault {args[1]}"
        if cmd == "latency" and len(args) == 2:
            try:
                seconds = float(args[1])
            except ValueError:
                seconds = -1.0
            if 0.0 <= seconds <= 10.0:
                self.faults[args[0]].latency_s = seconds
                return f"ok {args[0]} latency {seconds:g}"
        return f"error: cannot parse '{line.strip()}' (see kilnd sim-hardware --help)"

    def _sensor(self, args: list[str], line: str) -> str:
        """sensor DEVICE CHANNEL MODE [VALUE] | sensor SIGNAL MODE [VALUE] | list | clear-all"""
        if args == ["list"]:
            return f"ok {self.sensors.describe()}"
        if args == ["clear-all"]:
            self.sensors.clear_all()
            return "ok no sensor faults"
        try:
            if args and "/" in args[0]:
                (device, channel), rest = self.sensors.resolve(args[0]), args[1:]
            elif len(args) >= 3:
                (device, channel), rest = (args[0], args[1]), args[2:]
            else:
                raise SensorFaultError(
                    "expected: sensor DEVICE CHANNEL MODE [VALUE], "
                    "sensor SIGNAL MODE [VALUE], sensor list or sensor clear-all"
                )
            if not 1 <= len(rest) <= 2:
                raise SensorFaultError(f"cannot parse '{line.strip()}': MODE [VALUE] after the channel")
            value = None
            if len(rest) == 2:
                try:
                    value = float(rest[1])
                except ValueError:
                    raise SensorFaultError(f"'{rest[1]}' is not a number") from None
            fault = self.sensors.set(device, channel, rest[0], value)
        except SensorFaultError as exc:
            return f"error: {exc}"
        signal = self.sensors.channel(device, channel).signal
        return f"ok sensor {device} {channel} ({signal}) {fault.describe() if fault else 'clear'}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="kilnd sim-hardware", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("config", nargs="?", default=str(DEFAULT_BENCH))
    ap.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config)
        bench = Bench(cfg)
        endpoints = bench.start()
    except ConfigError as exc:
        print(exc.report(), file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"kilnd sim-hardware: {exc}", file=sys.stderr)
        return 2
    for name, ep in endpoints.items():
        print(f"{name} {cfg.devices[name].transport} {ep}", flush=True)
    print("ready", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: done.set())
    signal.signal(signal.SIGINT, lambda *a: done.set())

    def read_control() -> None:
        for line in sys.stdin:
            if line.strip() == "quit":
                done.set()
                return
            reply = bench.control(line)
            if reply:
                print(reply, flush=True)

    threading.Thread(target=read_control, name="control", daemon=True).start()
    done.wait(args.duration)
    bench.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
