"""Accuracy benchmark (not a test): the virtual sensors against the simulated plant's ground truth.

    python benchmarks/accuracy.py                       # every case, a few minutes
    python benchmarks/accuracy.py --cases speed,dropout # some of them
    python benchmarks/accuracy.py --gains tune          # the gains case with kilnd tune's choice

Cases: ``algorithms`` (below: the algorithms alone, on the plant models), and through the daemon
itself on the simulated lab kiln (``kilnd simulate``, then ``kilnd replay``; benchmarks/
accuracy_runs.py): ``dropout`` (one slice's T2/T3 lost for 30 min during a heat-up), ``gains``
(the config's gains against gains chosen from a training recording, on a held-out one) and
``speed`` (a 10 % unramped speed step at the lab's and the bench's rates).

For each algorithms scenario it prints the convergence time (from a hot start with a 30 % wrong initial
guess of T1, until the error stays inside the band, within the first constant-heat segment) and
the steady-state RMS error (over the samples at least `steady_after` past the start and past each
heat-rate step), for the RISE observers and the Kalman alternative side by side. Gains are the
ones the configs would use for that slice and sample time (docs/algorithms.md, "Gains and noise").
Case lab-gains: the shipped lab config's T1 hat on held-out recordings (derived, tuned and old
gains, the Kalman filter), which decides the method config/lab-kiln.toml uses; case
speed-design: a 10 % unramped speed step through the encoder's tracking loop at the lab and
bench rates with the PI fed the angle rate and, as before, the tracking loop's speed, with the
loop's phase margin."""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from kilnd.algorithms.drive_kalman import DriveKalman
from kilnd.algorithms.gains import OutputFilter, default_q_gains, default_t1_gains
from kilnd.algorithms.pi import PI, speed_pi_gains
from kilnd.algorithms.profile import Profile
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.slice_kalman import SliceKalman
from kilnd.algorithms.thermal_observer import HeatRateObserver, T1Observer
from kilnd.algorithms.torque_observer import LoadTorqueObserver
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.plant.drive_params import AmplifierParams, MotorParams, lab_kiln_load
from sim_hardware.plant.thermal import ThermalPlant

THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)
PHYSICAL = dict(r1=0.6186, r2=0.5786, r3=4.959e-4, c1=1.077e4, c2=2.414e4, c3=7513.0, r_air=0.2184)
RATED_TORQUE = 3.0  # N m at the motor: the lab config's full-load torque


def rc(values: dict, c2_factor: float = 1.0) -> SliceRC:
    v = dict(values)
    v["c2"] *= c2_factor
    return SliceRC.from_values([v])


def settle_time(t: np.ndarray, err: np.ndarray, band: float) -> float:
    outside = np.nonzero(np.abs(err) > band)[0]
    if len(outside) == 0:
        return 0.0
    if outside[-1] == len(err) - 1:
        return math.inf
    return float(t[outside[-1] + 1])


def thermal(slice_values, dt, noise, method, gains, hours, q_points, band, steady_after, c2_factor=1.0, seed=1):
    """Plant with the true C2; observer with the nominal model (C2 x c2_factor in the plant)."""
    model = rc(slice_values)
    plant_rc = rc(slice_values, c2_factor)
    q = Profile(q_points)
    t1, t2, t3, _ = plant_rc.steady_state(np.array([q.value(0.0)]), 25.0)
    plant = ThermalPlant(plant_rc, 25.0, np.stack([t1, t2, t3], axis=1))
    rng = np.random.default_rng(seed)
    n = int(hours * 3600 / dt)
    meas = lambda x: x + (rng.normal(0.0, noise, 1) if noise else 0.0)
    y2, y3, y4 = meas(plant.t2), meas(plant.t3), meas(plant.t4)
    guess = plant.t1 + 0.3 * (plant.t1 - 25.0)  # 30 % too hot
    if method == "rise":
        (k1, k2, tau, *wf), (k11, tau_q) = gains  # wf: our output filter on T1 hat (rad/s), if any
        o1, oq = T1Observer(model, k1, k2, tau), HeatRateObserver(model, k11, 0.0, tau_q)
        out = OutputFilter(wf[0] if wf else 0.0)
        o1.reset(guess, y2)
        out.reset(o1.t1_hat)
        oq.reset((y2 - y3) / model.r2, out.y)
    else:
        kf = SliceKalman(model, dt, max(noise, 0.01), q_heat=gains)
        kf.reset(y2, y3, y4, t1_0=guess)
    ts, e1, eq = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        t = (k + 1) * dt
        plant.step(dt, np.array([q.value(t - dt)]))
        y2, y3, y4 = meas(plant.t2), meas(plant.t3), meas(plant.t4)
        if method == "rise":
            t1_hat = out.step(o1.step(y2, y3, dt), dt)
            q_hat = oq.step(t1_hat, y2, dt)
        else:
            t1_hat, q_hat = kf.step(y2, y3, y4, dt)
        ts[k], e1[k], eq[k] = t, t1_hat[0] - plant.t1[0], q_hat[0] - q.value(t)
    first_step = q_points[1][0] if len(q_points) > 1 else ts[-1] + dt
    start = ts < first_step
    since = ts - np.array([max([p for p, _ in q_points if p <= t] + [0.0]) for t in ts])
    steady = (since >= steady_after) & (ts >= steady_after)
    return (
        settle_time(ts[start], e1[start], band),
        float(np.sqrt(np.mean(e1[steady] ** 2))),
        float(np.sqrt(np.mean(eq[steady] ** 2))),
    )


def torque(rate_hz, noise_frac, method, seconds=6.0, seed=2):
    """Lab drive in speed control; the burden steps at 2 s; the observer sees speed + noise."""
    dt = 1.0 / rate_hz
    motor = MotorParams()
    load = lab_kiln_load(burden_profile=Profile([(0.0, 3.0), (2.0, 60.0)]))
    plant = DrivePlant(motor, load, AmplifierParams(mode="current", v_max=90.0, i_max=10.0))
    j = plant.j_eq
    w_ref = 1.9 * 112 / 12 * 2 * math.pi / 60
    plant.reset(omega0=w_ref)
    kp, ki = speed_pi_gains(j, motor.k_t, min(5.0, rate_hz / 20))
    pi = PI(kp, ki, -10.0, 10.0)
    pi.reset(plant.load_torque / motor.k_t)
    rng = np.random.default_rng(seed)
    sigma = noise_frac * w_ref
    # Tuned per case, as a user would configure them: fast on a clean speed, slow on a noisy one.
    if method == "rise":
        k1, tau = (399.0, 0.01) if sigma == 0 else (39.0, 0.1)
        if rate_hz < 500 and sigma == 0:
            k1, tau = 39.0, 0.025  # g = dt (k1 + 1) stays 0.4 at 100 Hz
        obs = LoadTorqueObserver(j, k1, 0.0, tau, b_visc=motor.b)
    else:
        q_t = (0.44 if rate_hz >= 500 else 0.86) if sigma == 0 else (0.05 if rate_hz >= 500 else 0.03)
        obs = DriveKalman(j, motor.b, dt, max(sigma, 1e-3), q_t)
    obs.reset(w_ref, plant.load_torque)
    n = int(seconds * rate_hz)
    ts, err = np.empty(n), np.empty(n)
    cmd = pi.output
    for k in range(n):
        plant.step(dt, cmd)
        w = plant.omega_m + (rng.normal(0.0, sigma) if sigma else 0.0)
        cmd = pi.step(w_ref - w, dt)
        hat = obs.step(w, motor.k_t * plant.i_a, dt)
        ts[k], err[k] = (k + 1) * dt, hat - plant.load_torque
    after = ts > 2.0
    conv = settle_time(ts[after] - 2.0, err[after], 0.01 * RATED_TORQUE)
    steady = ts > 4.0
    return conv, float(np.sqrt(np.mean(err[steady] ** 2)))


def least_squares(excited: bool, seconds: float = 300.0, dt: float = 0.1):
    """Thesis slice, no noise, from a 50 % wrong guess: relative errors of C1, R1 at the end and
    whether each is reported identified."""
    from kilnd.algorithms.rc_least_squares import ThermalLeastSquares

    slice_rc = rc(THESIS)
    q = (
        (lambda t: 100.0 + 20.0 * math.sin(2 * math.pi * t / 30.0) + (15.0 if (t // 45) % 2 else 0.0))
        if excited
        else (lambda t: 100.0)
    )
    t1, t2, t3, _ = slice_rc.steady_state(np.array([q(0.0)]), 25.0)
    plant = ThermalPlant(slice_rc, 25.0, np.stack([t1, t2, t3], axis=1))
    theta_true = np.array([1 / 0.4, 1 / (4.0 * 0.4)])
    ls = ThermalLeastSquares(1, 2.0, 1.0, 1.0, 1.0, (theta_true * 1.5)[None, :])
    ls.reset(plant.t1)
    for k in range(int(seconds / dt)):
        qk = np.array([q(k * dt)])
        plant.step(dt, qk)
        ls.step(plant.t1, plant.t2, qk, dt)
    ident = ls.identified(1.0)[0]
    return abs(ls.c1_hat[0] / 0.4 - 1), abs(ls.r1_hat[0] / 4.0 - 1), bool(ident[0]), bool(ident[1])


def derived_gains(values: dict, dt: float):
    """((k1, k2, tau, filter), (k11, tau_q)) of the derived defaults for a slice at dt."""
    t1 = default_t1_gains(values["r1"] * values["c2"], dt)
    q = default_q_gains(t1, dt)
    return (
        (float(t1.k1[0]), 0.0, float(t1.tau[0]), float(t1.filter_rad_s[0])),
        (float(q.k1[0]), float(q.tau[0])),
    )


def fmt_time(s: float) -> str:
    if math.isinf(s):
        return "never"
    return f"{s:8.1f} s" if s < 120 else f"{s / 60:7.1f} min"


def algorithms() -> None:
    thesis_q = [(0.0, 100.0), (120.0, 120.0), (180.0, 90.0), (240.0, 100.0)]
    phys_q = [(0.0, 800.0), (3 * 3600.0, 600.0), (6 * 3600.0, 900.0)]
    rise_thesis_01 = ((1.0, 0.02, 2.0), (1.0, 2.0))
    rise_thesis_1 = ((0.0, 0.0, 4.0), (0.0, 4.0))
    rise_phys = derived_gains(PHYSICAL, 10.0)  # what a config without gain tables uses
    rows = []
    for label, sv, dt, hours, q, band, steady_after, rg, qh in (
        ("thesis slice, 0.1 s", THESIS, 0.1, 300 / 3600, thesis_q, 5.0, 20.0, rise_thesis_01, 0.5),
        ("thesis slice, 1 s", THESIS, 1.0, 600 / 3600, thesis_q, 5.0, 30.0, rise_thesis_1, 0.3),
        ("physical slice, 10 s", PHYSICAL, 10.0, 9.0, phys_q, 20.0, 3600.0, rise_phys, 3.0),
    ):
        for noise in (0.0, 0.5):
            for c2f in (1.0, 1.2, 0.8):
                if c2f != 1.0 and noise == 0.0:
                    continue
                name = f"{label}, noise {noise:g} degC" + ("" if c2f == 1.0 else f", plant C2 x{c2f:g}")
                r = thermal(sv, dt, noise, "rise", rg, hours, q, band, steady_after, c2f)
                k = thermal(sv, dt, noise, "kalman", qh, hours, q, band, steady_after, c2f)
                rows.append((name, band, r, k))
    print(
        "T1 hat and q hat: time to stay within the band of the truth from a 30 % wrong start, then "
        "RMS away from heat-rate steps"
    )
    print(
        f"{'scenario':52s} {'band':>6s} | {'RISE conv':>10s} {'T1 RMS':>8s} {'q RMS':>8s} |"
        f" {'Kalman conv':>11s} {'T1 RMS':>8s} {'q RMS':>8s}"
    )
    for name, band, r, k in rows:
        print(
            f"{name:52s} {band:4.0f} C | {fmt_time(r[0]):>10s} {r[1]:6.2f} C {r[2]:6.2f} W |"
            f" {fmt_time(k[0]):>11s} {k[1]:6.2f} C {k[2]:6.2f} W"
        )
    print("\nLoad torque after a burden step (band: 1 % of the 3 N m full-load torque), RMS 2 s later")
    print(f"{'scenario':52s} | {'RISE conv':>10s} {'RMS %FL':>8s} | {'Kalman conv':>11s} {'RMS %FL':>8s}")
    for rate in (1000.0, 100.0):
        for noise in (0.0, 0.01):
            r = torque(rate, noise, "rise")
            k = torque(rate, noise, "kalman")
            name = f"torque, {rate:g} Hz, speed noise {noise * 100:g} %"
            ms = lambda s: "never" if math.isinf(s) else f"{s * 1000:7.0f} ms"
            print(
                f"{name:52s} | {ms(r[0]):>10s} {100 * r[1] / RATED_TORQUE:7.2f} % |"
                f" {ms(k[0]):>11s} {100 * k[1] / RATED_TORQUE:7.2f} %"
            )
    print("\nLeast squares, thesis slice, 0.1 s, no noise, 300 s from a 50 % wrong guess")
    for excited in (True, False):
        e_c1, e_r1, id_c1, id_r1 = least_squares(excited)
        what = "excited q_w (sine + steps)" if excited else "constant q_w"
        c1 = f"C1 error {100 * e_c1:.3f} %" if id_c1 else "C1 not identified"
        r1 = f"R1 error {100 * e_r1:.3f} %" if id_r1 else "R1 not identified"
        print(f"  {what:30s} {c1:24s} {r1}")


CASES = ("algorithms", "lab-gains", "speed-design", "dropout", "gains", "speed")


def print_dropout(rows, cmd: str) -> None:
    print("\nDropout: slice 3's T2 and T3 lost for 30 min from 1.5 h into a heat-up from ambient (6 h, 1 s)")
    print(
        f"{'method':8s} | {'max good err':>12s} {'(no loss)':>9s} {'max good q err':>14s} |"
        f" {'RMS after return':>16s} {'(no loss)':>9s} {'bad for':>9s}"
    )
    for r in rows:
        print(
            f"{r.method:8s} | {r.max_good_t1:10.1f} K {r.normal_max:7.1f} K {r.max_good_q:12.0f} W |"
            f" {r.rms_after:14.2f} K {r.normal_rms:7.2f} K {fmt_time(r.bad_for):>9s}"
        )
    print(f"  recording: {cmd}; the cells of thermal/slice/3/t2, t3 emptied for 30 min; kilnd replay of each")


def print_gains(rows, cmds: list[str]) -> None:
    print(
        "\nGains from the data: T1 hat RMS over the 10 slices after 2 h, held-out recording (20-min +-30 % fuel steps)"
    )
    print(f"{'method':8s} | {'config gains':>12s} {'chosen gains':>12s} {'ratio':>6s} | chosen")
    for r in rows:
        what = "the lab config's" if r.method == "RISE" else "q_heat 3"
        print(
            f"{r.method:8s} | {r.default_rms:10.2f} C {r.chosen_rms:10.2f} C {r.default_rms / r.chosen_rms:6.2f} |"
            f" {'; '.join(r.chosen)}  (config: {what}; chosen: {r.how})"
        )
    for c in cmds:
        print(f"  {c}")


def print_speed(rows, cmds: list[str]) -> None:
    print("\nSpeed step: 1.9 -> 2.09 rpm (10 %) unramped, the drive task with its encoder estimator and PI")
    print(
        f"{'config':8s} {'rate':>8s} | {'overshoot':>9s} {'(estimate)':>10s} {'settle 10 %':>11s} {'rise 10-90':>10s}"
        f" | {'ripple before':>13s}"
    )
    for r in rows:
        print(
            f"{r.config:8s} {r.rate_hz:6.0f} Hz | {r.overshoot:7.1f} % {r.overshoot_est:8.1f} % "
            f"{r.settle_s:9.2f} s {r.rise_s:8.3f} s | {r.ripple:11.1f} %"
        )
    print("  (overshoot, settling and ripple of the true kiln speed; ripple: its largest deviation in the 2 s before)")
    for c in cmds:
        print(f"  {c}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Accuracy of the virtual sensors and of the speed loop")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)} (default: all)")
    p.add_argument("--gains", choices=("grid", "tune"), default="grid", help="how the gains case chooses its gains")
    args = p.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    t_start = time.perf_counter()
    print(f"kilnd {_commit()}, {' '.join(['benchmarks/accuracy.py', *(argv if argv is not None else sys.argv[1:])])}")
    if "algorithms" in cases:
        algorithms()
    if "lab-gains" in cases:
        lab_config_t1()
    if "speed-design" in cases:
        speed_design()
    if set(cases) - {"algorithms", "lab-gains", "speed-design"}:
        import accuracy_runs as runs

        with runs.workdir() as tmp:
            work = Path(tmp)
            if "dropout" in cases:
                print_dropout(*runs.dropout(work))
            if "gains" in cases:
                print_gains(*runs.gains(work, runs.CHOOSERS[args.gains]))
            if "speed" in cases:
                print_speed(*runs.speed_step(work))
    print(f"\n({time.perf_counter() - t_start:.0f} s)")
    return 0


def _commit() -> str:
    """The checkout's commit, + if it has uncommitted changes (figures are tied to it)."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
        )
    except OSError:
        return "(no git)"
    return head.stdout.strip() + ("+" if dirty.stdout.strip() else "") if head.returncode == 0 else "(not a checkout)"


# ---------------------------------------------------------------------------------------------
# the lab config's T1 hat: derived RISE gains, tuned ones, the Kalman filter
# ---------------------------------------------------------------------------------------------
def lab_config_t1(hours: float = 24.0) -> None:
    """The shipped lab config's slice at its 1 s period, 0.5 degC thermocouple noise, on two
    held-out recordings (fast heat: 20-min dwell, +-30 % steps, 8 % sine of 1 h; slow: 3-h dwell,
    +-15 %), T1 hat RMS after 2 h, the observers as the thermal task builds them
    (kilnd.tasks.slice_observers): the RISE observers with the derived gains and with the old
    hand-set ones, the Kalman filter with the config's settings, and both as `kilnd tune` chooses
    them from a third (training) recording: 30-min dwell, +-25 %, 10 % sine of 1.5 h."""
    from kilnd.config import load_config
    from kilnd.config.thermal import SliceKalmanSettings
    from kilnd.tasks.slice_observers import slice_observers
    from kilnd.tools.tune_thermal import rise_tables, tune_thermal
    from sim_hardware.thermal_recording import slice_recording, staircase_heat

    cfg = load_config()
    rc_all = cfg.slice_rc()
    rc = SliceRC(*(getattr(rc_all, f)[:1] for f in ("r1", "r2", "r3", "c1", "c2", "c3", "r_air")))
    dt = 1.0 / cfg.loop.thermal.rate_hz
    heats = {
        "training": staircase_heat(hours, dt, 11, rel_step=0.25, dwell_s=1800.0, sine=0.1, period_s=5400.0),
        "fast": staircase_heat(hours, dt, 23, rel_step=0.3, dwell_s=1200.0, sine=0.08, period_s=3600.0),
        "slow": staircase_heat(hours, dt, 37, rel_step=0.15, dwell_s=3 * 3600.0),
    }
    recs = {k: slice_recording(rc, q[:, None], dt, 0.5, seed=i + 1) for i, (k, q) in enumerate(heats.items())}
    one = cfg.thermal.model_copy(update={"slices": cfg.thermal.slices[:1]})
    one_cfg = cfg.model_copy(update={"thermal": one})
    tuned = tune_thermal(one_cfg, recs["training"], lambda m: None)
    assert tuned is not None
    st = tuned.slices[0]
    rise_t, _ = one.observer_gains(rc, dt)
    kalman = one.kalman or SliceKalmanSettings(q_heat=3.0)
    t1d, qd = rise_t, default_q_gains(rise_t, dt)
    from kilnd.algorithms.gains import RiseDesign

    old = RiseDesign(*(np.array([v]) for v in (-0.999, 0.0, 4000.0, 0.0)))
    old_q = RiseDesign(*(np.array([v]) for v in (-0.9995, 0.0, 8000.0, 0.0)))
    stack = lambda *ds: RiseDesign(
        *(np.concatenate([getattr(d, f) for d in ds]) for f in ("k1", "k2", "tau", "filter_rad_s"))
    )
    rise3 = stack(t1d, old, st.rise)
    q3 = stack(qd, old_q, default_q_gains(st.rise, dt))
    rc3 = SliceRC(*(np.repeat(getattr(rc, f), 3) for f in ("r1", "r2", "r3", "c1", "c2", "c3", "r_air")))
    rc2 = SliceRC(*(np.repeat(getattr(rc, f), 2) for f in ("r1", "r2", "r3", "c1", "c2", "c3", "r_air")))
    three = one.model_copy(update={"slices": one.slices * 3, "method": "rise", **rise_tables(rise3, q3)})
    sig = float(np.atleast_1d(kalman.sigma_tc_c)[0])
    q_cfg = float(np.atleast_1d(kalman.q_heat)[0])
    two = one.model_copy(
        update={
            "slices": one.slices * 2,
            "method": "kalman",
            "kalman": SliceKalmanSettings(sigma_tc_c=[sig, st.kalman_sigma], q_heat=[q_cfg, st.measured.q_heat]),
        }
    )
    print(
        f"\nLab config slice, {dt:g} s, 0.5 degC noise: T1 hat RMS after 2 h on held-out recordings "
        f"({hours:g} h); kilnd tune on the training recording measured sigma {st.measured.sigma2:.3f} degC, "
        f"q_heat {st.measured.q_heat:.3g} W^2/s"
    )
    rows = [
        ("RISE, derived gains (the config's)", rc3, three, 0),
        ("RISE, the old hand-set gains (k1 -0.999, tau 4000 s)", rc3, three, 1),
        ("RISE, tuned (kilnd tune)", rc3, three, 2),
        (f"Kalman, the config's (sigma {sig:g}, q_heat {q_cfg:g})", rc2, two, 0),
        ("Kalman, tuned (kilnd tune)", rc2, two, 1),
    ]
    results: dict[str, np.ndarray] = {}
    for name in ("fast", "slow"):
        r = recs[name]
        x = {n: np.asarray(r.values[f"thermal/slice/1/{n}"]) for n in ("t2", "t3", "t4")}
        truth = np.asarray(r.values["sim/thermal/slice/1/t1"])
        late = (r.t - r.t[0]) >= 7200.0
        for tag, rcx, th in (("rise", rc3, three), ("kalman", rc2, two)):
            obs = slice_observers(rcx, th, dt)
            m = rcx.n
            every = np.ones(m, dtype=bool)
            obs.reset({n: np.full(m, x[n][0]) for n in obs.inputs}, every)
            sq = np.zeros(m)
            for k in range(1, len(truth)):
                t1_hat, _ = obs.step({n: np.full(m, x[n][k]) for n in obs.inputs}, dt, every)
                if late[k]:
                    sq += (t1_hat - truth[k]) ** 2
            results[f"{name}/{tag}"] = np.sqrt(sq / late.sum())
    print(f"  {'observer':56s} {'fast heat':>10s} {'slow heat':>10s}")
    for label, _, th, j in rows:
        tag = "rise" if th is three else "kalman"
        print(f"  {label:56s} {results['fast/' + tag][j]:8.2f} C {results['slow/' + tag][j]:8.2f} C")


# ---------------------------------------------------------------------------------------------
# the speed loop: a 10 % unramped step through the encoder's tracking loop
# ---------------------------------------------------------------------------------------------
def speed_design() -> None:
    """DriveTask on the in-process simulated drive (lab [sim.burden]: eccentric, burden noise) at
    the lab (1 kHz) and bench (100 Hz) configs' rates: overshoot of a 10 % unramped speed step,
    when it peaks, the speed error under the eccentric load before it, and the margins, with the
    PI fed the filtered angle rate (the default) and the tracking loop's speed (the old design)."""
    import threading

    from kilnd.bus.memory import MemoryPublisher
    from kilnd.config import parse_config
    from kilnd.config.examples import example_path
    from kilnd.config.load import _read_with_extends
    from kilnd.loop.clock import VirtualClock
    from kilnd.loop.runner import TaskRunner
    from kilnd.runtime.backends import load_backend
    from kilnd.tasks.drive import DriveTask

    print("\nSpeed loop: 10 % unramped step (1.9 -> 2.09 kiln rpm) through the encoder's tracking loop")
    print(f"  {'config, feedback':32s} {'PM (d=1)':>9s} {'overshoot':>10s} {'peak at':>8s} {'eccentric err RMS':>18s}")
    for name in ("lab-kiln", "bench"):
        for feedback in ("rate", "omega"):
            data = _read_with_extends(example_path(name))
            data["backend"] = {"kind": "sim"}
            data["drive"].update(speed_ref_profile=[[0.0, 1.9], [5.0, 2.09]], speed_ramp_rpm_per_s=1000.0)
            cfg = parse_config(data)
            cfg = cfg.model_copy(update={"drive": cfg.drive.model_copy(update={"speed_feedback": feedback})})
            d_in, d_out = cfg.drive_points()
            backend = load_backend(cfg)
            task = DriveTask(cfg.drive_part(), backend.hardware("drive", d_in, d_out), MemoryPublisher())
            plant = backend.drive.plant
            clock, never = VirtualClock(), threading.Event()
            runner = TaskRunner(task, clock)
            task.start(clock.now())
            runner.begin(clock.now())
            rows = []
            while runner.deadline <= 12.0:
                clock.sleep_until(runner.deadline, never)
                runner.cycle()
                rows.append((clock.now(), plant.kiln_rpm))
            t, rpm = np.array(rows).T
            before = rpm[(t > 2.0) & (t < 5.0)]
            after = t >= 5.0
            over = (rpm[after].max() - 2.09) / (2.09 - before.mean())
            peak = t[after][int(np.argmax(rpm[after]))] - 5.0
            ecc = np.sqrt(np.mean((before / 1.9 - 1.0) ** 2))
            pm = cfg.drive.speed_loop(cfg.loop.drive.rate_hz).margins().phase_margin_deg
            label = f"{name} {cfg.loop.drive.rate_hz:g} Hz, {feedback}"
            print(f"  {label:32s} {pm:7.1f} deg {100 * over:8.1f} % {peak:7.2f} s {100 * ecc:15.3f} %")


if __name__ == "__main__":
    sys.exit(main())
