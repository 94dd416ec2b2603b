"""kilnd simulate: the daemon's tasks on the simulated kiln on virtual time, written as a recording
that kilnd replay reads back to the same observer outputs; --set, --full-rate, --only."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from kilnd.config import DEFAULT_CONFIG, ConfigError, load_config, parse_config
from kilnd.config.load import read_config_data
from kilnd.config.overrides import OverrideError, apply_overrides, load_config_with, parse_override
from kilnd.tools import simulate as simulate_module
from kilnd.tools.common import ToolError
from kilnd.tools.csv_format import BAD, GOOD, read_recording
from kilnd.tools.replay import main as replay_main
from kilnd.tools.simulate import RecordingPublisher, simulate
from kilnd.tools.simulate import main as simulate_main

T0 = 1.75e9
BENCH = Path(__file__).resolve().parents[1] / "config" / "bench.toml"  # backend "hardware"
STEP = "drive.speed_ref_profile=[[0, 1.9], [2.5, 2.09]]"  # a 10 % speed step at 2.5 s


def run_cli(tmp_path, *args: str, name: str = "rec.csv") -> tuple[int, str]:
    out = tmp_path / name
    code = simulate_main([*args, "--out", str(out), "--t0", str(T0), "--no-progress"])
    return code, str(out)


def series(rec, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, v, q = rec.samples(name)
    return t - T0, v, q


# ---------------------------------------------------------------------------------------------
# --set
# ---------------------------------------------------------------------------------------------
def test_set_values_are_toml_literals_or_bare_words_at_nested_keys_and_array_entries():
    assert parse_override("drive.speed_ramp_rpm_per_s=1000").value == 1000
    assert parse_override("thermal.method=kalman").value == "kalman"
    assert parse_override('site="a kiln"').value == "a kiln"
    assert parse_override("sim.fuel_profile=[[0, 18], [3600, 25.5]]").value == [[0, 18], [3600, 25.5]]
    ov = parse_override("thermal.slices[2].heat_share=0.2")
    assert ov.path == ("thermal", "slices", 2, "heat_share") and ov.where == "thermal.slices[2].heat_share"
    cfg = load_config_with(
        None,
        [
            "drive.speed_ramp_rpm_per_s=1000",
            "thermal.method=kalman",
            "thermal.kalman.q_heat=3",  # a table the file does not have
            "sim.start=ambient",
            "thermal.slices[2].heat_share=0.2",
        ],
    )
    assert cfg.drive.speed_ramp_rpm_per_s == 1000.0
    assert cfg.thermal.method == "kalman" and cfg.thermal.kalman is not None and cfg.thermal.kalman.q_heat == 3.0
    assert cfg.sim is not None and cfg.sim.start == "ambient"
    assert [s.heat_share for s in cfg.thermal.slices[1:4]] == [0.14, 0.2, 0.15]
    # The file's data is not changed; the last of two overrides of one key wins.
    data = {"a": {"b": 1}}
    out, _ = apply_overrides(data, ["a.b=2", "a.b=3"])
    assert data == {"a": {"b": 1}} and out == {"a": {"b": 3}}


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("thermal.methd=kalman", "--set thermal.methd=kalman: thermal.methd: unknown key"),
        ("thermal.method=kalmn", "--set thermal.method=kalmn: thermal.method: Input should be 'rise' or 'kalman'"),
        ("drive.speed_ramp_rpm_per_s=-1", "drive.speed_ramp_rpm_per_s: Input should be greater than 0"),
        ("thermal.slices[10].heat_share=1", "thermal.slices[10]: no such entry (the config has 10, numbered from 0)"),
        ("thermal.t1_observer.k1=5", "--set thermal.t1_observer.k1=5: thermal.t1_observer: unstable at dt"),
        ("speed=2", "--set speed=2: speed: unknown key"),
        ("drive.speed_ramp_rpm_per_s", "expected TABLE.KEY=VALUE"),
        ("site.name=x", "site is a value, not a table"),
        ("site=a b", "'a b' is not a TOML value"),
    ],
)
def test_a_bad_set_is_a_one_line_error_naming_it_and_its_field(tmp_path, capsys, override, message):
    with pytest.raises(OverrideError) as exc:
        load_config_with(None, [override])
    assert isinstance(exc.value, ConfigError)
    code, out = run_cli(tmp_path, "--duration", "1", "--set", override)
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kilnd simulate: error: --set ") and message in err[0]
    assert not (tmp_path / "rec.csv").exists()


def test_a_mistake_in_the_file_itself_keeps_the_configs_report(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'extends = "{DEFAULT_CONFIG}"\n[drive]\nspeed_ramp_rpm_per_s = -1\n')
    code, _ = run_cli(tmp_path, str(bad), "--duration", "1", "--set", "thermal.method=rise")
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{bad}: ") and "drive.speed_ramp_rpm_per_s: Input should be greater than 0" in err


# ---------------------------------------------------------------------------------------------
# the recording
# ---------------------------------------------------------------------------------------------
def test_the_publisher_learns_its_columns_and_writes_what_was_put(tmp_path):
    notes = []
    pub = RecordingPublisher(tmp_path / "r.csv", warmup_s=1.0, on_notice=notes.append)
    a, b, c, d = (pub.declare(n) for n in ("x/10", "x/2", "k", "late"))
    pub.record_with("x/2", "x/2/raw", lambda: (7.0, BAD))
    pub.put(a, 1.5, "good", 100.0)
    pub.put(c, 3.0, "uncertain", 100.0, std=0.25)
    pub.put(b, float("nan"), "good", 100.5)  # no value: bad
    pub.put_json(c, {"not": "a signal"})
    pub.put(a, 2.5, "good", 101.0)  # past the warm-up: the header is written
    pub.put(d, 9.0, "good", 101.0)  # not seen during the warm-up
    pub.put(b, np.float64(4.0), "good", 102.0)
    pub.put(d, 9.0, "good", 102.0)
    pub.close()
    assert notes == ["late: first published after the header was written; not recorded"]
    assert pub.skipped == {"late": 2}
    text = (tmp_path / "r.csv").read_text().splitlines()
    assert text[0] == "t,k,k#quality,k#std,x/2,x/2#quality,x/2/raw,x/2/raw#quality,x/10,x/10#quality"
    rec = read_recording(tmp_path / "r.csv")
    assert rec.t.tolist() == [100.0, 100.5, 101.0, 102.0]
    assert rec.values["k"][0] == 3.0 and rec.values["k#std"][0] == 0.25
    assert rec.quality["k"].tolist() == [1, -1, -1, -1]
    assert rec.quality["x/2"].tolist() == [-1, BAD, -1, GOOD] and rec.values["x/2"][3] == 4.0
    assert rec.values["x/2/raw"][1] == 7.0 and rec.quality["x/2/raw"].tolist() == [-1, BAD, -1, BAD]
    assert rec.values["x/10"][[0, 2]].tolist() == [1.5, 2.5]


def test_an_existing_recording_is_kept_unless_forced(tmp_path, capsys):
    (tmp_path / "rec.csv").write_text("precious\n")
    code, _ = run_cli(tmp_path, "--duration", "1", "--only", "thermal")
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err == f"kilnd simulate: error: {tmp_path / 'rec.csv'} exists (--force overwrites it)"
    assert (tmp_path / "rec.csv").read_text() == "precious\n"
    code, out = run_cli(tmp_path, "--duration", "1", "--only", "thermal", "--force")
    assert code == 0 and read_recording(out).t.tolist() == [T0, T0 + 1.0]


def test_a_config_without_a_simulated_kiln_is_refused(tmp_path):
    where, data = read_config_data(BENCH)  # the bench's devices over the wire, without its [sim]
    del data["sim"]
    cfg = parse_config(data, where)
    with pytest.raises(ToolError, match=r"the config has no \[sim\] table: there is no simulated kiln to run"):
        simulate(cfg, 1.0, tmp_path / "r.csv")


def test_every_signal_and_the_ground_truth_are_recorded_and_the_set_values_act(tmp_path):
    # A Kalman filter (std columns), slice 3 with another heat share, the kiln started cold.
    sets = ["thermal.method=kalman", "thermal.kalman.q_heat=3", "thermal.slices[2].heat_share=0.32"]
    code, out = run_cli(tmp_path, "--duration", "5", "--only", "thermal", *(a for s in sets for a in ("--set", s)))
    assert code == 0
    rec = read_recording(out)
    assert len(rec) == 6 and rec.t[0] == T0
    for name in ("thermal/slice/3/t2", "thermal/slice/3/t1_hat", "thermal/slice/3/t1_hat#std", "burner/fuel_flow"):
        assert name in rec
    for name in ("sim/thermal/slice/3/t1", "sim/thermal/slice/3/q", "sim/pyrometer/1/temperature"):
        assert name in rec and rec.quality[name].tolist() == [GOOD] * 6
    assert not [s for s in rec.signals if s.startswith(("drive/", "status/", "alarms/"))]
    q = {n: rec.values[f"sim/thermal/slice/{n}/q"][0] for n in (2, 3)}
    assert q[3] / q[2] == pytest.approx(0.32 / 0.14)  # the burner's wall heat is shared by heat_share


# ---------------------------------------------------------------------------------------------
# replay of a simulation
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_full_rate_recording_has_every_drive_cycle_and_replays_to_the_same_observers(tmp_path, capsys):
    code, out = run_cli(tmp_path, "--duration", "3", "--full-rate", "--set", "drive.torque_method=kalman")
    assert code == 0
    assert "3 s simulated" in capsys.readouterr().err
    rec = read_recording(out)
    t, _, q = series(rec, "drive/encoder_count")
    assert len(t) == 3001  # the cycles at 0, 1 ms, ..., 3 s: one row each
    np.testing.assert_allclose(np.diff(t), 1e-3, atol=1e-6)
    assert len(rec.samples("drive/armature_current")[0]) == 3001 and (q == GOOD).all()
    assert len(rec.samples("thermal/slice/1/t1_hat")[0]) == 4
    result = tmp_path / "replayed.csv"
    kalman = tmp_path / "kalman.toml"  # the config simulated: replay has no --set
    kalman.write_text(f'extends = "{DEFAULT_CONFIG}"\n[drive]\ntorque_method = "kalman"\n')
    assert replay_main([out, str(kalman), "--out", str(result), "--no-progress"]) == 0
    assert "drive: 3001 cycles at 0.001 s" in capsys.readouterr().err
    again = read_recording(result)
    for name in ("drive/torque_hat", "drive/torque_hat#std", "drive/speed", "thermal/slice/3/t1_hat"):
        t_re, v_re, q_re = again.samples(name)
        t_sim, v_sim, q_sim = rec.samples(name)
        at = np.searchsorted(t_sim, t_re - 1e-6)  # replay publishes at the config's rate
        assert len(t_re) > 3 and np.max(np.abs(t_sim[at] - t_re)) < 1e-5
        np.testing.assert_allclose(v_re, v_sim[at], rtol=0, atol=1e-9)
        if not name.endswith("#std"):
            assert (q_re == q_sim[at]).all()


@pytest.mark.slow
def test_a_thermal_simulation_replays_to_the_same_estimates(tmp_path):
    code, out = run_cli(tmp_path, "--duration", "900", "--only", "thermal", "--set", "sim.start=ambient")
    assert code == 0
    rec = read_recording(out)
    _, t1, _ = series(rec, "sim/thermal/slice/1/t1")
    assert t1[0] == pytest.approx(25.0, abs=1.0) and t1[-1] > 40.0  # heating up from cold
    result = tmp_path / "replayed.csv"
    assert replay_main([out, "--out", str(result), "--no-progress"]) == 0
    again = read_recording(result)
    for n in (1, 3, 10):
        for node in ("t1_hat", "q_hat"):
            name = f"thermal/slice/{n}/{node}"
            np.testing.assert_allclose(again.values[name], rec.values[name], rtol=0, atol=1e-9)
            assert (again.quality[name] == rec.quality[name]).all()


# ---------------------------------------------------------------------------------------------
# the drive: a speed step with and without the ramp
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_set_ramp_makes_the_speed_step_unramped(tmp_path):
    runs = {}
    for ramp in (0.5, 1000.0):
        code, out = run_cli(
            tmp_path,
            "--duration",
            "4",
            "--only",
            "drive",
            "--set",
            STEP,
            "--set",
            f"drive.speed_ramp_rpm_per_s={ramp}",
            name=f"ramp-{ramp}.csv",
        )
        assert code == 0
        runs[ramp] = read_recording(out)
    slow, fast = runs[0.5], runs[1000.0]
    # The reference: 0.5 rpm/s from standstill at the default, a jump with 1000 rpm/s.
    t, ref, _ = series(slow, "drive/speed_ref")
    rising = (t > 0.5) & (t < 2.5)
    assert np.polyfit(t[rising], ref[rising], 1)[0] == pytest.approx(0.5, rel=0.01)
    t, ref, _ = series(fast, "drive/speed_ref")
    assert ref[(t > 0.2) & (t < 2.5)] == pytest.approx(1.9)
    assert ref[t >= 2.52] == pytest.approx(2.09)
    # The kiln follows the unramped step within a second (the truth, not the estimate).
    t, speed, _ = series(fast, "sim/drive/speed")
    assert speed[(t > 2.0) & (t < 2.5)].mean() == pytest.approx(1.9, rel=0.01)
    assert speed[t > 3.5].mean() == pytest.approx(2.09, rel=0.01)
    t, speed, _ = series(slow, "sim/drive/speed")
    assert speed[t > 3.5].max() < 2.09 - 0.05  # at 0.5 rpm/s from standstill: not there yet


def test_simulate_as_a_function_reports_its_run_and_its_progress(tmp_path, monkeypatch):
    monkeypatch.setattr(simulate_module, "_PROGRESS_ROWS", 4)  # a look at the clock every 4 rows
    notes, bar = [], io.StringIO()
    cfg = load_config(BENCH)
    result = simulate(cfg, 9.0, tmp_path / "r.csv", only="thermal", t0=T0, on_notice=notes.append, progress=bar)
    assert notes == ["backend 'hardware' replaced by the in-process simulated kiln ('sim')"]
    assert result.cycles == {"thermal": 10} and result.rows == 10 and result.simulated_s == 9.0
    assert bar.getvalue().startswith("\rsimulate [") and " of 0.00 h " in bar.getvalue() and bar.getvalue()[-1] == "\n"
    assert "thermal/slice/1/t1_hat" in result.columns and "sim/thermal/slice/1/t1" in result.columns


@pytest.mark.slow
def test_kilnd_plot_draws_every_figure_of_a_simulation(tmp_path, capsys):
    pytest.importorskip("matplotlib", reason="the plot extra")
    from kilnd.tools.plot import main as plot_main

    code, out = run_cli(tmp_path, "--duration", "3")
    assert code == 0
    assert plot_main([out, "--out", str(tmp_path / "figures")]) == 0
    assert "wrote 5 figure(s)" in capsys.readouterr().err
    for name in ("temperatures", "t1", "heat_rate", "torque", "speed"):
        assert (tmp_path / "figures" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"


# ---------------------------------------------------------------------------------------------
# the production kiln
# ---------------------------------------------------------------------------------------------
PRODUCTION = Path(__file__).resolve().parents[1] / "config" / "production-kiln.toml"


def test_a_sample_older_than_the_row_being_filled_gets_its_own_row_in_time_order(tmp_path):
    out = tmp_path / "r.csv"
    pub = RecordingPublisher(out, warmup_s=1.0)  # the columns from the rows at 10 and 10.5
    a, b = pub.declare("drive/speed", "rpm"), pub.declare("thermal/section/1/ts", "degC")
    pub.put(a, 1.0, "good", 10.0)
    pub.put(a, 1.0, "good", 10.5)
    pub.put(b, 250.0, "good", 10.5)
    for k in range(1, 4):  # a revolution at 11.2, published by the cycle at 12
        pub.put(a, 1.0, "good", 11.0 + k / 2)
        if k == 2:
            pub.put(b, 251.0, "uncertain", 11.2)
    pub.close()
    rec = read_recording(out)
    assert list(rec.t) == [10.0, 10.5, 11.2, 11.5, 12.0, 12.5]
    t, v, q = rec.samples("thermal/section/1/ts")
    assert list(t) == [10.5, 11.2] and list(v) == [250.0, 251.0] and q[1] == 1


@pytest.mark.slow
def test_the_production_kiln_simulates_with_its_sections_and_profiles_and_replays(tmp_path, capsys):
    code, out = run_cli(tmp_path, str(PRODUCTION), "--duration", "240", "--set", "drive.speed_ref_rpm=4")
    assert code == 0
    said = capsys.readouterr().err
    assert "240 s simulated" in said and "profiles to " in said and "not recorded" not in said
    cfg = load_config(PRODUCTION)
    rec = read_recording(out)  # t never decreases: the revolutions' rows are in their place
    revs = rec.profiles["shell/profile"]
    assert len(revs) >= 14 and "thermal/profile/ti_hat" in rec.profiles  # one every 15 s
    for k in range(1, cfg.sections.n + 1):
        t, v, q = rec.samples(f"thermal/section/{k}/ti_hat")
        np.testing.assert_array_equal(t, revs.t)  # every revolution, at its time
        assert f"sim/thermal/section/{k}/ti" in rec
    assert rec.samples("thermal/bzt_hat")[0].size == len(revs)
    result = tmp_path / "result.csv"
    assert replay_main([out, str(PRODUCTION), "--out", str(result), "--no-progress"]) == 0
    res = read_recording(result)
    for k in range(1, cfg.sections.n + 1):  # the same task on the profile as published (0.1 K)
        name = f"thermal/section/{k}/ti_hat"
        np.testing.assert_allclose(res.samples(name)[1], rec.samples(name)[1], rtol=0, atol=1.0)


def test_only_thermal_is_refused_for_a_production_kiln(tmp_path, capsys):
    code, out = run_cli(tmp_path, str(PRODUCTION), "--duration", "10", "--only", "thermal")
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "drive running" in err[0] and not Path(out).exists()
