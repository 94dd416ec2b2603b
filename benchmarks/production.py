"""Production-kiln benchmark (not a test): accuracy of the section observers against the
simulated kiln's truth, and the cost of a revolution at scale.

    python benchmarks/production.py accuracy [--hours 8] [--seed 1]   # ~2-4 min
    python benchmarks/production.py scale [--sections 200] [--dense]  # ~1 min (--dense: +20 s)

accuracy: config/production-kiln.toml's kiln, the plant four times finer than the observers'
model, for `hours` of kiln time: steady start; 1.0 h fuel +10 % (the flow controller's lag
5 min); 2.5 h coating falls off at 51-54 m (to 10 %); 3.5 h kiln speed 2.0 -> 2.5 rpm (5 min
ramp); 5.0 h fuel to 95 %; the burning zone and the coating follow fuel and speed throughout.
Three plants: the realistic scanner (noise, fixed pattern, dust, missed revolutions), a clean
scanner (none of those), and a realistic one on a plant whose shell h is 10 % above the
model's. The section task runs once per plant (its reduction, gate and quality); every
estimator then runs on the same per-revolution inputs. T_I RMS (K) from 0.5 h: open sections
(no tyre) over the run and per window, tyre sections, q RMS relative to the true q, and for
the Kalman filters the share of errors within 2 std.

scale: a 70 m kiln of `--sections` sections: the cost per revolution of the reduction (1000
scanner points), of each observer, of the whole task compute, of publishing a revolution (every
section's signals and both profiles) to a real Zenoh publisher, and of one profile message
alone; median, p99 and max in microseconds, and the Kalman filter's build time per sample time.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from kilnd.config import parse_config
from kilnd.config.sections import Sections
from kilnd.tasks.section_observers import KalmanSections, RiseSections

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "production-kiln.toml"
H = 3600.0
WINDOWS = {
    "steady 0.5-1 h": (0.5, 1.0),
    "fuel +10 % 1-2.5 h": (1.0, 2.5),
    "coating loss 2.5-3.5 h": (2.5, 3.5),
    "speed 3.5-5 h": (3.5, 5.0),
    "fuel -5 % 5-8 h": (5.0, 8.0),
}


def config(variant: str, seed: int, sections: int | None = None):
    data = tomllib.loads(CONFIG.read_text())
    sim = data["sim"]
    sim["seed"] = seed
    sim["fuel_profile"] = [[0.0, 10.0], [1.0 * H, 11.0], [5.0 * H, 9.5]]
    sim["mfc_time_constant_s"] = 300.0
    sim["kiln"]["coating_loss"] = [{"at_s": 2.5 * H, "from_m": 51.0, "to_m": 54.0, "fraction": 0.1}]
    if variant == "clean":
        sim["kiln"]["scanner"] = {
            "noise_c": 0.0,
            "pattern_c": 0.0,
            "dust_per_revolution": 0.0,
            "missed_per_revolution": 0.0,
        }
    if variant == "h +10 %":
        sim["kiln"]["h_factor"] = 1.1
    if sections is not None:
        s = data["sections"]
        s["count"] = sections
        # the lining change must be a section edge: move it to the nearest one
        edge = round(37.5 / (70.0 / sections)) * 70.0 / sections
        zones = s["geometry"]["zones"]
        zones[0]["to_m"] = zones[1]["from_m"] = edge
    return parse_config(data)


SPEED = [(0.0, 2.0), (3.5 * H, 2.0), (3.5 * H + 300.0, 2.5), (1e9, 2.5)]


def estimators(rc, s: Sections, dt: float, measured: np.ndarray) -> dict:
    out = {}
    for w in (1e-4, 2e-4, 5e-4):
        k1, tau = 2 * w - 1, 2 / w
        cfg = s.model_copy(
            update={
                "ti_observer": s.ti_observer.model_copy(update={"k1": k1, "tau_s": tau}),
                "q_observer": s.q_observer.model_copy(update={"k1": w - 1, "tau_s": 4 / w}),
            }
        )
        out[f"RISE w={w:g}"] = lambda cfg=cfg: RiseSections(rc, cfg)
    for lining in ("face", "tnet"):
        for change in (4000.0, 8000.0, 20000.0):
            kal = s.kalman.model_copy(update={"lining": lining, "q_change_w_per_m": change})
            cfg = s.model_copy(update={"kalman": kal})
            out[f"Kalman {lining}, {change / 1000:g} kW/m/h"] = lambda cfg=cfg: KalmanSections(rc, cfg, dt, measured)
    return out


class QuasiSteady:
    """The static inversion T_I = T_s + R_1 q, q = (T_s - T_A)/R_2 - axial: a baseline."""

    ti_std = None

    def __init__(self, rc) -> None:
        self.rc = rc

    def reset(self, ts, ambient):
        self.ti_hat, self.q_hat = self.rc.quasi_steady(ts, ambient)

    def step(self, ts, ambient, dt, valid):
        self.reset(ts, ambient)


def accuracy(args) -> None:
    from sim_hardware.production_run import replay, run_sections

    print(f"# production kiln accuracy: {args.hours:g} h of kiln time, seed {args.seed}\n")
    for variant in ("realistic scanner", "clean", "h +10 %"):
        cfg = config(variant, args.seed)
        t0 = time.perf_counter()
        rec = run_sections(cfg, args.hours, SPEED)
        a = rec.arrays()
        task = rec.task
        assert task is not None
        th = a["t"] / H
        keep = th >= 0.5
        tyre = task.tyre
        print(
            f"## {variant}: {len(th)} revolutions, {task.missed} missed, {task.gate.rejected} section means "
            f"held back by the gate, {rec.backend.kiln.scanner.dust_clouds} dust clouds; "
            f"true T_I {np.min(a['ti_true']):.0f}-{np.max(a['ti_true']):.0f} degC "
            f"(plant + task {time.perf_counter() - t0:.0f} s)\n"
        )
        head = "| estimator | open, whole run | tyre sections | " + " | ".join(WINDOWS) + " | q RMS / q | in 2 std |"
        print(head)
        print("|" + "---|" * (head.count("|") - 1))
        est = {"quasi-steady inversion": lambda: QuasiSteady(cfg.section_rc())}
        dt = cfg.sections.nominal_revolution_s(cfg.drive.speed_ref_rpm)
        est.update(estimators(cfg.section_rc(), cfg.sections, dt, task.measured))
        per_section = {}
        for name, make in est.items():
            ti, q, std = replay(rec, make())
            err = ti - a["ti_true"]
            rms_open = math.sqrt(np.mean(err[keep][:, ~tyre] ** 2))
            rms_tyre = math.sqrt(np.mean(err[keep][:, tyre] ** 2)) if tyre.any() else math.nan
            win = []
            for lo, hi in WINDOWS.values():
                sel = (th >= lo) & (th < hi)
                win.append(math.sqrt(np.mean(err[sel][:, ~tyre] ** 2)) if sel.any() else math.nan)
            qe = (q - a["q_true"])[keep][:, ~tyre]
            q_rel = math.sqrt(np.mean(qe**2)) / float(np.mean(a["q_true"][keep][:, ~tyre]))
            cover = (
                f"{np.mean(np.abs(err[keep][:, ~tyre]) <= 2 * std[keep][:, ~tyre]) * 100:.0f} %"
                if np.isfinite(std).all()
                else "-"
            )
            cells = " | ".join(f"{x:.1f}" for x in win)
            print(f"| {name} | {rms_open:.1f} | {rms_tyre:.1f} | {cells} | {q_rel * 100:.0f} % | {cover} |")
            per_section[name] = np.sqrt(np.mean(err[keep] ** 2, axis=0))
        if variant != "h +10 %":
            lag(a, th, rec, est)
        print("\nT_I RMS per section (K), sections 1..N from the inlet ([..] = tyre section):\n")
        print("```")
        for name in ("RISE w=0.0002", "Kalman face, 8 kW/m/h", "Kalman tnet, 8 kW/m/h"):
            cells = " ".join(f"[{x:.0f}]" if tyre[i] else f"{x:.0f}" for i, x in enumerate(per_section[name]))
            print(f"{name:24s} {cells}")
        print("```\n")


def lag(a, th, rec, est) -> None:
    """What the coating loss at 2.5 h does to the section that loses the most, and how much of
    it each estimator shows 1 h and 3 h later."""
    from sim_hardware.production_run import replay

    before = int(np.searchsorted(th, 2.5, side="left")) - 1
    later = {x: int(np.searchsorted(th, 2.5 + x)) for x in (1 / 6, 1.0, 3.0)}
    i = int(np.argmax(a["ti_true"][later[1 / 6]] - a["ti_true"][before]))
    rise = a["ti_true"][:, i] - a["ti_true"][before, i]
    shell = a["ts_true"][:, i] - a["ts_true"][before, i]
    print(
        f"\nCoating loss, section {i + 1}: the true T_I rises {rise[later[1 / 6]]:.0f} K within 10 min; "
        f"the true shell {shell[later[1.0]]:.1f} K in 1 h, {shell[later[3.0]]:.1f} K in 3 h. Of the T_I rise "
        "the estimators show, 1 h / 3 h after:\n"
    )
    for name in ("RISE w=0.0002", "Kalman face, 8 kW/m/h", "Kalman tnet, 8 kW/m/h"):
        ti, _, _ = replay(rec, est[name]())
        shown = [(ti[later[x], i] - ti[before, i]) / rise[later[x]] * 100 for x in (1.0, 3.0)]
        print(f"- {name}: {shown[0]:.0f} % / {shown[1]:.0f} %")


def _stats(xs) -> str:
    us = np.array(xs) * 1e6
    return f"{np.median(us):.0f} | {np.percentile(us, 99):.0f} | {us.max():.0f}"


def scale(args) -> None:
    from kilnd.algorithms.scan_reduction import ScanGate, reduce_profile
    from kilnd.bus.encoding import dumps
    from kilnd.signals.profiles import ProfileEncoder, profile_payload
    from kilnd.tasks.sections import SHELL_DECIMALS, SectionTask
    from sim_hardware.production import ProductionBackend

    n = args.sections
    cfg = config("realistic scanner", 1, sections=n)
    s = cfg.sections
    rc = cfg.section_rc()
    dt = 30.0
    measured = s.blocked_fraction() < 0.999
    t0 = time.perf_counter()
    kal = KalmanSections(rc, s, dt, measured)
    build = (time.perf_counter() - t0) / 3  # nominal, 2x and 3x dt
    rise = RiseSections(rc, s)
    backend = ProductionBackend(cfg, speed_profile=[(0.0, 2.0)])
    kiln = backend.kiln
    part = cfg.sections_part()
    # Real zenoh publisher on an isolated peer session (no listener, no scouting).
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import open_session
    from kilnd.config.zenoh import ZenohSettings

    session = open_session(ZenohSettings(mode="peer", listen=[], connect=[], multicast_scouting=False))
    pub = SignalPublisher(session, "bench/production")
    task = SectionTask(part, backend.hardware("thermal", part.inputs, []), pub)
    task.start(0.0)
    images = []
    for _ in range(args.revolutions):
        img = None
        while img is None:
            img = kiln.advance(5.0)
        images.append(img)
    prof = task.profile
    smap = task.smap
    gate = ScanGate(n, s.scanner.max_jump_c, s.scanner.persist)  # the task has its own
    t_red, t_rise, t_kal, t_kal_off, t_compute, t_pub, t_prof = [], [], [], [], [], [], []
    ts0 = None
    valid = np.ones(n, dtype=bool)
    for k, img in enumerate(images):
        prof.set(kiln.scanner.positions_m, img.mean, np.where(img.valid, 0, 2).astype(np.int8), img.counter, img.time_s)
        task.image.value[task._prof_i] = float(img.counter)
        task.image.quality[task._prof_i] = 0
        task.image.stamp[task._prof_i] = img.time_s
        pos, vals, pq = prof.view()
        smap.update(pos)
        a = time.perf_counter()
        mean, q, _ = reduce_profile(smap, vals, pq, 0.5, 3)
        gate.apply(vals, mean, q)
        t_red.append(time.perf_counter() - a)
        ts = np.where(np.isfinite(mean), mean, np.nanmean(mean))
        if ts0 is None:
            ts0 = ts
            rise.reset(ts, 25.0)
            kal.reset(ts, 25.0)
        else:
            a = time.perf_counter()
            rise.step(ts, 25.0, dt, valid)
            t_rise.append(time.perf_counter() - a)
            a = time.perf_counter()
            kal.step(ts, 25.0, dt, valid)
            (t_kal if kal.kf.at_steady_state.all() else t_kal_off).append(time.perf_counter() - a)
        a = time.perf_counter()
        task.compute(img.time_s, 1.0)
        t_compute.append(time.perf_counter() - a)
        a = time.perf_counter()
        task._publish_revolution(time.time())
        t_pub.append(time.perf_counter() - a)
        a = time.perf_counter()
        pub.put_profile(
            task._shell_profile_handle,
            task._shell_positions,
            task._shell_values,
            task._shell_quality,
            time.time(),
            k,
            SHELL_DECIMALS,
        )
        t_prof.append(time.perf_counter() - a)
    # the parts of a profile message: the payload's JSON bytes (as put_profile makes them), and
    # zenoh's put; and the same JSON by json.dumps of profile_payload, for comparison
    t_pay, t_json, t_put = [], [], []
    raw = pub._pubs[task._shell_profile_handle]
    enc = ProfileEncoder("degC", SHELL_DECIMALS)
    for k in range(len(images)):
        a = time.perf_counter()
        payload = profile_payload(
            task._shell_positions, task._shell_values, "degC", task._shell_quality, 0.0, k, SHELL_DECIMALS
        )
        dumps(payload)
        b = time.perf_counter()
        data = enc.encode(task._shell_positions, task._shell_values, task._shell_quality, 0.0, k)
        c = time.perf_counter()
        raw.put(data)
        t_pay.append(b - a)
        t_json.append(c - b)
        t_put.append(time.perf_counter() - c)
    session.close()
    print(f"# {n} sections, {len(images)} revolutions of {kiln.scanner.p.points} scanner points (us)\n")
    print(f"Kalman filter build per sample time (banded, band {s.kalman.band}): {build:.2f} s\n")
    if args.dense:
        from kilnd.algorithms.section_kalman import dense_network_gain

        t0 = time.perf_counter()
        k_dense, std = dense_network_gain(rc, dt, s.kalman.sigma_ts_c, s.q_heat(), s.kalman.lining, measured)
        took = time.perf_counter() - t0
        kb = kal.kf.dense_gain()
        diff = np.abs(kb - k_dense).max() / np.abs(k_dense).max()
        sd = np.max(np.abs(kal.kf.steady_ti_std / std - 1.0))
        print(
            f"The dense network filter (one Riccati of {3 * n} states): {took:.1f} s; the banded gain "
            f"differs from it by {diff:.1e} of its largest entry, the steady T_I std by {sd:.1e} (relative)\n"
        )
    print("| step | median | p99 | max |")
    print("|---|---|---|---|")
    print(f"| reduction: 1000 points -> {n} section means + gate | {_stats(t_red)} |")
    print(f"| RISE T_I + q, {n} sections | {_stats(t_rise)} |")
    if t_kal:
        print(f"| network Kalman, steady state | {_stats(t_kal)} |")
    if t_kal_off:
        print(f"| network Kalman, sections off the steady state | {_stats(t_kal_off)} |")
    print(
        f"| the task's compute on a revolution ({s.method}: reduction, observers, quality, BZT) | {_stats(t_compute)} |"
    )
    print(f"| publish a revolution: {3 * n + 1} signals, both profiles, status (zenoh) | {_stats(t_pub)} |")
    print(f"| publish shell/profile alone ({kiln.scanner.p.points} points, zenoh) | {_stats(t_prof)} |")
    print(f"| ... of which its JSON ({len(data)} bytes, ProfileEncoder) | {_stats(t_json)} |")
    print(f"| ... of which zenoh's put | {_stats(t_put)} |")
    print(f"| (the same JSON by json.dumps of profile_payload) | {_stats(t_pay)} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/production.py")
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("accuracy")
    a.add_argument("--hours", type=float, default=8.0)
    a.add_argument("--seed", type=int, default=1)
    sc = sub.add_parser("scale")
    sc.add_argument("--sections", type=int, default=200)
    sc.add_argument("--revolutions", type=int, default=300)
    sc.add_argument("--dense", action="store_true", help="also time the exact dense network filter")
    args = p.parse_args(argv)
    (accuracy if args.what == "accuracy" else scale)(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
