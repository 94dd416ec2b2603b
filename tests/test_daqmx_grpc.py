"""The NI-DAQmx gRPC emulator with the real `nidaqmx` client, and the NI 9203 driver on it.

No mocks: nidaqmx's own gRPC interpreter talks to our NiDAQmx service over loopback TCP.
Pyrometer dust dropouts are switched off in the simulated kiln so that a read can be compared
with the plant's truth without a rare, timing-dependent dropout failing the test.
"""

from __future__ import annotations

import time

import grpc
import nidaqmx
import numpy as np
import pytest
from nidaqmx.constants import CurrentShuntResistorLocation
from nidaqmx.stream_readers import AnalogMultiChannelReader

import kilnd.config
from drivers.base import DeviceError
from drivers.ni.daqmx import Ni9203Driver
from kilnd.config.base import Device
from kilnd.signals.points import Point
from kilnd.signals.quality import Quality
from sim_hardware.emulators.daqmx_grpc import DaqmxGrpcEmulator, Ni9203
from sim_hardware.emulators.faults import Faults
from sim_hardware.wiring import WallClockKiln

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty

GOOD, BAD = int(Quality.GOOD), int(Quality.BAD)
LSB_UNIPOLAR_A = Ni9203.FULL_SCALE_A / 65536


@pytest.fixture(scope="module")
def kiln() -> WallClockKiln:
    cfg = kilnd.config.load_config()
    cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"dropout_rate_per_h": 0.0})})
    return WallClockKiln.from_config(cfg, seed=1)


@pytest.fixture
def faults() -> Faults:
    return Faults()


@pytest.fixture
def emulator(kiln, faults, free_tcp_port):
    emu = DaqmxGrpcEmulator(kiln, "ni", host="127.0.0.1", port=free_tcp_port, faults=faults)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def task(emulator):
    """A real nidaqmx Task over gRPC on the emulator."""
    channel = grpc.insecure_channel(emulator.endpoint)
    t = nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(channel, ""))
    yield t
    try:
        t.close()
    finally:
        channel.close()


def ni_points(kiln) -> list[Point]:
    return [p for p in kiln.wiring.cfg.thermal_points() if p.device == "ni"]


def settings(emulator, timeout_s: float = 0.5) -> Device:
    return Device(
        model="ni-9203", transport="nidaqmx", module="cDAQ1Mod1", grpc_address=emulator.endpoint, timeout_s=timeout_s
    )


def truth(kiln, signal: str) -> float:
    """The plant's value behind a point (after the emulator's latest sync)."""
    th = kiln.wiring.thermal
    if signal.startswith("pyrometer/"):
        k = int(signal.split("/")[1]) - 1
        return float(kiln.wiring.temps["t1"][th.pyrometer_slice[k]])
    return float(th.burner.fuel.flow if signal == "burner/fuel_flow" else th.burner.air.flow)


# -- (1) the real client reads the simulated pyrometer ----------------------------------------------
def test_real_client_reads_pyrometer_current_in_amps(kiln, emulator, task):
    task.ai_channels.add_ai_current_chan("cDAQ1Mod1/ai0", min_val=0, max_val=0.02)
    assert task.channel_names == ["cDAQ1Mod1/ai0"]
    ch = task.ai_channels[0]
    assert (ch.ai_min, ch.ai_max, ch.ai_rng_low, ch.ai_rng_high) == (0.0, 0.02, 0.0, 0.02)
    assert ch.ai_current_shunt_loc == CurrentShuntResistorLocation.INTERNAL
    with pytest.raises(nidaqmx.DaqError) as err:
        _ = ch.ai_current_shunt_resistance  # only for an external shunt
    assert err.value.error_code == -200452

    src = kiln.wiring.source("ni", "ai0")
    assert src.kind == "current" and src.point.signal == "pyrometer/1/temperature"
    pyro = kiln.wiring.thermal.pyrometers[0]

    emulator.calls.clear()
    amps = task.read()  # one-off read: several RPCs
    one_off_rpcs = sum(emulator.calls.values())
    expected_ma = pyro.ma_from_temperature(truth(kiln, src.point.signal))  # slice 3's T1, 600-1800 C
    assert 4.0 < expected_ma < 20.0
    # Pyrometer noise is 2 degC (0.027 mA); 0.15 mA is > 5 sigma. The reply is in A, on the
    # 16-bit grid over the 0-20 mA range's measuring span.
    assert abs(amps * 1000.0 - expected_ma) < 0.15
    assert abs(amps / LSB_UNIPOLAR_A - round(amps / LSB_UNIPOLAR_A)) < 1e-6

    task.start()
    reader = AnalogMultiChannelReader(task.in_stream)
    reader.verify_array_shape = False
    buf = np.zeros(1)
    emulator.calls.clear()
    n = 50
    t0 = time.perf_counter()
    for _ in range(n):
        reader.read_one_sample(buf)
        assert abs(buf[0] * 1000.0 - pyro.ma_from_temperature(truth(kiln, src.point.signal))) < 0.15
    per_read = (time.perf_counter() - t0) / n
    assert dict(emulator.calls) == {"ReadAnalogF64": n}  # one RPC per stream read
    assert one_off_rpcs > 1
    print(f"\ntask.read(): {one_off_rpcs} RPCs; read_one_sample: 1 RPC, {per_read * 1e3:.2f} ms")
    task.stop()


def test_reads_are_quantised_and_clipped_to_the_module_range():
    lo_lsb = 2 * Ni9203.FULL_SCALE_A / 65536
    # Overrange clips at the top code, one LSB below the measuring span's end (about 21.5 mA).
    assert Ni9203.convert(0.030, (0.0, 0.02)) == pytest.approx(Ni9203.FULL_SCALE_A - LSB_UNIPOLAR_A)
    assert Ni9203.convert(-0.005, (0.0, 0.02)) == 0.0  # the unipolar range reads no negative current
    assert Ni9203.convert(-0.030, (-0.02, 0.02)) == pytest.approx(-Ni9203.FULL_SCALE_A)
    x = Ni9203.convert(0.0123456789, (-0.02, 0.02))
    assert abs(x - 0.0123456789) <= lo_lsb / 2 and x != 0.0123456789


# -- (2) DAQmx errors -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, code",
    [
        ({"min_val": 0.0, "max_val": 0.03}, -200077),  # beyond 20 mA: not a 9203 range
        ({"min_val": -0.025, "max_val": 0.02}, -200077),
        (
            {"min_val": 0.0, "max_val": 0.02, "shunt_resistor_loc": CurrentShuntResistorLocation.EXTERNAL},
            -200077,
        ),  # the 9203's shunt is internal only
        ({"min_val": 0.02, "max_val": 0.0}, -200082),
    ],
)
def test_unsupported_range_is_a_daqmx_error(task, kwargs, code):
    with pytest.raises(nidaqmx.DaqError) as err:
        task.ai_channels.add_ai_current_chan("cDAQ1Mod1/ai1", **kwargs)
    assert err.value.error_code == code
    assert task.number_of_channels == 0  # nothing half-added


@pytest.mark.parametrize(
    "physical, code",
    [
        ("cDAQ1Mod1/ai8", -200170),  # PHYSICAL_CHAN_DOES_NOT_EXIST: the 9203 has ai0..ai7
        ("cDAQ1Mod1/ao0", -200170),
        ("cDAQ1Mod7/ai0", -200220),  # INVALID_DEVICE_ID: no such module
    ],
)
def test_invalid_physical_channel_is_a_daqmx_error(task, physical, code):
    with pytest.raises(nidaqmx.DaqError) as err:
        task.ai_channels.add_ai_current_chan(physical, min_val=0.0, max_val=0.02)
    assert err.value.error_code == code


def test_bipolar_range_and_channel_lists(task):
    task.ai_channels.add_ai_current_chan("cDAQ1Mod1/ai2:3", min_val=-0.02, max_val=0.02)
    assert task.channel_names == ["cDAQ1Mod1/ai2", "cDAQ1Mod1/ai3"]
    assert task.ai_channels[0].ai_rng_low == -0.02
    fuel, air = task.read()
    assert 4e-3 < fuel < 20e-3 and 4e-3 < air < 20e-3
    with pytest.raises(nidaqmx.DaqError) as err:
        task.ai_channels.add_ai_current_chan("cDAQ1Mod1/ai3", min_val=0.0, max_val=0.02)
    assert err.value.error_code == -200489  # already in the task


# -- (3) the driver ---------------------------------------------------------------------------------
def test_driver_reads_all_ni_points_good_and_near_truth(kiln, emulator):
    pts = ni_points(kiln)
    assert [p.channel for p in pts] == ["ai0", "ai1", "ai2", "ai3"]
    drv = Ni9203Driver("ni", settings(emulator), pts, [])
    drv.open()
    try:
        values, quality = [0.0] * 4, [BAD] * 4
        emulator.calls.clear()
        n = 50
        t0 = time.perf_counter()
        for _ in range(n):
            drv.read(values, quality)
        per_read = (time.perf_counter() - t0) / n
        assert dict(emulator.calls) == {"ReadAnalogF64": n}  # all four channels: one RPC a cycle
        assert quality == [GOOD] * 4
        # 5 sigma of the simulated noise: pyrometers 2 degC; flows 0.005 mA over 16 mA.
        tol = {
            "pyrometer/1/temperature": 10.0,
            "pyrometer/2/temperature": 10.0,
            "burner/fuel_flow": 0.1,
            "burner/air_flow": 1.0,
        }
        for p, v in zip(pts, values):
            assert abs(v - truth(kiln, p.signal)) < tol[p.signal], p.signal
        assert per_read < 0.02
        print(f"\nNi9203Driver.read, 4 channels: 1 RPC, {per_read * 1e3:.2f} ms on loopback")
    finally:
        drv.close()


def test_driver_sees_a_failed_loop_above_21_ma_as_bad(kiln, emulator):
    loop = kiln.wiring.thermal.air_loop
    drv = Ni9203Driver("ni", settings(emulator), ni_points(kiln), [])
    drv.open()
    try:
        loop.failed, loop.failure_ma = True, 21.5
        values, quality = [0.0] * 4, [GOOD] * 4
        drv.read(values, quality)
        assert quality[3] == BAD and quality[:3] == [GOOD] * 3
    finally:
        loop.failed = False
        drv.close()


def test_driver_rejects_what_a_9203_cannot_do(kiln):
    s = Device(model="ni-9203", transport="nidaqmx", grpc_address="127.0.0.1:1")
    pts = ni_points(kiln)
    tc = Point("thermal/slice/1/t2", "thermocouple", "ni", "ai0", "degC", {"tc": "K"})
    out = Point("drive/command", "analog_out", "ni", "ao0", "A", {})
    with pytest.raises(ValueError):
        Ni9203Driver("ni", s, [tc], [])
    with pytest.raises(ValueError):
        Ni9203Driver("ni", s, pts, [out])
    with pytest.raises(ValueError):
        DaqmxGrpcEmulator(kiln, "t7")  # the T7's wiring carries thermocouples, not 9203 inputs


def test_local_driver_without_native_library_is_a_device_error(kiln):
    # Here the native NI-DAQmx library is absent (DaqNotFoundError); on a PC with DAQmx but no
    # cDAQ1Mod1 it is a DaqError. Either way the loop sees a DeviceError, not a crash.
    drv = Ni9203Driver("ni", Device(model="ni-9203", transport="nidaqmx"), ni_points(kiln), [])
    with pytest.raises(DeviceError):
        drv.open()
    drv.close()


# -- (4) faults ---------------------------------------------------------------------------------
def test_latency_is_honoured(kiln, emulator, faults):
    drv = Ni9203Driver("ni", settings(emulator, timeout_s=0.5), ni_points(kiln), [])
    drv.open()
    try:
        values, quality = [0.0] * 4, [BAD] * 4
        drv.read(values, quality)
        faults.latency_s = 0.05
        t0 = time.perf_counter()
        for _ in range(3):
            drv.read(values, quality)
        per_read = (time.perf_counter() - t0) / 3
        assert 0.05 <= per_read < 0.05 + 0.1
        assert quality == [GOOD] * 4
    finally:
        faults.latency_s = 0.0
        drv.close()


def test_silent_server_gives_device_error_within_timeout(kiln, emulator, faults):
    timeout_s = 0.2
    drv = Ni9203Driver("ni", settings(emulator, timeout_s=timeout_s), ni_points(kiln), [])
    drv.open()
    values, quality = [0.0] * 4, [BAD] * 4
    faults.mode = "silent"
    t0 = time.perf_counter()
    with pytest.raises(DeviceError, match="DEADLINE_EXCEEDED"):
        drv.read(values, quality)
    assert timeout_s <= time.perf_counter() - t0 < timeout_s + 0.25
    t0 = time.perf_counter()
    drv.close()  # ClearTask goes unanswered too: bounded by the deadline, and never raises
    assert time.perf_counter() - t0 < timeout_s + 0.25
    t0 = time.perf_counter()
    with pytest.raises(DeviceError):
        drv.open()  # the version query (failure ignored by nidaqmx), then CreateTask: 2 deadlines
    assert time.perf_counter() - t0 < 3 * timeout_s + 0.2
    faults.mode = "ok"
    drv.open()
    drv.read(values, quality)
    assert quality == [GOOD] * 4
    drv.close()


def test_error_mode_gives_device_error_with_daqmx_code(kiln, emulator, faults):
    drv = Ni9203Driver("ni", settings(emulator), ni_points(kiln), [])
    drv.open()
    faults.mode = "error"
    with pytest.raises(DeviceError, match="-201003") as err:
        drv.read([0.0] * 4, [BAD] * 4)
    assert err.value.__cause__.error_code == -201003  # the DaqError from nidaqmx
    with pytest.raises(DeviceError, match="-201003"):
        drv.open()
    faults.mode = "ok"
    drv.close()


@pytest.mark.parametrize("mode", ["garbage", "truncated"])
def test_undecodable_reply_gives_device_error(kiln, emulator, faults, mode):
    drv = Ni9203Driver("ni", settings(emulator), ni_points(kiln), [])
    drv.open()
    faults.mode = mode
    with pytest.raises(DeviceError, match="INTERNAL"):
        drv.read([0.0] * 4, [BAD] * 4)
    faults.mode = "ok"
    drv.close()


def test_stopped_server_then_restart(kiln, emulator):
    drv = Ni9203Driver("ni", settings(emulator, timeout_s=0.2), ni_points(kiln), [])
    drv.open()
    values, quality = [0.0] * 4, [BAD] * 4
    drv.read(values, quality)
    endpoint = emulator.endpoint
    emulator.stop()
    assert not emulator.running
    t0 = time.perf_counter()
    with pytest.raises(DeviceError, match="UNAVAILABLE"):
        drv.read(values, quality)
    with pytest.raises(DeviceError):
        drv.open()
    assert time.perf_counter() - t0 < 1.0
    assert emulator.start() == endpoint  # same port: the driver's config still fits
    drv.open()
    quality[:] = [BAD] * 4
    drv.read(values, quality)
    assert quality == [GOOD] * 4
    drv.close()
    drv.close()  # idempotent
