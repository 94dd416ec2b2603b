"""The drive's command and encoder on NI-DAQmx (model "ni-daqmx": an NI 9263 AO and a chassis
counter through an NI 9401): the real `nidaqmx` client and NiDaqmxDriver against the emulator
over gRPC, and the daemon closing the drive loop through it (sim-hardware and kilnd run as
separate processes, watched through Zenoh).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import grpc
import nidaqmx
import pytest
from conftest import wait_until
from daemon_process import Proc, kilnd_args
from nidaqmx.constants import AngleUnits, EncoderType
from nidaqmx.stream_readers import CounterReader
from nidaqmx.stream_writers import AnalogSingleChannelWriter
from test_bench_hil import subscribe

from drivers.base import DeviceError
from drivers.ni.daqmx import Ni9203Driver, NiDaqmxDriver
from drivers.registry import HardwareBackend, driver_class
from kilnd.config import load_config
from kilnd.io import scaling
from kilnd.runtime.backends import BackendError
from kilnd.signals.points import Point
from sim_hardware.bench import free_port, isolated_bench_config
from sim_hardware.emulators.daqmx_grpc import DaqmxGrpcEmulator, Ni9263
from sim_hardware.emulators.faults import Faults
from sim_hardware.wiring import WallClockKiln

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty

ROOT = Path(__file__).resolve().parents[1]
NI_DRIVE = ROOT / "config" / "bench-ni-drive.toml"
GOOD, BAD = scaling.GOOD, scaling.BAD
MODULE = "cDAQ1Mod2"
CPR = 8192


@pytest.fixture(scope="module")
def cfg():
    return load_config(NI_DRIVE)


@pytest.fixture
def kiln(cfg) -> WallClockKiln:
    """A fresh plant per test: the motor at rest, no command."""
    return WallClockKiln.from_config(cfg, seed=1)


@pytest.fixture
def faults() -> Faults:
    return Faults()


@pytest.fixture
def emulator(kiln, faults, free_tcp_port):
    emu = DaqmxGrpcEmulator(kiln, "ni_drive", module=MODULE, port=free_tcp_port, faults=faults)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def channel(emulator):
    ch = grpc.insecure_channel(emulator.endpoint)
    yield ch
    ch.close()


@pytest.fixture
def tasks(channel):
    """Real nidaqmx Tasks over gRPC on the emulator, made on demand and closed after the test."""
    made = []

    def make():
        made.append(nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(channel, "")))
        return made[-1]

    yield make
    for t in made:
        t.close()


def points(cfg) -> tuple[list[Point], list[Point]]:
    ins, outs = cfg.drive_points()
    return [p for p in ins if p.device == "ni_drive"], [p for p in outs if p.device == "ni_drive"]


def driver(cfg, emulator, timeout_s: float = 0.2) -> NiDaqmxDriver:
    settings = cfg.devices["ni_drive"].model_copy(update={"grpc_address": emulator.endpoint, "timeout_s": timeout_s})
    return NiDaqmxDriver("ni_drive", settings, *points(cfg))


# -- (1) the real client: AO to the drive's command, the counter from the motor's encoder -----------
def test_real_client_ao_write_reaches_the_drive_command(kiln, emulator, tasks):
    task = tasks()
    ch = task.ao_channels.add_ao_voltage_chan(f"{MODULE}/ao0", min_val=-10.0, max_val=10.0)
    assert (ch.ao_min, ch.ao_max, ch.ao_dac_rng_low, ch.ao_dac_rng_high) == (-10.0, 10.0, -10.0, 10.0)
    sink = kiln.wiring.sink("ni_drive", "ao0")
    assert sink.point.signal == "drive/command"
    task.start()
    writer = AnalogSingleChannelWriter(task.out_stream, auto_start=False)
    emulator.calls.clear()
    for volts in (3.0, -7.123456, 0.0):
        writer.write_one_sample(volts)
        out = Ni9263.convert(volts)  # the 16-bit DAC's output: within half an LSB, on the grid
        lsb = 20.0 / 65536
        assert abs(out - volts) <= lsb / 2 and (out + 10.0) / lsb == pytest.approx(round((out + 10.0) / lsb))
        # bench-ni-drive: +-10 V is +-5 A of armature current reference
        assert kiln.wiring.drive.command == pytest.approx(out / 10.0 * 5.0, abs=1e-12)
    assert dict(emulator.calls) == {"WriteAnalogScalarF64": 3}  # one RPC per write


def test_real_client_counter_advances_as_the_motor_turns(kiln, emulator, tasks):
    ao, ci = tasks(), tasks()
    ao.ao_channels.add_ao_voltage_chan(f"{MODULE}/ao0")
    enc = ci.ci_channels.add_ci_ang_encoder_chan(
        f"{MODULE}/ctr0", decoding_type=EncoderType.X_4, units=AngleUnits.TICKS, pulses_per_rev=CPR // 4
    )
    assert enc.ci_encoder_decoding_type == EncoderType.X_4 and enc.ci_ang_encoder_pulses_per_rev == 2048
    ci.start()
    # The plant advances only when a request syncs it, so this is its count at the start.
    plant = kiln.wiring.drive.plant
    start = plant.encoder_count(CPR)
    reader = CounterReader(ci.in_stream)
    assert abs(reader.read_one_sample_uint32() - 0) < 5  # no command: at rest (it may rock a little)
    ao.write(4.0)  # 2 A: the motor accelerates
    emulator.calls.clear()
    last = 0
    for _ in range(5):
        time.sleep(0.05)
        count = reader.read_one_sample_uint32()
        # The emulator synced the plant to this read; it has not moved since.
        assert count == plant.encoder_count(CPR) - start
        assert count > last
        last = count
    assert dict(emulator.calls) == {"ReadCounterScalarU32": 5}  # one RPC per read
    assert ci.read() >= last  # the one-off F64 read (ticks) sees the same count


def test_real_client_negative_count_is_a_twos_complement_u32(kiln, emulator, tasks):
    ci = tasks()
    ci.ci_channels.add_ci_ang_encoder_chan(
        f"{MODULE}/ctr0", units=AngleUnits.TICKS, pulses_per_rev=2048, initial_angle=-100.0
    )
    ci.start()
    plant = kiln.wiring.drive.plant
    start = plant.encoder_count(CPR)
    raw = CounterReader(ci.in_stream).read_one_sample_uint32()
    assert raw == (-100 + plant.encoder_count(CPR) - start) % (1 << 32) and raw > 1 << 31


@pytest.mark.parametrize(
    "kwargs, code",
    [
        ({"min_val": -10.0, "max_val": 12.0}, -200077),  # beyond the 9263's +-10 V
        ({"min_val": -10.5, "max_val": 10.0}, -200077),
        ({"min_val": 5.0, "max_val": -5.0}, -200082),
    ],
)
def test_unsupported_ao_range_is_a_daqmx_error(tasks, kwargs, code):
    task = tasks()
    with pytest.raises(nidaqmx.DaqError) as err:
        task.ao_channels.add_ao_voltage_chan(f"{MODULE}/ao0", **kwargs)
    assert err.value.error_code == code
    assert task.number_of_channels == 0


def test_other_daqmx_errors(kiln, tasks):
    ao = tasks()
    ao.ao_channels.add_ao_voltage_chan(f"{MODULE}/ao0", min_val=-5.0, max_val=5.0)
    with pytest.raises(nidaqmx.DaqError) as err:
        ao.write(6.0)  # beyond the channel's max: refused, nothing written
    assert err.value.error_code == -200561 and kiln.wiring.drive.command == 0.0
    with pytest.raises(nidaqmx.DaqError) as err:
        ao.ci_channels.add_ci_ang_encoder_chan(f"{MODULE}/ctr0")  # one channel type per task
    assert err.value.error_code == -200559
    for add, code in [
        (lambda t: t.ao_channels.add_ao_voltage_chan(f"{MODULE}/ao4"), -200170),
        (lambda t: t.ai_channels.add_ai_current_chan(f"{MODULE}/ai0"), -200170),
        (lambda t: t.ci_channels.add_ci_ang_encoder_chan("cDAQ1Mod7/ctr0"), -200220),
    ]:
        with pytest.raises(nidaqmx.DaqError) as err:
            add(tasks())
        assert err.value.error_code == code


def test_emulator_checks_the_wiring(kiln):
    with pytest.raises(ValueError):
        DaqmxGrpcEmulator(kiln, "t7", model="ni-daqmx")  # thermocouples are no 9263/9401 channels
    with pytest.raises(ValueError):
        DaqmxGrpcEmulator(kiln, "ni", model="ni-daqmx")  # current loops


# -- (2) the driver -----------------------------------------------------------------------------------
def test_driver_closes_the_wire_path_one_rpc_each_way(kiln, emulator, cfg):
    drv = driver(cfg, emulator)
    drv.open()
    try:
        plant = kiln.wiring.drive.plant
        start = plant.encoder_count(CPR)  # the plant syncs on requests only: the count at open()
        values, quality = [0.0], [BAD]
        drv.read(values, quality)
        assert values[0] == plant.encoder_count(CPR) - start and quality == [GOOD]
        assert abs(values[0]) < 5  # no command: at rest (it may rock a little)
        emulator.calls.clear()
        n = 20
        t0 = time.perf_counter()
        for _ in range(n):
            drv.write([2.0])  # 2 A -> 4 V
            assert kiln.wiring.drive.command == pytest.approx(2.0, abs=1e-3)
            time.sleep(0.01)
            drv.read(values, quality)
            assert values[0] == plant.encoder_count(CPR) - start and quality == [GOOD]
        per_cycle = (time.perf_counter() - t0) / n - 0.01
        assert values[0] > 100
        assert dict(emulator.calls) == {"WriteAnalogScalarF64": n, "ReadCounterScalarU32": n}
        print(f"\nNiDaqmxDriver: 1 RPC read + 1 RPC write, {per_cycle * 1e3:.2f} ms a cycle on loopback")
        drv.write([-9.0])  # clamped by the output scaling to -10 V, i.e. -5 A
        assert kiln.wiring.drive.command == pytest.approx(-5.0)
        drv.write([float("nan")])  # NaN: the zero command
        assert kiln.wiring.drive.command == 0.0
    finally:
        drv.close()
    drv.close()  # idempotent


def test_driver_writes_several_outputs_in_one_rpc(kiln, emulator, cfg):
    _, outs = points(cfg)
    spare = Point(
        "spare/ao1", "analog_out", "ni_drive", "ao1", "V", {"full_scale": 10.0, "full_scale_v": 10.0, "zero_v": 0.0}
    )
    settings = cfg.devices["ni_drive"].model_copy(update={"grpc_address": emulator.endpoint})
    drv = NiDaqmxDriver("ni_drive", settings, [], outs + [spare])
    drv.open()
    try:
        emulator.calls.clear()
        drv.write([-1.5, 7.0])
        assert dict(emulator.calls) == {"WriteAnalogF64": 1}
        assert kiln.wiring.drive.command == pytest.approx(-1.5, abs=1e-3)  # ao0; ao1 is unwired
        drv.read([], [])  # no encoders: nothing to ask
        assert dict(emulator.calls) == {"WriteAnalogF64": 1}
    finally:
        drv.close()


def test_driver_reads_a_negative_count_signed(kiln, emulator, cfg):
    drv = driver(cfg, emulator)
    drv.open()
    try:
        drv.write([-2.5])  # reverse
        values, quality = [0.0], [BAD]
        assert wait_until(lambda: (drv.read(values, quality), values[0] < -50)[1], 3.0, poll=0.02)
        assert quality == [GOOD]
    finally:
        drv.close()


def test_driver_counter_on_its_own_module(cfg, free_tcp_port):
    # The 9401 in another slot than the 9263: the channel names its module.
    d = cfg.drive
    cfg2 = cfg.model_copy(
        update={"drive": d.model_copy(update={"encoder": d.encoder.model_copy(update={"channel": "cDAQ1Mod3/ctr0"})})}
    )
    kiln = WallClockKiln.from_config(cfg2, seed=1)
    with DaqmxGrpcEmulator(kiln, "ni_drive", module=MODULE, port=free_tcp_port) as emu:
        drv = driver(cfg2, emu)
        drv.open()
        try:
            drv.write([2.0])
            values, quality = [0.0], [BAD]
            assert wait_until(lambda: (drv.read(values, quality), values[0] > 10)[1], 3.0, poll=0.02)
        finally:
            drv.close()


def test_driver_rejects_what_it_cannot_serve(cfg):
    s = cfg.devices["ni_drive"]
    enc = Point("drive/encoder_count", "encoder", "ni_drive", "ctr0", "count", {"counts_per_rev": 8192})
    cmd = Point(
        "drive/command", "analog_out", "ni_drive", "ao0", "A", {"full_scale": 5.0, "full_scale_v": 10.0, "zero_v": 0.0}
    )
    NiDaqmxDriver("ni_drive", s, [enc], [cmd])
    bad = [
        ([Point("drive/armature_current", "analog", "ni_drive", "AIN0", "A", {"scale": 1.0, "offset_v": 0.0})], []),
        ([Point("burner/fuel_flow", "current_4_20", "ni_drive", "ai0", "t/h", {"low": 0.0, "high": 1.0})], []),
        ([Point(enc.signal, enc.kind, enc.device, "DIO0", "count", enc.params)], []),
        ([Point(enc.signal, enc.kind, enc.device, "ctr0", "count", {"counts_per_rev": 8190})], []),
        ([], [Point(cmd.signal, cmd.kind, cmd.device, "DAC0", "A", cmd.params)]),
        ([], [Point(cmd.signal, cmd.kind, cmd.device, "ao0", "A", {**cmd.params, "zero_v": 2.5})]),
    ]
    for ins, outs in bad:
        with pytest.raises(ValueError):
            NiDaqmxDriver("ni_drive", s, ins, outs)


def test_registry_dispatches_on_the_model(cfg):
    assert driver_class("nidaqmx", "ni-daqmx") is NiDaqmxDriver
    assert driver_class("nidaqmx", "ni-9203") is Ni9203Driver
    backend = HardwareBackend(cfg)
    ins, outs = cfg.drive_points()
    hw = backend.hardware("drive", ins, outs)
    assert isinstance(hw.slots["ni_drive"].driver, NiDaqmxDriver)
    # The base file's T7 command (zero_v = 2.5) on +-10 V would leave the range: refused.
    d = cfg.drive
    cfg2 = cfg.model_copy(
        update={"drive": d.model_copy(update={"command": d.command.model_copy(update={"zero_v": 2.5})})}
    )
    with pytest.raises(BackendError, match="ni_drive"):
        HardwareBackend(cfg2).hardware("drive", *cfg2.drive_points())


def test_local_driver_without_native_library_is_a_device_error(cfg):
    drv = NiDaqmxDriver("ni_drive", cfg.devices["ni_drive"].model_copy(update={"grpc_address": None}), *points(cfg))
    with pytest.raises(DeviceError):
        drv.open()
    with pytest.raises(DeviceError, match="not open"):
        drv.read([0.0], [BAD])
    drv.close()


# -- (3) faults -------------------------------------------------------------------------------------
def test_silent_server_gives_device_error_within_timeout(cfg, emulator, faults):
    timeout_s = 0.2
    drv = driver(cfg, emulator, timeout_s)
    drv.open()
    values, quality = [0.0], [BAD]
    faults.mode = "silent"
    for call in (lambda: drv.read(values, quality), lambda: drv.write([1.0])):
        t0 = time.perf_counter()
        with pytest.raises(DeviceError, match="DEADLINE_EXCEEDED"):
            call()
        assert timeout_s <= time.perf_counter() - t0 < timeout_s + 0.25
    t0 = time.perf_counter()
    drv.close()  # two ClearTasks unanswered: bounded by the deadline, never raises
    assert time.perf_counter() - t0 < 2 * timeout_s + 0.3
    with pytest.raises(DeviceError):
        drv.open()
    faults.mode = "ok"
    drv.open()
    drv.read(values, quality)
    assert quality == [GOOD]
    drv.close()


def test_error_mode_gives_device_error_with_daqmx_code(cfg, emulator, faults):
    drv = driver(cfg, emulator)
    drv.open()
    faults.mode = "error"
    with pytest.raises(DeviceError, match="-201003"):
        drv.read([0.0], [BAD])
    with pytest.raises(DeviceError, match="-201003"):
        drv.write([0.0])
    faults.mode = "ok"
    drv.close()


def test_stopped_server_then_restart(kiln, cfg, emulator):
    drv = driver(cfg, emulator, timeout_s=0.2)
    drv.open()
    drv.write([2.0])
    values, quality = [0.0], [BAD]
    assert wait_until(lambda: (drv.read(values, quality), values[0] > 100)[1], 3.0, poll=0.02)
    endpoint = emulator.endpoint
    emulator.stop()
    t0 = time.perf_counter()
    with pytest.raises(DeviceError, match="UNAVAILABLE"):
        drv.read(values, quality)
    with pytest.raises(DeviceError, match="UNAVAILABLE"):
        drv.write([2.0])
    with pytest.raises(DeviceError):
        drv.open()
    assert time.perf_counter() - t0 < 1.0
    assert kiln.wiring.drive.command == pytest.approx(2.0, abs=1e-3)  # the output holds
    assert emulator.start() == endpoint
    drv.open()  # a restarted device server: new tasks, the count starts again from 0
    start = kiln.wiring.drive.plant.encoder_count(CPR)
    drv.read(values, quality)
    assert quality == [GOOD] and values[0] == kiln.wiring.drive.plant.encoder_count(CPR) - start
    drv.close()


# -- (4) end to end: the daemon's drive loop closed through DAQmx ---------------------------------------
def test_daemon_closes_the_drive_loop_through_daqmx(tmp_path, key_prefix):
    zport = free_port()
    # The NI module is reopened through a Python gRPC emulator on the same (loaded) CPU, which
    # can take longer than the default 0.5 s; the unplug below lasts seconds either way.
    cfg = isolated_bench_config(tmp_path, key_prefix, zport, "[drive.safe_state]\nstale_s = 2.0\n", base=NI_DRIVE)
    sim = Proc(kilnd_args("sim-hardware", str(cfg)), stdin=True)
    daemon = None
    session = sub = None
    try:
        assert sim.expect("ni_drive nidaqmx 127.0.0.1:", 30)
        sim.expect("ready", 30)
        daemon = Proc(kilnd_args("run", str(cfg), "--duration", "60"))
        session, sub, latest, history = subscribe(f"tcp/127.0.0.1:{zport}", f"{key_prefix}/**")
        speed, ref = f"{key_prefix}/drive/speed", f"{key_prefix}/drive/speed_ref"

        def settled():
            # Over the last 2 s: good, the mean on the reference, no sample far off.
            h = history.get(speed, [])
            recent = [p for t, p in h if t > time.monotonic() - 2.0]
            target = latest.get(ref, {}).get("value")
            return (
                target
                and len(recent) > 10
                and all(p["quality"] == "good" for p in recent)
                and abs(sum(p["value"] for p in recent) / len(recent) - target) < 0.02 * target
                and all(abs(p["value"] - target) < 0.1 * target for p in recent)
            )

        assert wait_until(settled, 30.0), history.get(speed, [])[-5:]
        assert latest[ref]["value"] == pytest.approx(1.9), (
            latest.get(f"{key_prefix}/status/drive"),
            daemon.lines[-15:],
        )  # lab-kiln's speed_ref_rpm
        assert latest[f"{key_prefix}/drive/command"]["quality"] == "good"
        assert wait_until(lambda: latest.get(f"{key_prefix}/status/devices/drive", {}).get("ok") is True, 5.0)

        # Unplug the NI drive device: the speed goes bad and the drive enters its safe state
        # (blind: it coasts). Plugged back in, the loop closes again and the hot kiln creeps
        # until an operator puts it back in auto.
        status = f"{key_prefix}/status/drive"
        sim.send("stop ni_drive")
        sim.expect("ok ni_drive stopped", 5)
        assert wait_until(lambda: latest[speed]["quality"] == "bad", 5.0)
        assert wait_until(lambda: latest.get(status, {}).get("safe_state") == "encoder bad", 5.0)
        sim.send("start ni_drive")
        sim.expect("ok ni_drive", 5)
        assert wait_until(lambda: latest[speed]["quality"] == "good", 10.0)
        assert wait_until(
            lambda: latest[status]["mode"] == "creep" and latest[ref]["value"] == pytest.approx(0.3), 15.0
        )
        assert latest[status]["safe_state"] == "encoder bad"  # latched
        reply = None
        for _ in range(20):  # the daemon's queryable answers once it is reachable
            replies = [
                r.ok
                for r in session.get(
                    f"{key_prefix}/cmd/drive/mode", payload=b'{"id": "op", "mode": "auto"}', timeout=2.0
                )
                if r.ok is not None
            ]
            if replies:
                reply = json.loads(replies[0].payload.to_bytes())
                break
        assert reply is not None and reply["accepted"] is True, reply
        assert wait_until(lambda: latest[status]["safe_state"] is None and latest[status]["mode"] == "auto", 5.0)
        assert wait_until(lambda: latest[ref]["value"] == pytest.approx(1.9), 15.0)
        assert wait_until(settled, 20.0), history.get(speed, [])[-5:]
    finally:
        if sub is not None:
            sub.undeclare()
            session.close()
        if daemon is not None:
            daemon.stop()
        sim.stop()


# -- (4) the production kiln's drive current on an NI 9215 ------------------------------------------
def test_the_drive_current_on_an_ni_9215_voltage_input(tmp_path, free_tcp_port):
    """config/production-kiln.toml has the drive's current sensor on cDAQ1Mod3/ai0 of its
    ni-daqmx device: the real client reads the sensor's volts, the driver scales them to amps in
    the same read as the encoder; a current input on that module is refused as DAQmx does."""
    pcfg = load_config(ROOT / "config" / "production-kiln.toml")
    plant = WallClockKiln.from_config(pcfg, seed=1)
    plant.wiring.drive.command = 1500.0  # A: the drive's current loop follows it
    with DaqmxGrpcEmulator(plant, "ni_drive", module="cDAQ1Mod2", port=free_tcp_port) as emu:
        ch = grpc.insecure_channel(emu.endpoint)
        task = nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(ch, ""))
        try:
            c = task.ai_channels.add_ai_voltage_chan("cDAQ1Mod3/ai0", min_val=-10.0, max_val=10.0)
            assert (c.ai_min, c.ai_max, c.ai_rng_low, c.ai_rng_high) == (-10.0, 10.0, -10.4, 10.4)
            time.sleep(0.3)
            volts = task.read()
            amps = plant.wiring.drive.plant.i_a
            assert volts * 1000.0 == pytest.approx(amps, abs=15.0)  # 1000 A/V, the sensor's noise
            with pytest.raises(nidaqmx.DaqError) as err:
                other = nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(ch, ""))
                try:
                    other.ai_channels.add_ai_current_chan("cDAQ1Mod3/ai1")
                finally:
                    other.close()
            assert err.value.error_code == -200077  # a 9215 measures volts
        finally:
            task.close()
            ch.close()
        settings = pcfg.devices["ni_drive"].model_copy(update={"grpc_address": emu.endpoint, "timeout_s": 0.5})
        ins, outs = pcfg.drive_points()
        drv = NiDaqmxDriver("ni_drive", settings, ins, outs)
        drv.open()
        try:
            values, quality = [0.0, 0.0], [BAD, BAD]
            emu.calls.clear()
            drv.read(values, quality)
            assert dict(emu.calls) == {"ReadCounterScalarU32": 1, "ReadAnalogF64": 1}
            assert quality == [GOOD, GOOD]
            assert values[1] == pytest.approx(plant.wiring.drive.plant.i_a, abs=15.0)
        finally:
            drv.close()
