"""kilnd record of the production kiln, then kilnd replay of that recording: the section task
runs again on the recorded shell profile and writes its per-section estimates.

The daemon runs config/production-kiln.toml on virtual time (minutes of kiln in seconds); what
it publishes goes, as the bytes SignalPublisher puts on the bus (the same encoders), into
kilnd record's own SampleSink and writers: the recording and its profiles file are the ones
``kilnd record --warmup 60`` writes, without the network in between."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.bus.encoding import SignalEncoder, dumps
from kilnd.config import parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.runtime.daemon import Daemon
from kilnd.signals.profiles import ProfileEncoder
from kilnd.signals.publisher import put_each
from kilnd.tools.csv_format import RecordingWriter, read_recording
from kilnd.tools.profile_csv import ProfileWriter, profiles_path
from kilnd.tools.record import SampleSink
from kilnd.tools.replay import main as replay_main
from kilnd.tools.replay import replay

pytestmark = pytest.mark.slow  # ~10 s a recording: four minutes of the kiln, and its replay

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "production-kiln.toml"
PREFIX = "kiln/production"
T0 = 1.75e9


class BusBytes:
    """The Publisher protocol as SignalPublisher implements it, each sample's payload handed to
    a recorder's sink under its key instead of to zenoh."""

    def __init__(self, sink: SampleSink, every_digit: bool = False) -> None:
        self.sink = sink
        self.every_digit = every_digit  # profiles with every digit, not the task's decimals
        self.keys: list[str] = []
        self.units: list[str] = []
        self.encoders: list[SignalEncoder] = []
        self.profiles: dict[int, ProfileEncoder] = {}

    def declare(self, suffix: str, unit: str = "") -> int:
        self.keys.append(f"{PREFIX}/{suffix}")
        self.units.append(unit)
        self.encoders.append(SignalEncoder(unit))
        return len(self.keys) - 1

    def put(self, handle, value, quality="good", ts=None, **extra) -> bool:
        self.sink.handle(self.keys[handle], self.encoders[handle].encode(value, quality, ts, **extra))
        return True

    def put_json(self, handle, obj) -> bool:
        self.sink.handle(self.keys[handle], dumps(obj))
        return True

    def put_many(self, handles, values, qualities, ts, extras=None) -> int:
        return put_each(self.put, handles, values, qualities, ts, extras)

    def republish(self, handle, ts) -> bool:
        return False  # the task builds the object again and put_jsons it

    def republish_many(self, handles, ts) -> list[int]:
        return list(handles)

    def wants(self, handle) -> bool:
        return True

    def put_profile(self, handle, positions_m, values, quality, ts, revolution, decimals=(None, None)) -> bool:
        decimals = (None, None) if self.every_digit else decimals
        enc = self.profiles.setdefault(handle, ProfileEncoder(self.units[handle], decimals))
        self.sink.handle(self.keys[handle], enc.encode(positions_m, values, quality, ts, revolution))
        return True


def production(**drive) -> dict:
    data = tomllib.loads(CONFIG.read_text())
    data["drive"].update(speed_ref_rpm=4.0, **drive)  # 15 s a revolution: many in a short run
    return data


def record(out: Path, every_digit: bool = False):
    """Four minutes of the production kiln as kilnd record writes them."""
    clock = VirtualClock(wall_offset=T0)
    # the warm-up of arrival time: past the first revolution, when the section keys first come
    writer = RecordingWriter(out, None, warmup_s=60.0, hold_s=0.0, clock=clock.now)
    profiles = ProfileWriter(profiles_path(out))
    sink = SampleSink(writer, PREFIX, profiles=profiles)
    cfg = parse_config(production())
    Daemon(cfg, BusBytes(sink, every_digit), clock=clock).run(240.0)
    writer.close()
    profiles.close()
    assert sink.revolutions > 0 and not writer.skipped
    return cfg, out


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return record(tmp_path_factory.mktemp("prod") / "run.csv")


def test_a_recording_of_the_production_kiln_replays_through_the_section_task(recording, tmp_path):
    cfg, out = recording
    rec = read_recording(out)
    n = cfg.sections.n
    assert set(rec.profiles) == {"shell/profile", "thermal/profile/ti_hat"}
    live_revs = rec.profiles["shell/profile"]
    assert len(live_revs) >= 12  # a revolution every 15 s
    notices: list[str] = []
    result = replay(cfg, rec, tmp_path / "result.csv", on_notice=notices.append, progress=False)
    assert set(result.tasks) == {"thermal"} and [x for x in notices if x.startswith("drive:")]
    assert not [x for x in notices if x.startswith("thermal")]
    res = read_recording(tmp_path / "result.csv")
    for k in (1, n // 2, n):
        for node in ("ts", "ti_hat", "q_hat"):
            assert f"thermal/section/{k}/{node}" in res
        assert f"thermal/section/{k}/ti_hat#std" in res  # the shipped config's Kalman filter
    # One row of estimates per recorded revolution, at the revolution's own time (as live).
    t_rep, ti_rep, q_rep = res.samples("thermal/section/1/ti_hat")
    t_live, ti_live, q_live = rec.samples("thermal/section/1/ti_hat")
    np.testing.assert_allclose(t_rep, t_live, rtol=0, atol=1e-6)
    np.testing.assert_allclose(t_rep, live_revs.t, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(q_rep, q_live)
    # The same observers on the same revolutions, the shell profile as published (0.1 K): the
    # shell means within that rounding, T_I hat within what it makes of it (measured: 0.44 K
    # after 16 revolutions, growing with the filter's start; with every digit: the same values,
    # below)
    for k in range(1, n + 1):
        np.testing.assert_allclose(*both(res, rec, f"thermal/section/{k}/ts"), rtol=0, atol=0.051, equal_nan=True)
        np.testing.assert_allclose(*both(res, rec, f"thermal/section/{k}/ti_hat"), rtol=0, atol=1.0, equal_nan=True)
    bzt = res.samples("thermal/bzt_hat")[1]
    assert np.all(np.isfinite(bzt[1:])) and np.all(bzt[1:] > 900.0)


def both(a, b, name: str) -> tuple[np.ndarray, np.ndarray]:
    return a.samples(name)[1], b.samples(name)[1]


def test_a_profile_recorded_with_every_digit_replays_the_live_estimates_exactly(tmp_path):
    cfg, out = record(tmp_path / "exact.csv", every_digit=True)
    rec = read_recording(out)
    replay(cfg, rec, tmp_path / "result.csv", on_notice=lambda msg: None, progress=False)
    res = read_recording(tmp_path / "result.csv")
    for k in range(1, cfg.sections.n + 1):
        for node in ("ts", "ti_hat", "ti_hat#std", "q_hat"):
            live = rec.samples(f"thermal/section/{k}/{node}")
            again = res.samples(f"thermal/section/{k}/{node}")
            np.testing.assert_array_equal(again[0], live[0])
            np.testing.assert_array_equal(again[1], live[1])


def test_the_command_line_replays_it_and_refuses_a_plot(recording, tmp_path, capsys):
    _, out = recording
    result = tmp_path / "result.csv"
    assert replay_main([str(out), str(CONFIG), "--out", str(result), "--no-progress"]) == 0
    said = capsys.readouterr()
    assert "thermal: " in said.err and "cycles" in said.err and result.exists()
    assert replay_main([str(out), str(CONFIG), "--out", str(tmp_path / "r2.csv"), "--plot", "x.png"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "production kiln" in err[0]


def test_a_recording_without_the_profile_is_refused_in_one_line(recording, tmp_path, capsys):
    _, out = recording
    lone = tmp_path / "scalars.csv"
    lone.write_text(out.read_text())  # the recording without its profiles file
    assert replay_main([str(lone), str(CONFIG), "--out", str(tmp_path / "r.csv"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "shell/profile" in err and "nothing to replay" in err
