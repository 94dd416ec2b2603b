"""The T7's own watchdog: its registers (pinned to LabJack's Modbus map), the emulator's timer
and DAC action over a real Modbus TCP socket, and what T7Driver.open() writes, in what order."""

from __future__ import annotations

import math
import struct
import time

import pytest
from conftest import wait_until

from drivers.labjack import registers as rm
from drivers.labjack.t7 import ModbusTransport, T7Driver
from drivers.labjack.watchdog import STRICT_KEY, T7Watchdog
from drivers.modbus import framing
from drivers.modbus.client import ModbusClient
from drivers.modbus.framing import ModbusExceptionResponse
from kilnd.config import ConfigError, load_config, parse_config
from kilnd.config.base import Device
from sim_hardware.emulators.t7_modbus import T7ModbusEmulator
from sim_hardware.emulators.t7_watchdog import T7Watchdog as EmulatedWatchdog
from sim_hardware.wiring import WallClockKiln

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty

# name, address, type: LabJack's ljm_constants (LabJackMModbusMap.h: type 1 = UINT32, 3 = FLOAT32)
DOCUMENTED = [
    ("WATCHDOG_ENABLE_DEFAULT", 61600, "UINT32"),
    ("WATCHDOG_ADVANCED_DEFAULT", 61602, "UINT32"),
    ("WATCHDOG_TIMEOUT_S_DEFAULT", 61604, "UINT32"),
    ("WATCHDOG_STARTUP_DELAY_S_DEFAULT", 61606, "UINT32"),
    ("WATCHDOG_STRICT_ENABLE_DEFAULT", 61610, "UINT32"),
    ("WATCHDOG_STRICT_KEY_DEFAULT", 61612, "UINT32"),
    ("WATCHDOG_STRICT_CLEAR", 61614, "UINT32"),
    ("WATCHDOG_RESET_ENABLE_DEFAULT", 61620, "UINT32"),
    ("WATCHDOG_DIO_ENABLE_DEFAULT", 61630, "UINT32"),
    ("WATCHDOG_DIO_STATE_DEFAULT", 61632, "UINT32"),
    ("WATCHDOG_DIO_DIRECTION_DEFAULT", 61634, "UINT32"),
    ("WATCHDOG_DIO_INHIBIT_DEFAULT", 61636, "UINT32"),
    ("WATCHDOG_DAC0_ENABLE_DEFAULT", 61640, "UINT32"),
    ("WATCHDOG_DAC0_DEFAULT", 61642, "FLOAT32"),
    ("WATCHDOG_DAC1_ENABLE_DEFAULT", 61650, "UINT32"),
    ("WATCHDOG_DAC1_DEFAULT", 61652, "FLOAT32"),
]
ENABLE = 61600


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture
def kiln(cfg):
    return WallClockKiln.from_config(cfg, seed=3)


@pytest.fixture
def emulator(kiln):
    emu = T7ModbusEmulator(kiln, "t7")
    emu.start()
    yield emu
    emu.stop()


def client_for(emu: T7ModbusEmulator) -> ModbusClient:
    host, port = emu.endpoint.rsplit(":", 1)
    c = ModbusClient(host, int(port), 1.0)
    c.connect()
    return c


def settings_for(emu: T7ModbusEmulator, **kw) -> Device:
    host, port = emu.endpoint.rsplit(":", 1)
    return Device(model="labjack-t7", transport="modbus-tcp", host=host, port=int(port), timeout_s=1.0, **kw)


def write(c: ModbusClient, name: str, value: float) -> None:
    reg = rm.lookup(name)
    c.write_multiple(reg.address, framing.encode_value(reg.dtype, value))


def read(c: ModbusClient, name: str) -> float:
    reg = rm.lookup(name)
    return framing.decode_value(reg.dtype, c.read_holding(reg.address, reg.width))


def u32(regs: tuple[int, ...], i: int = 0) -> int:
    return (regs[i] << 16) | regs[i + 1]


def f32(regs: tuple[int, ...], i: int = 0) -> float:
    return struct.unpack(">f", struct.pack(">HH", regs[i], regs[i + 1]))[0]


def watchdog_writes(emu: T7ModbusEmulator) -> list[tuple[int, tuple[int, ...]]]:
    return [(a, v) for a, v in emu.writes if 61600 <= a < 61660]


# ------------------------------------------------------------------ registers and encoding
@pytest.mark.parametrize("name,address,dtype", DOCUMENTED)
def test_watchdog_registers_are_at_labjacks_addresses(name, address, dtype):
    reg = rm.lookup(name)
    assert (reg.address, reg.dtype, reg.writable) == (address, dtype, True)
    assert rm.register_at(address) == reg
    # Unmapped words between them (61608, 61616..19, 61644..49) are not registers: a batched
    # read or write must never run across them.
    assert not rm.gap_readable(61608) and rm.covering(61616) is None and rm.covering(61644) is None


def test_kilnd_settings_encode_as_big_endian_words_in_contiguous_writes():
    wd = T7Watchdog("t7", timeout_s=2, strict=True, dacs={0: 2.5})
    names = list(wd.settings)
    assert wd.settings == {
        "WATCHDOG_ADVANCED_DEFAULT": 0,
        "WATCHDOG_TIMEOUT_S_DEFAULT": 2,
        "WATCHDOG_STARTUP_DELAY_S_DEFAULT": 2,
        "WATCHDOG_STRICT_ENABLE_DEFAULT": 1,
        "WATCHDOG_STRICT_KEY_DEFAULT": STRICT_KEY,
        "WATCHDOG_RESET_ENABLE_DEFAULT": 0,
        "WATCHDOG_DAC0_ENABLE_DEFAULT": 1,
        "WATCHDOG_DAC0_DEFAULT": 2.5,
    }
    spans = rm.plan_writes([rm.lookup(n) for n in names])
    assert [(s.address, s.count) for s in spans] == [(61602, 6), (61610, 4), (61620, 2), (61640, 4)]
    # The FC16 payloads the transport sends (no connection needed to prepare a batch).
    batch = ModbusTransport("127.0.0.1", 1, 0.1).prepare_write(names)
    payload = {
        addr: st.pack(
            *[round(v) if is_int else v for v, is_int in zip([list(wd.settings.values())[i] for i in idx], integer)]
        )
        for addr, st, idx, integer in batch.spans
    }
    assert payload[61602] == bytes.fromhex("000000000000000200000002")
    assert payload[61610] == bytes.fromhex("00000001") + STRICT_KEY.to_bytes(4, "big")
    assert payload[61640] == bytes.fromhex("0000000140200000")  # 1, then 2.5 as float32
    assert framing.encode_value("FLOAT32", 2.5) == bytes.fromhex("40200000")


def test_steps_disable_first_enable_last_and_write_nothing_when_already_set():
    wd = T7Watchdog("t7", timeout_s=2, strict=True, dacs={0: 2.5})
    same = {"WATCHDOG_ENABLE_DEFAULT": 1, **wd.settings, "WATCHDOG_DAC0_DEFAULT": 2.5000000001}
    assert wd.steps(same) == []  # a reconnect: flash untouched
    for changed in (
        {"WATCHDOG_TIMEOUT_S_DEFAULT": 5},
        {"WATCHDOG_DAC0_DEFAULT": 0.0},
        {"WATCHDOG_ENABLE_DEFAULT": 0},
        {"WATCHDOG_RESET_ENABLE_DEFAULT": 1},
    ):
        steps = wd.steps({**same, **changed})
        assert steps == [{"WATCHDOG_ENABLE_DEFAULT": 0}, wd.settings, {"WATCHDOG_ENABLE_DEFAULT": 1}]
    off = T7Watchdog("t7", timeout_s=0, strict=True, dacs={0: 2.5})
    assert off.settings == {} and not off.strict
    assert off.steps({"WATCHDOG_ENABLE_DEFAULT": 1}) == [{"WATCHDOG_ENABLE_DEFAULT": 0}]
    assert off.steps({"WATCHDOG_ENABLE_DEFAULT": 0}) == []


def test_config_fields():
    assert Device(model="labjack-t7").watchdog_s == 2  # on by default for a T7
    assert Device(model="labjack-t7", watchdog_timeout_s=0).watchdog_s == 0
    assert Device(model="labjack-t7", watchdog_timeout_s=None).watchdog_s == 0
    base = {"model": "labjack-t7"}
    for bad, msg in (
        ({"watchdog_timeout_s": 2.5}, "integer"),
        ({"watchdog_timeout_s": -1}, "greater"),
        ({"model": "ni-9203", "watchdog_timeout_s": 5}, "LabJack T7 setting"),
    ):
        with pytest.raises(ValueError, match=msg):
            Device(**{**base, **bad})
    import tomllib

    from kilnd.config import DEFAULT_CONFIG

    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["devices"]["ni"]["watchdog_strict"] = False
    with pytest.raises(ConfigError, match=r"devices\.ni.*LabJack T7 setting"):
        parse_config(data)


def test_emulated_watchdog_state_machine():
    wd = EmulatedWatchdog()
    wd.flash.update(
        {
            "WATCHDOG_TIMEOUT_S_DEFAULT": 2,
            "WATCHDOG_STRICT_ENABLE_DEFAULT": 1,
            "WATCHDOG_STRICT_KEY_DEFAULT": 77,
            "WATCHDOG_DAC0_ENABLE_DEFAULT": 1,
            "WATCHDOG_DAC0_DEFAULT": 2.5,
        }
    )
    values = {**wd.flash, "WATCHDOG_ENABLE_DEFAULT": 1, "WATCHDOG_STRICT_CLEAR": 0}
    wd.written(10.0, ENABLE, 2, values.__getitem__)
    assert wd.enabled and wd.deadline == 12.0
    wd.received(11.0)  # strict: a frame does not clear it
    assert wd.expired(11.9) is None and wd.expired(12.0) == 12.0
    values["WATCHDOG_STRICT_CLEAR"] = 76  # the wrong key
    wd.written(11.5, 61614, 2, values.__getitem__)
    assert wd.deadline == 12.0
    values["WATCHDOG_STRICT_CLEAR"] = 77
    wd.written(11.5, 61614, 2, values.__getitem__)
    assert wd.deadline == 13.5
    assert wd.fire(13.5) == [(0, 2.5)] and wd.deadline == 15.5 and wd.expiries == 1  # it repeats
    # Settings are refused while it is on, unless the same write disables it first.
    timeout = list(framing.to_registers("UINT32", 5))
    assert not wd.allows(61604, timeout)
    assert wd.allows(ENABLE, [0, 0] + [0, 0] + timeout) and wd.allows(61614, [0, 77])
    assert not wd.allows(ENABLE, [0, 1] + [0, 0] + timeout)
    wd.boot(20.0)  # a reboot: on from flash, with the startup delay (0: the timeout)
    assert wd.enabled and wd.deadline == 22.0


# ----------------------------------------------------------- the emulator over Modbus TCP
def test_emulator_sets_the_dac_safe_when_the_host_stops_talking(emulator, kiln):
    c = client_for(emulator)
    drive = kiln.wiring.drive
    try:
        write(c, "WATCHDOG_ENABLE_DEFAULT", 0)
        write(c, "WATCHDOG_TIMEOUT_S_DEFAULT", 1)
        write(c, "WATCHDOG_DAC0_ENABLE_DEFAULT", 1)
        write(c, "WATCHDOG_DAC0_DEFAULT", 2.5)  # the drive command's zero_v: 0 A
        write(c, "WATCHDOG_ENABLE_DEFAULT", 1)
        with pytest.raises(ModbusExceptionResponse):  # settings are refused while it is on
            write(c, "WATCHDOG_TIMEOUT_S_DEFAULT", 5)
        assert read(c, "WATCHDOG_TIMEOUT_S_DEFAULT") == 1
        write(c, "DAC0", 4.0)  # +3 A
        assert drive.command == pytest.approx(3.0, rel=1e-4)
        # The amplifier drives current (3 A asked, its 2.48 A limit given; the polling reads keep a
        # normal-mode watchdog fed).
        assert wait_until(lambda: read(c, "DAC0") == 4.0 and drive.plant.i_a > 2.0, 10.0)
        # Stop talking: within a second (plus load) the T7 itself puts DAC0 at 2.5 V.
        assert wait_until(lambda: drive.command == 0.0, 15.0)
        assert emulator.watchdog.expiries >= 1
        assert wait_until(lambda: abs(drive.plant.i_a) < 0.2, 5.0)  # the amplifier holds 0 A: coasting
        assert read(c, "DAC0") == 2.5
        for _ in range(5):  # talking again does not restore the old output
            assert read(c, "DAC0") == 2.5
        assert drive.command == 0.0
        write(c, "DAC0", 3.5)  # until it is written
        assert drive.command == pytest.approx(2.0, rel=1e-4)
    finally:
        c.close()


def test_emulator_strict_mode_is_fed_by_the_key_only_and_runs_while_unplugged(emulator, kiln):
    c = client_for(emulator)
    drive = kiln.wiring.drive
    try:
        write(c, "WATCHDOG_TIMEOUT_S_DEFAULT", 1)
        write(c, "WATCHDOG_STRICT_ENABLE_DEFAULT", 1)
        write(c, "WATCHDOG_STRICT_KEY_DEFAULT", 4242)
        write(c, "WATCHDOG_DAC0_ENABLE_DEFAULT", 1)
        write(c, "WATCHDOG_DAC0_DEFAULT", 2.5)
        write(c, "WATCHDOG_ENABLE_DEFAULT", 1)
        write(c, "DAC0", 4.0)
        # Reading all the time does not feed a strict watchdog: it still runs out.
        assert wait_until(lambda: read(c, "AIN0") is not None and drive.command == 0.0, 15.0)
        # The key does feed it; re-arm the output and unplug the T7.
        write(c, "WATCHDOG_STRICT_CLEAR", 4242)
        write(c, "DAC0", 4.0)
        assert drive.command == pytest.approx(3.0, rel=1e-4)
    finally:
        c.close()
    emulator.stop()
    # No server, no ticker: the timer still runs out and the amplifier gets the zero command.
    assert wait_until(lambda: drive.command == 0.0, 15.0)
    emulator.start()  # a reboot: the settings were in flash
    c = client_for(emulator)
    try:
        assert read(c, "WATCHDOG_TIMEOUT_S_DEFAULT") == 1
        assert read(c, "WATCHDOG_ENABLE_DEFAULT") == 1
        assert read(c, "WATCHDOG_STRICT_KEY_DEFAULT") == 4242
    finally:
        c.close()


# -------------------------------------------------------------- the driver against it
def test_driver_open_writes_disable_settings_enable_in_order_and_only_when_needed(emulator, kiln, cfg):
    inputs, outputs = cfg.drive_points()  # encoder DIO0, armature current AIN0, command DAC0
    drv = T7Driver("t7", settings_for(emulator), inputs, outputs)
    drv.open()
    try:
        w = watchdog_writes(emulator)
        addresses = [a for a, _ in w]
        assert addresses == [61600, 61602, 61610, 61620, 61640, 61600, 61614]
        assert u32(w[0][1]) == 0  # disabled first
        assert [u32(w[1][1], i) for i in (0, 2, 4)] == [0, 2, 2]  # advanced, timeout, startup
        assert [u32(w[2][1], i) for i in (0, 2)] == [1, STRICT_KEY]
        assert u32(w[3][1]) == 0  # no reset on timeout
        assert u32(w[4][1]) == 1 and f32(w[4][1], 2) == outputs[0].params["zero_v"] == 2.5
        assert u32(w[5][1]) == 1  # enabled last
        assert u32(w[6][1]) == STRICT_KEY  # and cleared
        assert emulator.watchdog.enabled and drv.watchdog.batches_written == 3
    finally:
        drv.close()
    # A reconnect with the same settings writes none of them (flash), only the key.
    n = len(emulator.writes)
    drv.open()
    drv.close()
    assert [a for a, _ in list(emulator.writes)[n:] if 61600 <= a < 61660] == [61614]
    # A changed timeout: disabled, rewritten, enabled again.
    n = len(emulator.writes)
    drv = T7Driver("t7", settings_for(emulator, watchdog_timeout_s=3), inputs, outputs)
    drv.open()
    drv.close()
    later = [(a, v) for a, v in list(emulator.writes)[n:] if 61600 <= a < 61660]
    assert [a for a, _ in later] == [61600, 61602, 61610, 61620, 61640, 61600, 61614]
    assert u32(later[1][1], 2) == 3
    # Turned off in the config: switched off, settings left alone.
    n = len(emulator.writes)
    drv = T7Driver("t7", settings_for(emulator, watchdog_timeout_s=0), inputs, outputs)
    drv.open()
    drv.close()
    assert [(a, u32(v)) for a, v in list(emulator.writes)[n:] if 61600 <= a < 61660] == [(61600, 0)]
    assert not emulator.watchdog.enabled
    # An input-only driver (the thermal task's) never touches the watchdog.
    n = len(emulator.writes)
    thermal = [p for p in cfg.thermal_points() if p.device == "t7"]
    drv = T7Driver("t7", settings_for(emulator), thermal, [])
    drv.open()
    drv.close()
    assert drv.watchdog is None
    assert not [a for a, _ in list(emulator.writes)[n:] if 61600 <= a < 61660]


def test_a_stuck_drive_driver_trips_the_watchdog_though_the_thermal_driver_keeps_reading(emulator, kiln, cfg):
    inputs, outputs = cfg.drive_points()
    drive_drv = T7Driver("t7", settings_for(emulator), inputs, outputs)
    thermal = [p for p in cfg.thermal_points() if p.device == "t7"]
    thermal_drv = T7Driver("t7", settings_for(emulator), thermal, [])
    drive_drv.open()
    thermal_drv.open()
    drive = kiln.wiring.drive
    values, quality = [math.nan] * len(thermal), [0] * len(thermal)
    try:
        drive_drv.write([3.0])
        assert drive.command == pytest.approx(3.0, rel=1e-4)
        # The drive task stops writing; the thermal task's connection keeps talking to the T7.
        # Strict mode: its reads do not feed the watchdog, which runs out after 2 s.
        assert wait_until(lambda: thermal_drv.read(values, quality) is None and drive.command == 0.0, 20.0)
        assert emulator.watchdog.expiries >= 1
        drive_drv.write([1.0])  # the drive task is back: its next write takes over again
        assert drive.command == pytest.approx(1.0, rel=1e-4)
    finally:
        drive_drv.close()
        thermal_drv.close()


# ------------------------------------------------ end to end: `kilnd run` killed on the bench
def test_a_killed_daemon_leaves_the_drive_command_at_zero_current(tmp_path):
    """The daemon sets up the T7's watchdog at open; SIGKILL it (no safe-output write at exit)
    and the T7 emulator itself brings DAC0 to zero_v within the timeout."""
    import os
    import queue
    import signal
    import subprocess
    import sys
    import threading
    from pathlib import Path

    from sim_hardware.bench import free_port, isolated_bench_config

    root = Path(__file__).resolve().parents[1]
    cfg = isolated_bench_config(tmp_path, "kilntest/wd", free_port())
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    def spawn(*args: str, stdin: bool = False) -> tuple[subprocess.Popen, queue.Queue]:
        p = subprocess.Popen(
            [sys.executable, "-m", "kilnd.cli", *args],
            cwd=root,
            text=True,
            env=env,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        q: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [q.put(x.strip()) for x in p.stdout], daemon=True).start()
        return p, q

    def expect(q: queue.Queue, prefix: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = q.get(timeout=0.2)
            except queue.Empty:
                continue
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no line starting {prefix!r}")

    def watchdog(sim, q) -> str:
        sim.stdin.write("watchdog t7\n")
        sim.stdin.flush()
        return expect(q, "ok t7 watchdog")

    sim, sim_out = spawn("sim-hardware", str(cfg), stdin=True)
    daemon = None
    try:
        endpoint = expect(sim_out, "t7 modbus-tcp ").split()[2]
        expect(sim_out, "ready")
        assert watchdog(sim, sim_out) == "ok t7 watchdog off, 0 expiries"
        daemon, _ = spawn("run", str(cfg), "--duration", "120")
        host, port = endpoint.rsplit(":", 1)
        c = ModbusClient(host, int(port), 2.0)
        c.connect()
        try:
            # The drive runs: the command is a positive current (DAC0 above the 2.5 V of 0 A).
            assert wait_until(lambda: read(c, "DAC0") > 2.6, 60.0, poll=0.1)
            assert watchdog(sim, sim_out) == ("ok t7 watchdog on, timeout 2 s, strict, 0 expiries; DAC0 -> 2.5 V")
            daemon.send_signal(signal.SIGKILL)  # no chance to write its safe output
            daemon.wait(10)
            # The test's own reads keep talking to the T7, which in strict mode does not count.
            assert wait_until(lambda: read(c, "DAC0") == 2.5, 20.0, poll=0.1)
            assert " 0 expiries" not in watchdog(sim, sim_out)
        finally:
            c.close()
    finally:
        for p in (daemon, sim):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
