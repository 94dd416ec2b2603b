"""AlicatDriver against the MFC emulator over a real pseudo-terminal (pyserial on /dev/pts/N),
the emulator backed by the lab kiln's simulated fuel MFC."""

from __future__ import annotations

import math
import time

import pytest
import serial  # pyserial, a test dependency

from drivers.base import DeviceError
from drivers.mfc.alicat import AlicatDriver
from kilnd.config import load_config, parse_config
from kilnd.config.base import Device
from kilnd.io.scaling import BAD, GOOD, UNCERTAIN
from kilnd.signals.points import Point
from sim_hardware.emulators.faults import Faults
from sim_hardware.emulators.mfc_serial import MfcSerialEmulator
from sim_hardware.wiring import WallClockKiln

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty

TIMEOUT = 0.2
TAU = 0.2  # the lab MFC's 2 s time constant, shortened so a set point settles in ~1 s
# Scheduling slack for "within timeout_s" checks (the emulator thread shares the GIL): small
# against what the checks catch (a wait restarted at full timeout_s, 0.15 s and more here).
SLACK = 0.08
CHANNELS = ["mass_flow", "volumetric_flow", "pressure", "temperature", "setpoint"]


@pytest.fixture(scope="module")
def cfg():
    data = load_config().model_dump()
    data["sim"]["mfc_time_constant_s"] = TAU
    return parse_config(data)


@pytest.fixture
def kiln(cfg):
    return WallClockKiln.from_config(cfg, seed=1)


@pytest.fixture
def faults():
    return Faults()


@pytest.fixture
def emu(kiln, faults, tmp_path):
    e = MfcSerialEmulator(kiln, "fuel", unit_id="A", gas_index=2, faults=faults, link=str(tmp_path / "ttyMFC"))
    e.start()
    yield e
    e.stop()


def make_driver(path, unit="A", outputs=True, timeout=TIMEOUT):
    dev = Device(model="mfc-serial", transport="serial", serial_port=path, unit_id=unit, timeout_s=timeout)
    ins = [Point(f"burner/fuel/{c}", "mfc", "mfc", c, "") for c in CHANNELS]
    outs = (
        [Point("burner/fuel/setpoint_cmd", "mfc", "mfc", "setpoint", "SLPM", {"full_scale": 50.0})] if outputs else []
    )
    return AlicatDriver("mfc", dev, ins, outs)


@pytest.fixture
def drv(emu):
    d = make_driver(emu.endpoint)
    d.open()
    yield d
    d.close()


def read(d):
    v, q = [math.nan] * len(d.inputs), [-1] * len(d.inputs)
    d.read(v, q)
    return dict(zip(CHANNELS, v)), dict(zip(CHANNELS, q))


def raw_port(path):
    return serial.Serial(path, 19200, timeout=TIMEOUT)


def test_reads_the_simulated_fuel_flow(drv, kiln, emu):
    v, q = read(drv)
    fuel = kiln.wiring.thermal.burner.fuel
    assert v["mass_flow"] == pytest.approx(18.0, abs=0.01)  # the lab profile at t ~ 0
    assert v["mass_flow"] == pytest.approx(fuel.flow, abs=0.006)  # to the frame's 2 decimals
    assert v["setpoint"] == pytest.approx(18.0, abs=0.01)
    assert v["volumetric_flow"] == pytest.approx(v["mass_flow"], rel=0.01)  # 25 degC, 14.7 psia
    assert v["pressure"] == pytest.approx(14.70, abs=0.05)
    assert v["temperature"] == pytest.approx(25.0, abs=0.2)
    assert set(q.values()) == {GOOD}
    assert drv.last_reply.gas == "CH4" and emu.served >= 2  # open's check poll + this one


def test_setpoint_write_moves_the_flow(drv, kiln, emu):
    fuel = kiln.wiring.thermal.burner.fuel
    drv.write([30.0])
    assert fuel.commanded == 30.0
    v, _ = read(drv)
    assert v["setpoint"] == 30.0 and v["mass_flow"] < 29.0  # a lag, not a jump
    deadline = time.monotonic() + 8 * TAU
    while time.monotonic() < deadline and v["mass_flow"] < 29.85:
        time.sleep(0.05)
        v, _ = read(drv)
    assert v["mass_flow"] == pytest.approx(30.0, abs=0.3)  # within 1 % after a few tau
    served = emu.served
    drv.write([30.0])  # unchanged: not re-sent
    assert emu.served == served
    drv.write([math.nan])  # like an analog output, no command means 0 (valve closed)
    assert fuel.commanded == 0.0
    drv.write([80.0])  # clamped to the point's full scale
    assert fuel.commanded == 50.0


def test_setpoint_the_unit_does_not_take(emu, kiln):
    d = make_driver(emu.endpoint, outputs=False)  # no full_scale to clamp to
    d.open()
    try:
        with pytest.raises(DeviceError, match="not taken: the unit reports 50"):
            d.set_setpoint(60.0)  # the controller limits it to its range
        with pytest.raises(ValueError):
            d.set_setpoint(-1.0)
        assert d.set_setpoint(12.345).setpoint == 12.35  # echoed to the device's resolution
    finally:
        d.close()


def test_gas_select_round_trip(drv, emu):
    assert drv.select_gas(8).gas == "N2"
    assert emu.gas_index == 8
    read(drv)
    assert drv.last_reply.gas == "N2"
    assert drv.select_gas(0).gas == "Air"
    for bad in (99, -1, True, 2.0):
        with pytest.raises(ValueError):
            drv.select_gas(bad)
    assert emu.gas_index == 0


def test_other_unit_ids_are_ignored(emu, kiln):
    other = make_driver(emu.endpoint, unit="B")
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="unit B .* does not answer"):
        other.open()
    assert time.monotonic() - t0 < TIMEOUT + SLACK
    with raw_port(emu.endpoint) as port:
        port.write(b"BS40\rBG8\r")
        assert port.read(64) == b""  # nobody answers for B
        port.write(b"A\r")
        assert port.read_until(b"\r").startswith(b"A +")  # A is not confused by B's traffic
    assert kiln.wiring.thermal.burner.fuel.commanded is None and emu.gas_index == 2
    assert emu.ignored >= 3


def test_malformed_commands_get_a_question_mark(emu):
    with raw_port(emu.endpoint) as port:
        for cmd in (b"AX\r", b"AS\r", b"ASabc\r", b"AG99\r", b"A" + b"1" * 100 + b"\r"):
            port.write(cmd)
            assert port.read_until(b"\r") == b"?\r", cmd
        port.write(b"as12.5\r")  # lower case is fine
        assert b"+012.50" in port.read_until(b"\r")


def test_status_words_set_quality(drv, emu):
    emu.status_words = ("MOV",)
    _, q = read(drv)
    assert q == {
        "mass_flow": UNCERTAIN,
        "volumetric_flow": UNCERTAIN,
        "pressure": GOOD,
        "temperature": GOOD,
        "setpoint": GOOD,
    }
    emu.status_words = ("HLD", "LCK")  # control state, not measurement quality
    assert set(read(drv)[1].values()) == {GOOD}
    emu.status_words = ("ADC",)
    _, q = read(drv)
    assert [q[c] for c in CHANNELS] == [BAD, BAD, BAD, BAD, GOOD]


def test_latency_is_honoured(drv, faults):
    faults.latency_s = 0.08
    t0 = time.monotonic()
    v, _ = read(drv)
    assert 0.08 <= time.monotonic() - t0 < TIMEOUT and v["mass_flow"] > 0
    faults.latency_s = 0.5
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="no reply"):
        read(drv)
    assert time.monotonic() - t0 < TIMEOUT + SLACK
    faults.latency_s = 0.0
    time.sleep(0.5)  # the late reply arrives and must be flushed, not taken for the next one
    v, q = read(drv)
    assert q["mass_flow"] == GOOD


def test_silent_unit_times_out_within_timeout(drv, faults):
    faults.mode = "silent"
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="no reply"):
        read(drv)
    assert TIMEOUT * 0.9 <= time.monotonic() - t0 < TIMEOUT + SLACK


def test_a_late_partial_reply_does_not_extend_the_timeout(drv, faults):
    faults.mode, faults.latency_s = "truncated", 0.15  # half a frame at 0.15 s, then nothing
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="partial line"):
        read(drv)
    assert time.monotonic() - t0 < TIMEOUT + SLACK  # the wait after the partial is what is left


@pytest.mark.parametrize(
    "mode, match", [("garbage", "bad reply"), ("truncated", "partial line"), ("error", "rejected")]
)
def test_bad_replies_are_device_errors_and_the_line_recovers(drv, faults, mode, match):
    faults.mode = mode
    with pytest.raises(DeviceError, match=match):
        read(drv)
    with pytest.raises(DeviceError):
        drv.set_setpoint(10.0)
    faults.mode = "ok"
    v, q = read(drv)  # leftovers are flushed: the next transaction is clean
    assert q["mass_flow"] == GOOD and v["pressure"] == pytest.approx(14.7, abs=0.05)


def test_stopped_emulator_then_reopen_after_restart(drv, emu):
    emu.stop()
    assert not emu.running
    with pytest.raises(DeviceError):
        read(drv)
    drv.close()
    with pytest.raises(DeviceError, match="cannot open"):
        drv.open()  # the link is gone with the emulator
    assert emu.start() == drv.settings.serial_port  # same link, new pty behind it
    drv.open()
    v, q = read(drv)
    assert q["mass_flow"] == GOOD and v["mass_flow"] > 0


def test_driver_validates_its_points(emu):
    dev = Device(model="mfc-serial", transport="serial", serial_port=emu.endpoint)
    with pytest.raises(ValueError, match="no channel 'AIN0'"):
        AlicatDriver("mfc", dev, [Point("x", "analog", "mfc", "AIN0", "V")], [])
    with pytest.raises(ValueError, match="no output channel 'mass_flow'"):
        AlicatDriver("mfc", dev, [], [Point("x", "analog_out", "mfc", "mass_flow", "SLPM")])
    with pytest.raises(ValueError, match="not 'mfc'"):
        AlicatDriver("mfc", dev, [Point("x", "mfc", "t7", "mass_flow", "SLPM")], [])
    d = AlicatDriver("mfc", dev, [], [])
    with pytest.raises(DeviceError, match="not open"):
        d.read([], [])
    d.close()  # never raises, open or not
