"""Benchmark (not a test): encoding an axial profile's bus payload, json.dumps against ProfileEncoder.

For 100 and 1000 points (a scanner's revolution: positions to the mm, shell temperatures with a
few dropouts, a quality per point; and the same with the values kept to every digit, as the
per-section T_I hat profile is published), µs per message of

- ``json.dumps(profile_payload(..., decimals))``: the payload's lists, then the standard encoder;
- ``ProfileEncoder.encode(...)``: what ``SignalPublisher.put_profile`` sends (the same bytes,
  checked here), with new values each message and the positions unchanged, as on a kiln.

    python benchmarks/profile_encoding.py            # --repeat 2000
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

from kilnd.signals.profiles import Decimals, ProfileEncoder, profile_payload

CASES: list[tuple[str, Decimals]] = [("shell (3, 1)", (3, 1)), ("every digit (3, None)", (3, None))]


def _inputs(n: int, k: int, rng: np.random.Generator):
    z = np.linspace(0.0, 70.0, n) + 0.0004  # a calibration off the mm grid
    v = rng.normal(250.0, 40.0, n)
    v[rng.random(n) < 0.03] = np.nan  # dust, a blocked view
    q = np.where(rng.random(n) < 0.05, 1, 0).astype(np.int8)
    return z, v, q, 1765555200.0 + 30.0 * k, k


def _median_us(fn, args_list) -> float:
    times = []
    for args in args_list:
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/profile_encoding.py")
    p.add_argument("--repeat", type=int, default=2000, help="messages per case (default 2000)")
    args = p.parse_args(argv)
    rng = np.random.default_rng(1)
    print(
        "| points | decimals (positions, values) | json.dumps(profile_payload) µs | ProfileEncoder µs | ratio | bytes |"
    )
    print("|---|---|---|---|---|---|")
    for n in (100, 1000):
        for label, dec in CASES:
            z = _inputs(n, 0, rng)[0]
            msgs = [_inputs(n, k, rng)[1:] for k in range(args.repeat)]
            enc = ProfileEncoder("degC", dec)

            def dumps(v, q, ts, rev, z=z, dec=dec):
                obj = profile_payload(z, v, "degC", q, ts, rev, dec)
                return json.dumps(obj, separators=(",", ":"), ensure_ascii=False).encode("utf-8")

            def encode(v, q, ts, rev, z=z, enc=enc):
                return enc.encode(z, v, q, ts, rev)

            for m in msgs[:20]:  # the same bytes, and warm both paths
                assert encode(*m) == dumps(*m)
            a = _median_us(dumps, msgs)
            b = _median_us(encode, msgs)
            size = len(encode(*msgs[0]))
            print(f"| {n} | {label} | {a:.0f} | {b:.0f} | {a / b:.1f} | {size} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
