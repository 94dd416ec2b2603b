"""Per-channel simulated sensor faults (sim_hardware.sensor_faults) through every way in: the
in-process 'sim' backend under the real tasks, a Modbus TCP T7 read by the real driver, the real
nidaqmx client over gRPC, the config's [[sim.faults]], and `kilnd sim-hardware`'s control lines."""

from __future__ import annotations

import math
import os
import queue
import subprocess
import sys
import threading
import time
import tomllib

import grpc
import nidaqmx
import pytest
from conftest import wait_until

from drivers.labjack import registers as rm
from drivers.labjack.t7 import T7Driver
from drivers.modbus import framing
from drivers.modbus.client import ModbusClient
from drivers.ni.daqmx import Ni9203Driver
from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, ConfigError, load_config, parse_config
from kilnd.config.base import Device
from kilnd.io.image import IOImage
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.backends import load_backend
from kilnd.signals.quality import Quality
from kilnd.tasks.thermal import ThermalTask
from sim_hardware.bench import Bench, free_port, isolated_bench_config
from sim_hardware.emulators.daqmx_grpc import DaqmxGrpcEmulator, Ni9203
from sim_hardware.emulators.t7_modbus import T7ModbusEmulator
from sim_hardware.sensor_faults import FLOATING_INPUT_V, SensorFaultError
from sim_hardware.wiring import WallClockKiln

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
LSB_A = Ni9203.FULL_SCALE_A / 65536
ROOT = DEFAULT_CONFIG.parents[1]


def lab_data(**sim) -> dict:
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    # No pyrometer dust dropouts (they would move a loop current at random); start cold, so
    # the truth behind a frozen reading visibly moves while the burner heats the kiln.
    data["sim"].update(dropout_rate_per_h=0.0, start="ambient", **sim)
    return data


@pytest.fixture(scope="module")
def cfg():
    return parse_config(lab_data())


@pytest.fixture
def kiln(cfg):
    return WallClockKiln.from_config(cfg, seed=5)


@pytest.fixture
def t7(kiln):
    emu = T7ModbusEmulator(kiln, "t7")
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def ni(kiln, free_tcp_port):
    emu = DaqmxGrpcEmulator(kiln, "ni", host="127.0.0.1", port=free_tcp_port)
    emu.start()
    yield emu
    emu.stop()


def t7_driver(emu, points) -> T7Driver:
    host, port = emu.endpoint.rsplit(":", 1)
    settings = Device(model="labjack-t7", transport="modbus-tcp", host=host, port=int(port), timeout_s=1.0)
    drv = T7Driver("t7", settings, points, [])
    drv.open()  # configures the thermocouple extended features
    return drv


def raw_register(emu, name: str) -> bytes:
    """The register's bytes as a T7 sends them, read with a plain Modbus client."""
    host, port = emu.endpoint.rsplit(":", 1)
    c = ModbusClient(host, int(port), 1.0)
    c.connect()
    try:
        reg = rm.lookup(name)
        return bytes(c.read_holding(reg.address, reg.width))
    finally:
        c.close()


def t7_thermocouples(cfg):
    return [p for p in cfg.thermal_points() if p.device == "t7"]


# ------------------------------------------------------------------------ the table itself
def test_addressing_and_clear_errors(kiln):
    f = kiln.faults
    assert f.resolve("thermal/slice/3/t2") == ("t7", "AIN65")
    assert f.channel("ni", "ai0").signal == "pyrometer/1/temperature"
    for call, msg in [
        (lambda: f.set("t8", "AIN50", "open"), r"no simulated device 't8'.*devices: ni, t7"),
        (
            lambda: f.set("t7", "AIN200", "open"),
            r"t7 has no simulated sensor on 'AIN200' \(channels: AIN0, AIN48, AIN49",
        ),
        (lambda: f.set("t7", "AIN50", "melt"), r"unknown mode 'melt'"),
        (lambda: f.set("t7", "AIN50", "current", 2.0), r"'current' is for 4-20 mA loops"),
        (lambda: f.set("ni", "ai0", "current", 40.0), r"outside 0..30 mA"),
        (lambda: f.set("ni", "ai0", "value", math.nan), r"finite value"),
        (lambda: f.set("ni", "ai0", "offset"), r"needs a value"),
        (lambda: f.set("t7", "AIN50", "freeze", 1.0), r"takes no value"),
        (lambda: f.set_signal("thermal/slice/99/t2", "open"), r"no simulated sensor carries"),
        (lambda: f.schedule("t7", "AIN50", "open", at_s=5.0, until_s=5.0), r"window .* is empty"),
    ]:
        with pytest.raises(SensorFaultError, match=msg):
            call()
    assert f.active() == {}
    f.set("t7", "AIN50", "offset", 5.0)
    f.schedule("t7", "AIN50", "clear", at_s=10.0)
    assert "t7 AIN50 (thermal/slice/1/t3): offset 5, clear @10..s" == f.describe()
    f.set("t7", "AIN50", "clear")  # clear removes set and scheduled faults alike
    assert f.active() == {} and f.describe() == "no sensor faults"


# --------------------------------------------------------------------- Modbus TCP, a T7
def test_open_thermocouple_reads_minus_9999_over_modbus_and_bad_through_the_driver(t7, kiln, cfg):
    points = t7_thermocouples(cfg)
    i = next(k for k, p in enumerate(points) if p.channel == "AIN50")
    drv = t7_driver(t7, points)
    values, quality = [math.nan] * len(points), [BAD] * len(points)
    try:
        drv.read(values, quality)
        assert set(quality) == {GOOD}
        kiln.faults.set("t7", "AIN50", "open")
        assert framing.decode_value("FLOAT32", raw_register(t7, "AIN50_EF_READ_A")) == -9999.0
        drv.read(values, quality)
        assert quality[i] == BAD and math.isnan(values[i])
        assert all(q == GOOD for k, q in enumerate(quality) if k != i)  # only that channel
        kiln.faults.set("t7", "AIN50", "value", 3000.0)  # out of any physical range, still "good"
        drv.read(values, quality)
        assert quality[i] == GOOD and values[i] == pytest.approx(3000.0, abs=1e-3)
        truth = float(kiln.wiring.temps["t3"][0])
        kiln.faults.set("t7", "AIN50", "offset", -400.0)
        drv.read(values, quality)
        assert values[i] == pytest.approx(float(kiln.wiring.temps["t3"][0]) - 400.0, abs=3.0)
        assert abs(values[i] - truth) > 390.0
        kiln.faults.set("t7", "AIN50", "clear")
        drv.read(values, quality)
        assert quality[i] == GOOD and values[i] == pytest.approx(float(kiln.wiring.temps["t3"][0]), abs=3.0)
    finally:
        drv.close()


def test_frozen_thermocouple_is_bit_identical_over_modbus_while_the_truth_moves(t7, kiln, cfg):
    t7_driver(t7, t7_thermocouples(cfg)).close()  # configure the extended features
    kiln.faults.set_signal("thermal/slice/2/t1", "freeze")  # AIN52
    assert kiln.faults.resolve("thermal/slice/2/t1") == ("t7", "AIN52")
    truth0 = float(kiln.wiring.temps["t1"][1])
    frozen, live = set(), set()
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline or float(kiln.wiring.temps["t1"][1]) == truth0:
        frozen.add(raw_register(t7, "AIN52_EF_READ_A"))
        live.add(raw_register(t7, "AIN53_EF_READ_A"))
        time.sleep(0.05)
    assert float(kiln.wiring.temps["t1"][1]) != truth0  # the kiln heats up underneath
    assert len(frozen) == 1  # the very same four bytes every time
    assert len(live) > 5  # a live neighbour's reading changes (noise), so the test can tell
    assert framing.decode_value("FLOAT32", frozen.pop()) == pytest.approx(truth0, abs=3.0)


# ---------------------------------------------------------------- nidaqmx over gRPC, an NI 9203
def test_forced_loop_currents_through_the_real_nidaqmx_client(ni, kiln):
    channel = grpc.insecure_channel(ni.endpoint)
    task = nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(channel, ""))
    try:
        task.ai_channels.add_ai_current_chan("cDAQ1Mod1/ai0:3", min_val=0.0, max_val=0.02)
        kiln.faults.set("ni", "ai0", "current", 2.0)  # NE 43 downscale failure
        kiln.faults.set("ni", "ai1", "open")  # a broken wire
        a0, a1, _, _ = task.read()
        assert abs(a0 - 0.002) <= LSB_A and a1 == 0.0
        kiln.faults.set("ni", "ai0", "current", 22.0)  # upscale: the 9203 reads up to ~21.5 mA
        assert task.read()[0] == pytest.approx(Ni9203.FULL_SCALE_A - LSB_A)
        kiln.faults.set("ni", "ai3", "freeze")  # the air flow transmitter
        reads = [task.read() for _ in range(20)]
        frozen, live = {r[3] for r in reads}, {r[2] for r in reads}
        assert len(frozen) == 1 and 0.004 < frozen.pop() < 0.020
        assert len(live) > 1  # the fuel flow's loop is noisy (0.005 mA, ~15 LSB): it moves
        # +1 mA on the fuel loop: bracketed by reads, because the flow itself moves on the wall
        # clock (0.005 mA of noise, and the MFC's lag) while a loaded machine stalls between reads.
        before = task.read()[2] * 1000.0
        kiln.faults.set("ni", "ai2", "offset", 1.0)
        after = task.read()[2] * 1000.0
        assert after - before == pytest.approx(1.0, abs=0.15)
    finally:
        task.close()
        channel.close()
    # The kilnd driver turns the forced 2 mA into a BAD reading, and nothing else.
    kiln.faults.clear_all()
    kiln.faults.set("ni", "ai0", "current", 2.0)
    points = [p for p in kiln.wiring.cfg.thermal_points() if p.device == "ni"]
    drv = Ni9203Driver(
        "ni", Device(model="ni-9203", transport="nidaqmx", grpc_address=ni.endpoint, timeout_s=1.0), points, []
    )
    drv.open()
    try:
        values, quality = [math.nan] * len(points), [GOOD] * len(points)
        drv.read(values, quality)
        # (pyrometer 2 on a cold kiln reads under its span: saturated at 3.8 mA, uncertain)
        assert quality[0] == BAD and BAD not in quality[1:]
    finally:
        drv.close()


# -------------------------------------------------------- the in-process 'sim' backend
def run_thermal(cfg, seconds: float, setup) -> MemoryPublisher:
    backend = load_backend(cfg)
    setup(backend.faults)
    pub = MemoryPublisher(keep_history=True)
    task = ThermalTask(cfg.thermal_part(), backend.hardware("thermal", cfg.thermal_points(), []), pub)
    clock = VirtualClock()
    VirtualScheduler([TaskRunner(task, clock)], clock).run(seconds)
    return pub


def test_scheduled_faults_under_the_thermal_task_on_virtual_time(cfg):
    def setup(f):
        f.schedule("t7", "AIN49", "open", at_s=10.0)  # slice 1 T2, for good
        f.schedule("ni", "ai0", "current", 2.0, at_s=5.0, until_s=15.0)  # pyrometer 1
        f.schedule("t7", "AIN52", "freeze", at_s=3.0)  # slice 2's validation T1

    h = run_thermal(cfg, 30.0, setup).history
    q = lambda key: [s[2] for s in h[key]]
    assert q("thermal/slice/1/t2")[:10] == ["good"] * 10 and set(q("thermal/slice/1/t2")[11:]) == {"bad"}
    assert set(q("thermal/slice/3/t2")) == {"good"}  # the others are untouched
    pyro = q("pyrometer/1/temperature")
    assert set(pyro[:5]) == {"good"} and set(pyro[6:15]) == {"bad"} and set(pyro[16:]) == {"good"}
    frozen = [s[1] for s in h["thermal/slice/2/t1"][4:]]
    assert len(set(frozen)) == 1  # the same float every cycle
    assert len({s[1] for s in h["thermal/slice/3/t1"][4:]}) > 20  # a live one moves (noise)
    truth = [s[1] for s in h["sim/thermal/slice/2/t1"][4:]]
    assert truth[-1] > truth[0] + 0.1  # while the slice heats up


def test_the_daemons_backend_is_where_a_test_reaches_the_table(cfg):
    from kilnd.runtime.daemon import Daemon

    pub = MemoryPublisher(keep_history=True)
    daemon = Daemon(cfg, pub, clock=VirtualClock())
    try:
        daemon.backend.faults.set_signal("burner/air_flow", "current", 22.0)
        daemon.run(3.0)
    finally:
        daemon.close()
    assert {s[2] for s in pub.history["burner/air_flow"]} == {"bad"}  # NE 43: above 21 mA
    assert {s[2] for s in pub.history["burner/fuel_flow"]} == {"good"}


def test_drive_inputs_open_encoder_stops_and_open_lem_floats_to_the_rail(cfg):
    backend = load_backend(cfg)
    d_in, d_out = cfg.drive_points()
    hw = backend.hardware("drive", d_in, d_out)
    image = IOImage(d_in, d_out)
    enc, amps = image.index("drive/encoder_count"), image.index("drive/armature_current")
    backend.drive.plant.reset(omega0=2.0)  # the motor turns
    counts = []
    for k in range(200):
        if k == 100:
            backend.faults.set("t7", "DIO0", "open")
            backend.faults.set_signal("drive/armature_current", "open")  # LEM unplugged
        hw.read(k * 1e-3, 1e-3, image)
        counts.append(image.value[enc])
    assert counts[99] > counts[0] and len(set(counts[100:])) == 1
    # A floating T7 input sits at the rail: what the device reports is a huge, plausible-looking
    # current of good quality; telling it from a real one is the core's range check's job.
    assert image.value[amps] == pytest.approx((FLOATING_INPUT_V - 2.5) * 9.6)
    assert image.quality[amps] == GOOD


def test_config_faults_are_scheduled_and_checked():
    data = lab_data(
        faults=[
            {"signal": "thermal/slice/1/t2", "mode": "open", "at_s": 2.0},
            {"device": "ni", "channel": "ai0", "mode": "current", "value": 2.0, "at_s": 1.0, "until_s": 4.0},
        ]
    )
    cfg = parse_config(data)
    backend = load_backend(cfg)
    assert backend.faults.describe() == (
        "ni ai0 (pyrometer/1/temperature): current 2 @1..4s; t7 AIN49 (thermal/slice/1/t2): open @2..s"
    )
    for bad, msg in [
        ({"mode": "open"}, "needs signal, or device and channel"),
        ({"signal": "x", "device": "t7", "channel": "AIN1", "mode": "open"}, "not both"),
        ({"signal": "x", "mode": "offset"}, "needs a value"),
        ({"signal": "x", "mode": "open", "at_s": 5.0, "until_s": 1.0}, "must be after"),
    ]:
        with pytest.raises(ConfigError, match=rf"sim\.faults\[0\].*{msg}"):
            parse_config(lab_data(faults=[bad]))
    # A channel the config does not read is refused at load (check-config says so too).
    with pytest.raises(ConfigError, match=r"sim\.faults\[0\]\.channel: t7:AIN9 is not an input"):
        parse_config(lab_data(faults=[{"device": "t7", "channel": "AIN9", "mode": "open"}]))


# -------------------------------------------------------------------- kilnd sim-hardware
def test_bench_control_lines(tmp_path):
    bench = Bench(load_config(isolated_bench_config(tmp_path, "kilntest/x", free_port())))
    assert bench.control("sensor t7 AIN50 open") == "ok sensor t7 AIN50 (thermal/slice/1/t3) open"
    assert bench.control("sensor ni ai0 current 2.0") == "ok sensor ni ai0 (pyrometer/1/temperature) current 2"
    assert (
        bench.control("sensor thermal/slice/3/t2 offset -12.5")
        == "ok sensor t7 AIN65 (thermal/slice/3/t2) offset -12.5"
    )
    assert bench.control("sensor t7 AIN52 freeze") == "ok sensor t7 AIN52 (thermal/slice/2/t1) freeze"
    assert bench.control("sensor list").startswith("ok ni ai0 (pyrometer/1/temperature): current 2; t7 AIN50")
    assert bench.control("sensor t7 AIN50 clear") == "ok sensor t7 AIN50 (thermal/slice/1/t3) clear"
    for line, msg in [
        ("sensor", "expected: sensor DEVICE CHANNEL"),
        ("sensor t7 AIN50", "expected"),
        ("sensor t7 AIN50 value abc", "'abc' is not a number"),
        ("sensor t7 AIN50 open 1 2", "cannot parse"),
        ("sensor t7 AIN999 open", "no simulated sensor on 'AIN999'"),
        # the serial MFC answers from the plant, not through the sources
        ("sensor mfc_fuel mass_flow value 30", "no sensor faults here"),
        ("sensor burner/fuel_flow open", "`fault mfc_fuel ...` gives device faults"),
    ]:
        assert bench.control(line).startswith("error: ") and msg in bench.control(line), line
    assert bench.control("sensor clear-all") == "ok no sensor faults"
    assert bench.control("watchdog t7") == "ok t7 watchdog off, 0 expiries"
    assert bench.control("watchdog ni") == "error: ni is not an emulated T7"
    assert bench.kiln.faults.active() == {}


def test_sim_hardware_stdin_open_thermocouple_over_the_wire(tmp_path):
    cfg_path = isolated_bench_config(tmp_path, "kilntest/y", free_port())
    proc = subprocess.Popen(
        [sys.executable, "-m", "kilnd.cli", "sim-hardware", str(cfg_path)],
        cwd=ROOT,
        text=True,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x.strip()) for x in proc.stdout], daemon=True).start()

    def expect(prefix: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no line starting {prefix!r}")

    try:
        endpoint = expect("t7 modbus-tcp ").split()[2]
        expect("ready")
        host, port = endpoint.rsplit(":", 1)
        c = ModbusClient(host, int(port), 2.0)
        c.connect()
        try:
            ef = rm.lookup("AIN50_EF_INDEX")
            c.write_multiple(ef.address, framing.encode_value("UINT32", 22))  # K type
            c.write_multiple(rm.lookup("AIN50_EF_CONFIG_A").address, framing.encode_value("UINT32", 1))
            reading = rm.lookup("AIN50_EF_READ_A")
            ok = lambda: framing.decode_value("FLOAT32", c.read_holding(reading.address, 2))
            assert ok() > 0.0
            proc.stdin.write("sensor t7 AIN50 open\n")
            proc.stdin.flush()
            assert expect("ok sensor t7 AIN50") == "ok sensor t7 AIN50 (thermal/slice/1/t3) open"
            assert ok() == -9999.0
            proc.stdin.write("sensor t7 AIN50 clear\n")
            proc.stdin.flush()
            expect("ok sensor t7 AIN50")
            assert wait_until(lambda: ok() > 0.0, 5.0)
        finally:
            c.close()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
