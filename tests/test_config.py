"""Config files: validation with field paths, cross-references, eqs 1-2, the CLI's exit codes."""

import math
import tomllib
from pathlib import Path

import pytest
from daemon_process import run_kilnd

from kilnd.config import DEFAULT_CONFIG, ConfigError, load_config, parse_config

ROOT = Path(__file__).resolve().parents[1]


def lab():
    return tomllib.loads(DEFAULT_CONFIG.read_text())


def errors_of(data):
    with pytest.raises(ConfigError) as exc:
        parse_config(data, "test.toml")
    return exc.value.errors


def test_default_config_is_the_lab_kiln_on_the_simulated_backend():
    cfg = load_config()
    assert cfg.backend.kind == "sim"
    assert cfg.zenoh.prefix == "kiln/lab" and cfg.zenoh.mode == "peer"
    assert len(cfg.thermal.slices) == 10
    assert all(s.t1 is not None for s in cfg.thermal.slices)
    assert cfg.loop.drive.rate_hz == 1000 and cfg.loop.thermal.rate_hz == 1


def test_geometry_gives_eqs_1_and_2():
    rc = load_config().slice_rc()
    L = 0.3
    # Layer 2 is potting (k 0.5, rho 1600, cp 1000) from r = 90 mm to the pipe bore.
    r2 = math.log(0.15526 / 0.090) / (2 * math.pi * L * 0.5)
    c2 = math.pi * (0.15526**2 - 0.090**2) * L * 1600 * 1000
    assert rc.r2[0] == pytest.approx(r2, rel=1e-12)
    assert rc.c2[0] == pytest.approx(c2, rel=1e-12)
    # Layer 1 adds the alumina tube and the inner potting in series.
    r1 = math.log(0.0508 / 0.04445) / (2 * math.pi * L * 6.0) + math.log(0.090 / 0.0508) / (2 * math.pi * L * 0.5)
    assert rc.r1[0] == pytest.approx(r1, rel=1e-12)
    assert rc.r_air[0] == pytest.approx(1 / (15.0 * 2 * math.pi * 0.16193 * L), rel=1e-12)
    assert 2 * 3600 < rc.r1[0] * rc.c2[0] < 6 * 3600  # 'R1*C2 of a few hours' (design notes §6.11)


def test_direct_rc_values_are_taken_as_given():
    data = lab()
    data["thermal"]["slices"][0].pop("geometry")
    data["thermal"]["slices"][0]["rc"] = dict(r1=4, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2)
    rc = parse_config(data).slice_rc()
    assert (rc.r1[0], rc.c1[0], rc.r2[0], rc.c2[0]) == (4, 0.4, 1.5, 0.8)


def test_unknown_keys_are_errors_with_their_path():
    data = lab()
    data["drive"]["gear_ration"] = 9
    data["thermal"]["slices"][2]["t2"]["chanel"] = "AIN1"
    errs = errors_of(data)
    assert "drive.gear_ration: unknown key" in errs
    assert "thermal.slices[2].t2.chanel: unknown key" in errs


def test_every_error_is_reported_not_just_the_first():
    data = lab()
    data["loop"]["drive"]["rate_hz"] = -5
    data["materials"]["steel"]["k"] = 0
    data["thermal"]["slices"][0]["rc"] = dict(r1=1, r2=1, r3=1, c1=1, c2=1, c3=1, r_air=1)
    errs = errors_of(data)
    assert any(e.startswith("loop.drive.rate_hz:") for e in errs)
    assert any(e.startswith("materials.steel.k:") for e in errs)
    assert any(e.startswith("thermal.slices[0]:") and "exactly one" in e for e in errs)


def test_cross_references_are_checked():
    data = lab()
    data["thermal"]["slices"][1]["geometry"] = "nope"
    data["thermal"]["slices"][1]["t3"]["device"] = "t8"
    data["pyrometers"][0]["slice"] = 11
    data["thermal"]["slices"][2]["t4"]["channel"] = data["thermal"]["slices"][2]["t3"]["channel"]
    errs = errors_of(data)
    assert "thermal.slices[1].geometry: unknown geometry 'nope'" in errs
    assert "thermal.slices[1].t3.device: unknown device 't8' (not in [devices])" in errs
    assert "pyrometers[0].slice: 11 but there are 10 slices" in errs
    assert [
        e
        for e in errs
        if e.startswith("thermal.slices[2].t4.channel: t7:AIN") and "already used by thermal.slices[2].t3" in e
    ]
    assert len(errs) == 4


def test_daemon_current_loop_needs_a_fast_enough_drive_task():
    data = lab()
    data["drive"]["current_loop"] = "daemon"
    data["drive"]["command"]["full_scale"] = 90.0
    (msg,) = errors_of(data)
    assert msg.startswith("drive.current_loop:") and "10000 Hz" in msg
    data["drive"]["current_crossover_hz"] = 50.0
    parse_config(data)  # 1 kHz carries a 50 Hz current loop
    data["drive"]["command"]["full_scale"] = 10.0
    (msg,) = errors_of(data)
    assert msg.startswith("drive.command.full_scale:") and "clip" in msg


def test_unstable_observer_gains_are_refused_with_a_stable_alternative():
    data = lab()
    # The thesis torque gains at a 100 Hz drive task: g = dt (k1 + 1) = 15 at 1.5 x the period.
    data["loop"]["drive"] = {"rate_hz": 100.0}
    data["drive"]["encoder_bandwidth_hz"] = 5.0  # at most a twentieth of the rate
    data["drive"]["speed_crossover_hz"] = 2.0  # a speed loop with margin through that tracking loop
    data["drive"]["torque_observer"] = {"k1": 1000.0, "k2": 0.2, "tau_s": 1.0}
    data["thermal"]["t1_observer"] = {"k1": 1.0, "k2": 0.0, "tau_s": 2.0}  # 5 > 4 at dt = 1.5 s
    errs = errors_of(data)
    torque = [e for e in errs if e.startswith("drive.torque_observer: unstable at dt = 0.015 s")]
    t1 = [e for e in errs if e.startswith("thermal.t1_observer: unstable at dt = 1.5 s")]
    assert torque and t1 and len(errs) == 2
    # The alternative it offers is stable: take it and the config loads (on the lab kiln's slow
    # slices its noise gain is refused unless the config accepts it: tests/test_gains.py).
    suggested = float(t1[0].split("e.g. k1 = ")[1].split(",")[0])
    data["thermal"]["t1_observer"]["k1"] = suggested
    data["thermal"]["accept_high_noise_gain"] = True
    data["drive"]["torque_observer"]["k1"] = float(torque[0].split("e.g. k1 = ")[1].split(",")[0])
    cfg = parse_config(data)
    assert cfg.thermal.t1_observer is not None and cfg.thermal.t1_observer.k1 == suggested


def test_the_speed_loop_must_fit_the_drive_rate():
    data = lab()
    data["loop"]["drive"] = {"rate_hz": 80.0}
    errs = errors_of(data)
    assert "drive.speed_crossover_hz: 5 Hz needs loop.drive.rate_hz >= 100 Hz (got 80 Hz)" in errs
    assert any(e.startswith("drive.encoder_bandwidth_hz:") for e in errs)


def test_span_and_radii_must_be_ordered():
    data = lab()
    data["burner"]["fuel"]["span"]["high"] = -1.0
    data["geometries"]["lab"]["layers"][1]["parts"][0]["r_out"] = 0.05
    errs = errors_of(data)
    assert any(e.startswith("burner.fuel.span:") and "greater than low" in e for e in errs)
    assert any(e.startswith("geometries.lab.layers[1].parts[0]:") for e in errs)


def run_cli(*args):
    return run_kilnd(*args)


@pytest.mark.integration
def test_check_config_prints_every_error_and_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (
        DEFAULT_CONFIG.read_text()
        .replace("gear_ratio =", "gear_ratoi =")
        .replace("rate_hz = 1000.0", 'rate_hz = "fast"')
    )
    bad.write_text(text)
    r = run_cli("check-config", str(bad))
    assert r.returncode == 2
    assert "drive.gear_ratoi: unknown key" in r.stderr
    assert "loop.drive.rate_hz:" in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


@pytest.mark.integration
def test_check_config_reports_toml_syntax_and_missing_files(tmp_path):
    bad = tmp_path / "syntax.toml"
    bad.write_text("[drive\nx = 1\n")
    r = run_cli("check-config", str(bad))
    assert r.returncode == 2 and "TOML syntax" in r.stderr and "line 1" in r.stderr
    r = run_cli("check-config", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "cannot read file" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.integration
def test_check_config_accepts_the_shipped_configs():
    r = run_cli("check-config", "config/lab-kiln.toml")
    assert r.returncode == 0, r.stderr
    assert "10 slices" in r.stdout


@pytest.mark.integration
def test_run_refuses_an_invalid_file_the_same_way(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_CONFIG.read_text().replace("[sim]", "[simulation]"))
    r = run_cli("run", str(bad), "--duration", "1")
    assert r.returncode == 2
    assert "simulation: unknown key" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_config_can_extend_another_and_override_tables(tmp_path):
    (tmp_path / "base.toml").write_text(DEFAULT_CONFIG.read_text())
    (tmp_path / "site.toml").write_text(
        'extends = "base.toml"\n[loop.drive]\nrate_hz = 250.0\npublish_hz = 25.0\n[zenoh]\nprefix = "kiln/site2"\n'
    )
    cfg = load_config(tmp_path / "site.toml")
    assert cfg.loop.drive.rate_hz == 250.0 and cfg.zenoh.prefix == "kiln/site2"
    assert cfg.zenoh.listen == ["tcp/127.0.0.1:7447"]  # the rest of [zenoh] comes from the base
    assert len(cfg.thermal.slices) == 10
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError) as exc:
        load_config(tmp_path / "a.toml")
    assert "loop of extends" in str(exc.value)


@pytest.mark.integration
def test_run_on_virtual_time_without_a_bus_prints_the_last_values():
    r = run_cli("run", "--virtual", "--duration", "5", "--no-bus")
    assert r.returncode == 0, r.stderr
    rows = {line.split()[0]: line.split() for line in r.stdout.splitlines() if line.strip()}
    assert rows["drive/speed_ref"][2] == "rpm"
    assert float(rows["thermal/slice/3/t1_hat"][1]) > 1000.0
    assert "status/loop/drive" not in rows  # status objects are not signals


def test_labjack_t7_wiring_rules():
    data = lab()
    data["drive"]["armature_current"]["channel"] = "AIN4"  # the Mux80 uses AIN4-13
    data["drive"]["command"].update(full_scale_v=5.0, zero_v=0.0)  # would need -5 V
    errs = errors_of(data)
    assert any(e.startswith("drive.armature_current.channel: AIN4 is taken by the Mux80") for e in errs)
    assert any(e.startswith("drive.command: a T7 DAC gives 0-5 V") for e in errs)


def test_sim_faults_must_name_an_input_of_the_config():
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["sim"]["faults"] = [
        {"signal": "thermal/slice/3/t2", "mode": "open"},
        {"signal": "thermal/slice/99/t2", "mode": "open"},
        {"device": "t7", "channel": "AIN200", "mode": "freeze"},
    ]
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert exc.value.errors == [
        "sim.faults[1].signal: no input 'thermal/slice/99/t2' in this config",
        "sim.faults[2].channel: t7:AIN200 is not an input of this config",
    ]
    data["sim"]["faults"] = data["sim"]["faults"][:1]
    assert parse_config(data).sim.faults[0].mode == "open"
