"""The Modbus TCP T7 emulator on the simulated kiln, and T7Driver against it over both
transports (Modbus TCP, and LJM through a thin stand-in for labjack.ljm)."""

from __future__ import annotations

import math
import re
import sys
import time
import tomllib
import types

import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient

from drivers.base import DeviceError
from drivers.labjack import registers as rm
from drivers.labjack import t7
from drivers.labjack.t7 import T7Driver
from drivers.modbus import framing
from drivers.modbus.client import ModbusClient
from drivers.modbus.framing import ModbusError
from kilnd.config import DEFAULT_CONFIG, load_config, parse_config
from kilnd.config.base import Device
from kilnd.io import scaling
from kilnd.signals.points import Point
from sim_hardware.emulators.faults import Faults
from sim_hardware.emulators.t7_modbus import T7ModbusEmulator
from sim_hardware.wiring import WallClockKiln

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty

GOOD, BAD = scaling.GOOD, scaling.BAD
TC_TOL_C = 3.0  # 6 sigma of the simulated thermocouple noise (0.5 degC)
_SLICE = re.compile(r"^thermal/slice/(\d+)/(t[1-4])$")


def make_kiln(cfg, seed: int = 1) -> WallClockKiln:
    s1, s2 = np.random.SeedSequence(seed).spawn(2)
    return WallClockKiln.from_config(cfg, seed=1)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture
def kiln(cfg):
    return make_kiln(cfg)


@pytest.fixture
def emulator(kiln):
    emu = T7ModbusEmulator(kiln, "t7", faults=Faults())
    emu.start()
    yield emu
    emu.stop()


def host_port(emu: T7ModbusEmulator) -> tuple[str, int]:
    host, port = emu.endpoint.rsplit(":", 1)
    return host, int(port)


def modbus_settings(emu: T7ModbusEmulator, timeout_s: float = 0.5) -> Device:
    host, port = host_port(emu)
    return Device(model="labjack-t7", transport="modbus-tcp", host=host, port=port, timeout_s=timeout_s)


def t7_thermal(cfg) -> list[Point]:
    return [p for p in cfg.thermal_points() if p.device == "t7"]


def truth(kiln: WallClockKiln, p: Point) -> float:
    m = _SLICE.match(p.signal)
    return float(kiln.wiring.temps[m[2]][int(m[1]) - 1])


def read_named(client: ModbusClient, name: str) -> float | int:
    reg = rm.lookup(name)
    return framing.decode_value(reg.dtype, client.read_holding(reg.address, reg.width))


# ------------------------------------------------------------- (1) plain pymodbus client
def test_plain_pymodbus_client_reads_thermocouple(emulator, kiln):
    host, port = host_port(emulator)
    client = ModbusTcpClient(host, port=port, timeout=2, retries=0)
    assert client.connect()
    f32 = client.DATATYPE.FLOAT32

    def read_f32(address: int) -> float:
        rr = client.read_holding_registers(address, count=2)
        assert not rr.isError(), rr
        return client.convert_from_registers(rr.registers, f32)

    def write_u32(address: int, value: int) -> None:
        rr = client.write_registers(address, client.convert_to_registers(value, client.DATATYPE.UINT32))
        assert not rr.isError(), rr

    try:
        assert read_f32(55124) == -9999.0  # TEST_FLOAT32: the word order is big-endian
        assert read_f32(60000) == 7.0  # PRODUCT_ID
        n = 50  # slice 1 T3, a K-type on the Mux80
        t3 = lambda: float(kiln.wiring.temps["t3"][0])
        assert read_f32(7000 + 2 * n) == -9999.0  # no extended feature yet
        write_u32(9000 + 2 * n, 22)  # AIN50_EF_INDEX = K; resets CONFIG_A to 0 = kelvin
        assert abs(read_f32(7000 + 2 * n) - (t3() + 273.15)) < TC_TOL_C
        write_u32(9300 + 2 * n, 1)  # degC
        readings = [read_f32(7000 + 2 * n) - t3() for _ in range(20)]
        assert max(map(abs, readings)) < TC_TOL_C and abs(np.mean(readings)) < 0.5
        write_u32(9300 + 2 * n, 2)  # degF
        assert abs(read_f32(7000 + 2 * n) - (t3() * 1.8 + 32)) < 1.8 * TC_TOL_C
        # AIN48 is a C-type: configured as K it reads visibly wrong, as on a real T7
        write_u32(9000 + 2 * 48, 22)
        write_u32(9300 + 2 * 48, 1)
        assert abs(read_f32(7000 + 2 * 48) - float(kiln.wiring.temps["t1"][0])) > 50.0
        # unknown address, and a write to a read-only register: exception 2
        rr = client.read_holding_registers(5000, count=2)
        assert rr.isError() and rr.exception_code == 2
        rr = client.write_registers(7000 + 2 * n, [0, 0])
        assert rr.isError() and rr.exception_code == 2
    finally:
        client.close()


# ------------------------------------------------------------------- (2) driver, Modbus
def test_driver_reads_all_lab_kiln_thermocouples(emulator, kiln, cfg):
    pts = t7_thermal(cfg)
    assert len(pts) == 40
    drv = T7Driver("t7", modbus_settings(emulator), pts, [])
    drv.open()
    try:
        assert drv.serial_number == 470012345
        values, quality = [math.nan] * len(pts), [BAD] * len(pts)
        n0 = drv.transport.transactions
        drv.read(values, quality)
        assert drv.transport.transactions - n0 == 2  # 40 thermocouples, two FC3 reads
        assert quality == [GOOD] * len(pts)
        errors = [v - truth(kiln, p) for p, v in zip(pts, values)]
        assert max(map(abs, errors)) < TC_TOL_C

        # what open() configured is on the device, read back independently
        with ModbusClient(*host_port(emulator), timeout_s=0.5) as c:
            assert read_named(c, "AIN48_NEGATIVE_CH") == 56
            assert read_named(c, "AIN119_NEGATIVE_CH") == 127
            assert read_named(c, "AIN50_RANGE") == pytest.approx(0.1)
            assert [read_named(c, f"AIN{n}_EF_INDEX") for n in (48, 49, 50, 51)] == [30, 27, 22, 22]
            assert read_named(c, "AIN50_EF_CONFIG_A") == 1
            assert read_named(c, "AIN50_EF_CONFIG_B") == 60052

        reads = 50
        t0 = time.perf_counter()
        for _ in range(reads):
            drv.read(values, quality)
        per_read = (time.perf_counter() - t0) / reads
        print(
            f"\nthermal read on loopback: {per_read * 1e3:.3f} ms per read, {per_read / 2 * 1e3:.3f} ms per transaction"
        )
        assert per_read < 0.05
    finally:
        drv.close()


def test_driver_drive_points(emulator, kiln, cfg):
    inputs, outputs = cfg.drive_points()
    drv = T7Driver("t7", modbus_settings(emulator), inputs, outputs)
    drv.open()
    try:
        drv.write([3.0])
        assert kiln.wiring.drive.command == pytest.approx(3.0, rel=1e-4)  # 2.5 V + 3/5 x 2.5 V
        values, quality = [math.nan] * 2, [BAD] * 2
        drv.read(values, quality)
        first = values[0]
        deadline = time.monotonic() + 0.4
        while time.monotonic() < deadline:
            time.sleep(0.02)
            drv.read(values, quality)
        assert quality == [GOOD, GOOD]
        assert values[0] > first + 100  # the motor turns: the count advances
        assert kiln.wiring.drive.plant.omega_m > 0
        plant = kiln.wiring.drive.plant
        assert values[1] == pytest.approx(plant.i_a, abs=0.1)  # armature current, LEM on AIN0
        drv.write([-2.0])  # bipolar around the DAC's 2.5 V
        assert kiln.wiring.drive.command == pytest.approx(-2.0, rel=1e-4)
        drv.write([-9.0])  # beyond full scale: the DAC clamps at 0 V = -5 A
        assert kiln.wiring.drive.command == pytest.approx(-5.0, rel=1e-4)
    finally:
        drv.close()


def test_reopen_keeps_a_counting_encoder_and_a_reboot_rearms_it(emulator, kiln, cfg):
    inputs, outputs = cfg.drive_points()
    drv = T7Driver("t7", modbus_settings(emulator), inputs, outputs)
    values, quality = [math.nan] * 2, [BAD] * 2
    try:
        drv.open()
        drv.write([3.0])
        time.sleep(0.2)
        drv.read(values, quality)
        before = values[0]
        assert before > 100
        drv.close()
        drv.open()  # a reconnect: the T7 kept counting, open() must not zero the count
        drv.read(values, quality)
        assert values[0] >= before
        emulator.stop()
        emulator.start()  # a rebooted T7: quadrature is off until open() arms it again
        drv.close()
        drv.open()
        drv.read(values, quality)
        assert quality == [GOOD, GOOD] and 0 <= values[0] < before
    finally:
        drv.close()


def test_emulator_keeps_the_plant_moving_between_requests(emulator, kiln):
    t0 = kiln.wiring.thermal.t
    time.sleep(0.3)  # no requests at all
    assert kiln.wiring.thermal.t - t0 == pytest.approx(0.3, abs=0.1)


def test_current_loop_on_t7(cfg):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["pyrometers"][0]["input"].update(device="t7", channel="AIN1", shunt_ohm=250.0)
    data["sim"]["dropout_rate_per_h"] = 0.0
    cfg2 = parse_config(data)
    kiln2 = make_kiln(cfg2)
    pyro = next(p for p in cfg2.thermal_points() if p.signal == "pyrometer/1/temperature")
    with T7ModbusEmulator(kiln2, "t7") as emu:
        drv = T7Driver("t7", modbus_settings(emu), [pyro], [])
        drv.open()
        try:
            values, quality = [math.nan], [BAD]
            drv.read(values, quality)
            assert quality == [GOOD]
            slice_t1 = float(kiln2.wiring.temps["t1"][cfg2.pyrometers[0].slice - 1])
            assert values[0] == pytest.approx(slice_t1, abs=6 * cfg2.sim.pyrometer_noise_c)
            with ModbusClient(*host_port(emu), timeout_s=0.5) as c:
                assert read_named(c, "AIN1_RANGE") == 10.0  # 24 mA * 250 ohm = 6 V
        finally:
            drv.close()
        no_shunt = Point(pyro.signal, pyro.kind, "t7", "AIN1", pyro.unit, {**pyro.params, "shunt_ohm": None})
        with pytest.raises(DeviceError, match="pyrometer/1/temperature.*shunt_ohm"):
            T7Driver("t7", modbus_settings(emu), [no_shunt], [])


@pytest.mark.parametrize(
    "point,match",
    [
        (Point("x", "thermocouple", "t7", "AIN56", "degC", {"tc": "K"}), "Mux80"),
        (Point("x", "thermocouple", "t7", "AIN30", "degC", {"tc": "X"}), "type"),
        (Point("x", "thermocouple", "t7", "AIN14", "degC", {"tc": "K"}), "AIN0-13"),
        (Point("x", "encoder", "t7", "DIO4", "count", {"counts_per_rev": 8}), "quadrature"),
        (Point("x", "analog", "t7", "ai0", "V", {"scale": 1.0, "offset_v": 0.0}), "AIN"),
        (Point("x", "strain", "t7", "AIN0", "V", {}), "kind"),
    ],
)
def test_config_errors_raise_when_built_naming_the_point(point, match):
    # Both a DeviceError and a ValueError: the hardware backend turns a ValueError raised while
    # building a driver into a start-up error instead of reopening it forever.
    settings = Device(model="labjack-t7", transport="modbus-tcp", host="127.0.0.1", port=1)
    with pytest.raises(t7.T7ConfigError, match=match) as err:
        T7Driver("t7", settings, [point], [])
    assert "'x'" in str(err.value)
    assert isinstance(err.value, DeviceError) and isinstance(err.value, ValueError)


def test_conflicting_points_on_one_channel():
    settings = Device(model="labjack-t7", transport="modbus-tcp", host="127.0.0.1", port=1)
    tc = Point("a", "thermocouple", "t7", "AIN50", "degC", {"tc": "K"})
    volts = Point("b", "analog", "t7", "AIN50", "V", {"scale": 1.0, "offset_v": 0.0})
    with pytest.raises(t7.T7ConfigError, match=r"^t7: point 'b' needs AIN50_RANGE = 10 but another"):
        T7Driver("t7", settings, [tc, volts], [])


def test_dac_and_transport_config_errors():
    out = Point("c", "analog_out", "t7", "DAC0", "V", {"full_scale": 10.0, "full_scale_v": 10.0})
    settings = Device(model="labjack-t7", transport="modbus-tcp", host="127.0.0.1", port=1)
    with pytest.raises(t7.T7ConfigError, match="5 V"):
        T7Driver("t7", settings, [], [out])
    with pytest.raises(t7.T7ConfigError, match="transport"):
        T7Driver("t7", Device(model="labjack-t7"), [], [])


def test_encoder_count_is_signed():
    assert t7._encoder(float(2**32 - 1)) == (-1.0, GOOD)
    assert t7._encoder(float(2**31 - 1)) == (float(2**31 - 1), GOOD)
    assert t7._encoder(math.nan)[1] == BAD


# ------------------------------------------------------------------------------ (3) faults
def thermal_driver(emu, cfg, timeout_s=0.5) -> T7Driver:
    drv = T7Driver("t7", modbus_settings(emu, timeout_s), t7_thermal(cfg), [])
    drv.open()
    return drv


def test_latency_is_honoured(emulator, cfg):
    drv = thermal_driver(emulator, cfg)
    values, quality = [0.0] * 40, [0] * 40
    try:
        drv.read(values, quality)
        t0 = time.perf_counter()
        drv.read(values, quality)
        base = time.perf_counter() - t0
        emulator.faults.latency_s = 0.03
        t0 = time.perf_counter()
        drv.read(values, quality)
        slow = time.perf_counter() - t0
        assert 0.06 <= slow < 0.06 + 0.04  # two transactions, each delayed
        assert slow - base >= 0.055
        assert quality == [GOOD] * 40
    finally:
        drv.close()


@pytest.mark.parametrize(
    "mode,match,at_timeout",
    [
        ("silent", "no reply", True),
        ("truncated", "truncated", True),
        ("garbage", "protocol id", False),
        ("error", "exception 4", False),
    ],
)
def test_faults_raise_device_error_and_reopen_works(emulator, kiln, cfg, mode, match, at_timeout):
    timeout_s = 0.2
    drv = thermal_driver(emulator, cfg, timeout_s)
    values, quality = [0.0] * 40, [0] * 40
    try:
        emulator.faults.mode = mode
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=match):
            drv.read(values, quality)
        elapsed = time.monotonic() - t0
        assert elapsed < timeout_s + 0.08
        if at_timeout:
            assert elapsed >= timeout_s - 0.01
        with pytest.raises(DeviceError, match="not open"):
            drv.read(values, quality)
        with pytest.raises(DeviceError):
            drv.open()  # the fault persists: open fails too, within its own timeouts
        emulator.faults.mode = "ok"
        drv.open()
        drv.read(values, quality)
        assert quality == [GOOD] * 40
    finally:
        emulator.faults.mode = "ok"
        drv.close()


def test_emulator_stop_and_restart(emulator, kiln, cfg):
    drv = thermal_driver(emulator, cfg, timeout_s=0.3)
    values, quality = [0.0] * 40, [0] * 40
    endpoint = emulator.endpoint
    try:
        drv.read(values, quality)
        emulator.stop()
        assert not emulator.running
        t0 = time.monotonic()
        with pytest.raises(DeviceError):
            drv.read(values, quality)
        assert time.monotonic() - t0 < 0.3
        with pytest.raises(DeviceError, match="cannot connect"):
            drv.open()
        assert emulator.start() == endpoint and emulator.running
        # The restarted T7 forgot its configuration: GOOD readings mean open() redid it.
        with ModbusClient(*host_port(emulator), timeout_s=0.5) as c:
            assert read_named(c, "AIN50_EF_INDEX") == 0
        drv.open()
        drv.read(values, quality)
        assert quality == [GOOD] * 40
        assert max(abs(v - truth(kiln, p)) for p, v in zip(drv.inputs, values)) < TC_TOL_C
    finally:
        drv.close()


# ------------------------------------------------------------ (4) LJM through a stand-in
class FakeLjm(types.ModuleType):
    """Just enough of labjack.ljm for LjmTransport: names become Modbus reads and writes to
    the emulator through kilnd's register map."""

    class LJMError(Exception):
        def __init__(self, errorCode: int, errorAddress: int | None = None) -> None:
            super().__init__(f"LJM error {errorCode} at address {errorAddress}")
            self.errorCode = errorCode
            self.errorAddress = errorAddress

    def __init__(self, endpoint: str) -> None:
        super().__init__("labjack.ljm")
        host, port = endpoint.rsplit(":", 1)
        self.host, self.port = host, int(port)
        self.client: ModbusClient | None = None
        self.library_config: dict[str, float] = {}
        self.opened: tuple | None = None
        self.writes: list[list[str]] = []
        self.reads = 0
        self.fail: dict[str, int] = {}  # name -> LJM error code to raise when it is read
        self.override: dict[str, float] = {}  # name -> value to report instead of the device's

    def writeLibraryConfigS(self, name: str, value: float) -> None:
        self.library_config[name] = value

    def openS(self, deviceType: str, connectionType: str, identifier: str) -> int:
        self.opened = (deviceType, connectionType, identifier)
        self.client = ModbusClient(self.host, self.port, timeout_s=0.5)
        try:
            self.client.connect()
        except ModbusError as exc:
            raise self.LJMError(1227) from exc  # LJME_DEVICE_NOT_FOUND
        return 7

    def eReadNames(self, handle: int, numFrames: int, aNames: list[str]) -> list[float]:
        self.reads += 1
        out = []
        for name in aNames[:numFrames]:
            reg = rm.lookup(name)
            if name in self.fail:
                raise self.LJMError(self.fail[name], reg.address)
            if name in self.override:
                out.append(self.override[name])
                continue
            data = self._do(self.client.read_holding, reg.address, reg.width)
            out.append(float(framing.decode_value(reg.dtype, data)))
        return out

    def eWriteNames(self, handle: int, numFrames: int, aNames: list[str], aValues: list[float]) -> None:
        self.writes.append(list(aNames[:numFrames]))
        for name, value in zip(aNames[:numFrames], aValues):
            reg = rm.lookup(name)
            self._do(self.client.write_multiple, reg.address, framing.encode_value(reg.dtype, value))

    def close(self, handle: int) -> None:
        self.client.close()

    def _do(self, fn, *args):
        try:
            return fn(*args)
        except ModbusError as exc:
            raise self.LJMError(1239) from exc  # LJME_RECONNECT_FAILED


@pytest.fixture
def fake_ljm(emulator, monkeypatch):
    fake = FakeLjm(emulator.endpoint)
    pkg = types.ModuleType("labjack")
    pkg.ljm = fake
    monkeypatch.setitem(sys.modules, "labjack", pkg)
    monkeypatch.setitem(sys.modules, "labjack.ljm", fake)
    return fake


def ljm_settings(timeout_s: float = 0.5) -> Device:
    return Device(model="labjack-t7", transport="ljm", connection="WIFI", identifier="470012345", timeout_s=timeout_s)


def test_ljm_transport_reads_and_writes(fake_ljm, kiln, cfg):
    pts = t7_thermal(cfg)
    d_in, d_out = cfg.drive_points()
    thermal = T7Driver("t7", ljm_settings(), pts, [])
    drive = T7Driver("t7", ljm_settings(), d_in, d_out)
    thermal.open()
    try:
        assert fake_ljm.opened == ("T7", "WIFI", "470012345")
        assert fake_ljm.library_config == {"LJM_SEND_RECEIVE_TIMEOUT_MS": 500.0}
        # three ordered configuration steps, each one eWriteNames
        step1, step2, step3 = fake_ljm.writes
        assert "AIN48_NEGATIVE_CH" in step1 and "AIN48_EF_INDEX" in step2 and "AIN48_EF_CONFIG_A" in step3
        values, quality = [math.nan] * 40, [BAD] * 40
        reads = fake_ljm.reads
        thermal.read(values, quality)
        assert fake_ljm.reads == reads + 1  # one eReadNames per cycle
        assert quality == [GOOD] * 40
        assert max(abs(v - truth(kiln, p)) for p, v in zip(pts, values)) < TC_TOL_C

        # LJM error 2584 on one thermocouple: that point is BAD, the rest still read
        fake_ljm.fail["AIN50_EF_READ_A"] = t7.LJM_TC_NO_READING
        thermal.read(values, quality)
        bad = pts.index(next(p for p in pts if p.channel == "AIN50"))
        assert quality[bad] == BAD and math.isnan(values[bad])
        assert quality[:bad] + quality[bad + 1 :] == [GOOD] * 39
        # any other LJM error is a device fault
        fake_ljm.fail["AIN50_EF_READ_A"] = 1239
        with pytest.raises(DeviceError, match="1239"):
            thermal.read(values, quality)
        del fake_ljm.fail["AIN50_EF_READ_A"]

        drive.open()
        drive.write([3.0])
        assert kiln.wiring.drive.command == pytest.approx(3.0, rel=1e-6)
        dv, dq = [math.nan] * 2, [BAD] * 2
        drive.read(dv, dq)
        assert dq == [GOOD, GOOD]
    finally:
        thermal.close()
        drive.close()


@pytest.mark.parametrize(
    "name,value,match",
    [
        ("TEST_FLOAT32", framing.decode_float32(0x3C00, 0xC61C), "word order"),
        ("PRODUCT_ID", 4.0, "not a LabJack T7"),
    ],
)
def test_ljm_identity_checks(fake_ljm, cfg, name, value, match):
    fake_ljm.override[name] = value
    drv = T7Driver("t7", ljm_settings(), t7_thermal(cfg), [])
    with pytest.raises(DeviceError, match=match):
        drv.open()
    assert drv.transport is None


def test_ljm_missing_library_is_a_clear_device_error(monkeypatch, cfg):
    monkeypatch.setitem(sys.modules, "labjack", None)  # import fails like an uninstalled package
    with pytest.raises(DeviceError, match="labjack-ljm"):
        T7Driver("t7", ljm_settings(), t7_thermal(cfg), []).open()
