"""Benchmark (not a test): the shell scanner's OPC UA path and the profile payload.

The scanner emulator (1000 points per revolution, a revolution every --lap seconds) and the
scanner driver in its composite hardware, in one process over loopback OPC UA; the loop side
polls at --poll Hz like a task would. Prints:

- the loop's read() (DeviceHardware.read with the scanner): when it takes a new revolution
  (copying 1000 points into the image) and when there is none;
- the handover latency: from the server's write of a revolution's counter to the driver's
  checked revolution being ready for the loop (one subscription notification, one Read of the
  arrays, the checks);
- the revolution checks alone (calibration, bands, hot spots, dropouts, stuck) per revolution;
- the profile payload of 1000 points: profile_payload + JSON bytes, and decode + parse_profile.

    python benchmarks/scanner_wire.py --revolutions 200 --lap 0.2 --poll 200
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from drivers.hardware import DeviceHardware
from drivers.registry import driver_class
from drivers.scanner.quality import RevolutionChecks
from kilnd.bus.encoding import decode, dumps
from kilnd.config.scanner import ScannerOpcua, scanner_points
from kilnd.io.image import IOImage
from kilnd.signals.profiles import AxialProfile, parse_profile, profile_payload
from sim_hardware.bench import free_port
from sim_hardware.emulators.scanner_opcua import ScannerOpcuaEmulator
from sim_hardware.scanner_source import StandInScanner


def _pct(xs: list[float], q: float) -> float:
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def _us(xs: list[float]) -> str:
    xs = sorted(xs)
    med, p99, top = (1e6 * statistics.median(xs), 1e6 * _pct(xs, 0.99), 1e6 * xs[-1])
    return f"median {med:7.1f} us  p99 {p99:8.1f} us  max {top:8.1f} us  (n {len(xs)})"


def _ms(xs: list[float]) -> str:
    xs = sorted(xs)
    med, p95, top = (1e3 * statistics.median(xs), 1e3 * _pct(xs, 0.95), 1e3 * xs[-1])
    return f"median {med:6.2f} ms  p95 {p95:6.2f} ms  max {top:6.2f} ms  (n {len(xs)})"


def _timed(f, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        out.append(time.perf_counter() - t0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--revolutions", type=int, default=200)
    ap.add_argument("--lap", type=float, default=0.2, help="seconds per revolution (a kiln: 15-60)")
    ap.add_argument("--poll", type=float, default=200.0, help="the loop's read rate, Hz")
    args = ap.parse_args()

    source = StandInScanner(n_points=1000, lap_s=args.lap)
    emu = ScannerOpcuaEmulator(source, port=free_port(), path="scanner", calibration=(70.0, 1.0, -1))
    written: dict[int, float] = {}
    publish = emu._publish

    async def timed_publish(server, nodes, rev, temps, counter):
        await publish(server, nodes, rev, temps, counter)
        written[counter] = time.monotonic()

    emu._publish = timed_publish  # type: ignore[method-assign]
    emu.start()
    dev = ScannerOpcua.model_validate(
        {
            "model": "scanner-opcua",
            "transport": "opcua",
            "endpoint": emu.endpoint,
            "timeout_s": 1.0,
            "calibration": {"offset_m": 70.0, "direction": -1},
            "checks": {"blocked_m": [[8.0, 9.5], [35.5, 37.0], [60.5, 62.0]]},
        }
    )
    pts = scanner_points({"scanner": dev})
    hw = DeviceHardware("thermal", pts, [], lambda n, i, o: driver_class("opcua")(n, dev, i, o), lambda n: (0.5, 5.0))
    image = IOImage(pts, [])
    prof = image.profiles["shell/profile"]
    hw.open()
    handover = hw.slots["scanner"].driver._handover
    take_s, idle_s, latency_s = [], [], []
    last = prof.revolution
    period = 1.0 / args.poll
    try:
        deadline = time.monotonic() + args.revolutions * args.lap * 3 + 10
        while len(take_s) < args.revolutions and time.monotonic() < deadline:
            t0 = time.perf_counter()
            hw.read(time.monotonic(), period, image)
            dt = time.perf_counter() - t0
            if prof.revolution != last:
                last = prof.revolution
                take_s.append(dt)
                w = written.get(last)
                if w is not None:
                    latency_s.append(handover.front.arrival - w)
            else:
                idle_s.append(dt)
            time.sleep(period)
    finally:
        hw.close()
        emu.stop()

    rev = source.revolution(time.monotonic())
    assert rev is not None
    checks = RevolutionChecks(dev.checks, dev.calibration, 1024)
    out = AxialProfile(1024)
    rng = np.random.default_rng(1)
    s = 70.0 - rev.positions_m
    k = [0]

    def assess():
        k[0] += 1
        checks.assess(s, rev.temperatures + rng.normal(0, 0.1, s.size), None, k[0], 0.0, out)

    checks_s = _timed(assess, 300)
    pos, vals, q = out.view()
    payload = [b""]

    def encode():
        payload[0] = dumps(profile_payload(pos, vals, "degC", q, 1765555200.0, 1))

    enc = _timed(encode, 300)
    print(
        f"scanner over OPC UA: {len(take_s)} revolutions of 1000 points, lap {args.lap:g} s, loop at {args.poll:g} Hz"
    )
    print(f"  loop read(), a new revolution taken : {_us(take_s)}")
    print(f"  loop read(), nothing new            : {_us(idle_s)}")
    print(f"  server write -> ready for the loop  : {_ms(latency_s)}")
    print(f"  revolution checks (client thread)   : {_us(checks_s)}")
    print(f"profile payload, 1000 points ({len(payload[0])} bytes):")
    print(f"  profile_payload + JSON              : {_us(enc)}")
    print(f"  decode + parse_profile              : {_us(_timed(lambda: parse_profile(decode(payload[0])), 300))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
