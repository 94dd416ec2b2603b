"""Axial profiles through the tools: the bus decoder, ``kilnd tail`` (one row per profile),
``kilnd record`` (the long-format profiles file beside the recording) and replay's reading side
(an AxialProfile per revolution in the task's image); the round trip over a real Zenoh bus."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kilnd.bus.encoding import decode, dumps
from kilnd.io.image import IOImage
from kilnd.signals.points import Point
from kilnd.signals.profiles import parse_profile, profile_payload
from kilnd.signals.quality import Quality
from kilnd.tools import tail
from kilnd.tools.csv_format import RecordingError, RecordingWriter, read_recording
from kilnd.tools.profile_csv import ProfileWriter, profiles_path, read_profiles
from kilnd.tools.profile_view import summarise
from kilnd.tools.record import SampleSink
from kilnd.tools.replay_hardware import RecordedHardware

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
REPO = Path(__file__).resolve().parents[1]
T0 = 1765555200.0


def _revolution(rev: int, n: int = 50, hot_at: int = 37) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = np.linspace(0.0, 70.0, n)
    t = 200.0 + rev + np.linspace(0.0, 25.0, n)
    t[hot_at] = 420.0 + rev
    t[10:13] = np.nan  # a tyre
    q = np.where(np.isnan(t), BAD, GOOD).astype(np.int8)
    q[hot_at] = UNCERTAIN
    return z, t, q


def _payload(rev: int, **kw) -> dict:
    z, t, q = _revolution(rev, **kw)
    return profile_payload(z, t, "degC", q, T0 + 30.0 * rev, rev)


# -- decode, summary, tail's rendering --------------------------------------------------------
def test_the_decoder_passes_a_profile_through_with_its_nulls():
    p = _payload(3, n=1000)
    obj = decode(dumps(p))
    assert obj["values"][10] is None and obj["revolution"] == 3 and len(obj["positions_m"]) == 1000
    pos, vals, q, unit, ts, rev = parse_profile(obj)
    assert math.isnan(vals[10]) and q[10] == BAD and rev == 3 and unit == "degC"


def test_a_profile_summary_has_extent_hottest_point_and_quality():
    s = summarise(_payload(4))
    assert s.n == 50 and s.valid == 47 and s.max == 424.0 and s.hottest_m == pytest.approx(70.0 * 37 / 49)
    assert s.quality == "uncertain" and s.counts == (46, 1, 3) and s.revolution == 4  # the hot point
    assert s.mean == pytest.approx(float(np.nanmean(_revolution(4)[1])))
    one_label = profile_payload([0.0, 1.0], [250.0, None], "degC", "good", T0, 1)
    assert summarise(one_label).quality == "good"  # a missing point does not spoil the label
    assert summarise(profile_payload([0.0], [None], "degC", "good", T0, 1)).quality == "bad"


def test_tail_shows_a_profile_as_one_line_and_one_table_row():
    payload = dumps(_payload(4))
    line = tail.format_line("kiln/p/shell/profile", payload)
    assert line == (
        "kiln/p/shell/profile max 424 @ 52.86 m degC uncertain "
        "n=50 min=204 mean=" + f"{summarise(_payload(4)).mean:.5g}" + " rev=4 good=46 uncertain=1 bad=3"
    )
    col = tail._Collector(keep_lines=False, clock=lambda: 100.0)

    class Sample:
        def __init__(self, key, payload):
            self.key_expr, self.kind = key, "put"  # not zenoh.SampleKind.DELETE
            self.payload = type("P", (), {"to_bytes": lambda self_: payload})()

    col.on_sample(Sample("kiln/p/shell/profile", payload))
    col.on_sample(Sample("kiln/p/drive/speed", b'{"value":1.9,"unit":"rpm","quality":"good","ts":1}'))
    rows = tail.render_table(col, "kiln/p/**", 100.5, ansi=False)
    prof = next(r for r in rows if r.startswith("kiln/p/shell/profile"))
    assert "max 424 @ 52.86 m" in prof and " degC " in prof and " uncertain " in prof
    assert prof.endswith("rev=4 good=46 uncertain=1 bad=3")  # whole, after the age and rate
    assert "malformed profile" in tail.format_line("k/shell/profile", b'{"positions_m":[1,0],"values":[1,2],"ts":1}')


# -- the profiles file ------------------------------------------------------------------------
def test_profiles_round_trip_through_the_long_format(tmp_path):
    path = profiles_path(tmp_path / "run.csv")
    assert path.name == "run.profiles.csv"
    w = ProfileWriter(path)
    for rev in (1, 2, 3):
        z, t, q = _revolution(rev)
        assert w.add("shell/profile", T0 + 30 * rev, rev, z, t, q)
        assert w.add("thermal/profile/ti_hat", T0 + 30 * rev, rev, z[::10], t[::10] + 500, q[::10])
    assert not w.add("shell/profile", T0 + 90, 3, *_revolution(3))  # the same revolution again
    assert not w.add("shell/profile", T0 + 30, 1, *_revolution(1)) and w.late == 1  # late
    w.close()
    assert path.read_text().splitlines()[0] == "t,signal,revolution,position_m,value,quality"
    series = read_profiles(path)
    s = series["shell/profile"]
    assert len(s) == 3 and list(s.revolution) == [1, 2, 3] and list(s.t) == [T0 + 30, T0 + 60, T0 + 90]
    z, t, q = _revolution(2)
    pos, vals, qq = s.at(1)
    np.testing.assert_array_equal(pos, z)
    np.testing.assert_array_equal(vals, t)  # repr: exact, NaN where there was none
    np.testing.assert_array_equal(qq, q)
    assert s.latest(T0 + 59.0) == 0 and s.latest(T0 + 60.0) == 1 and s.latest(T0) == -1
    assert len(series["thermal/profile/ti_hat"].at(2)[0]) == 5
    assert set(read_profiles(path, ["thermal/profile/ti_hat"])) == {"thermal/profile/ti_hat"}


@pytest.mark.parametrize(
    "body, match",
    [
        ("t,signal,rev\n", "expected the header"),
        ("t,signal,revolution,position_m,value,quality\n1,s,1,0,x,good\n", "line 2: .* must be numbers"),
        ("t,signal,revolution,position_m,value,quality\n1,s,1,0,1,fine\n", "quality 'fine'"),
        ("t,signal,revolution,position_m,value,quality\n1,s,1,1,1,good\n1,s,1,0,1,good\n", "line 3: s: positions"),
        ("t,signal,revolution,position_m,value,quality\n2,s,1,0,1,good\n1,s,2,0,1,good\n", "line 3: s: time goes back"),
    ],
)
def test_malformed_profiles_files_name_the_line(tmp_path, body, match):
    p = tmp_path / "x.profiles.csv"
    p.write_text(body)
    with pytest.raises(RecordingError, match=match):
        read_profiles(p)


def test_record_sink_routes_profiles_to_the_profiles_file(tmp_path):
    out = tmp_path / "rec.csv"
    writer = RecordingWriter(out, None, warmup_s=0.0, hold_s=0.0)
    pw = ProfileWriter(profiles_path(out))
    notes = []
    sink = SampleSink(writer, None, notes.append, profiles=pw)
    assert sink.handle("kiln/prod/shell/profile", dumps(_payload(1)))  # the prefix comes from shell/
    assert sink.prefix == "kiln/prod"
    assert sink.handle("kiln/prod/drive/speed", json.dumps({"value": 1.9, "quality": "good", "ts": T0}).encode())
    assert not sink.handle("kiln/prod/shell/profile", b'{"positions_m":[0,0],"values":[1,2],"ts":1}')
    assert any("increasing" in n for n in notes)
    writer.tick()
    writer.close()
    pw.close()
    rec = read_recording(out)
    assert rec.signals == ["drive/speed"]  # the scalar signals only
    assert list(rec.profiles) == ["shell/profile"] and rec.profiles["shell/profile"].revolution[0] == 1


# -- replay's reading side --------------------------------------------------------------------
def _write_run(tmp_path, revs=(1, 2, 3, 5), scalars=True) -> Path:
    out = tmp_path / "run.csv"
    pw = ProfileWriter(profiles_path(out))
    for r in revs:
        pw.add("shell/profile", T0 + 30.0 * r, r, *_revolution(r))
    pw.close()
    w = RecordingWriter(out, ["burner/fuel_flow"] if scalars else [], hold_s=0.0)
    if scalars:
        for k in range(0, 181, 1):
            w.add("burner/fuel_flow", T0 + k, 18.0)
    w.close()
    return out


def test_replay_hands_the_task_an_axial_profile_per_revolution(tmp_path):
    rec = read_recording(_write_run(tmp_path))
    scanner = Point("shell/profile", "shell_profile", "scanner", "profile", "degC", {"capacity": 64})
    fuel = Point("burner/fuel_flow", "current_4_20", "ni", "ai2", "SLPM", {"low": 0, "high": 50})
    hw = RecordedHardware(rec, [fuel, scanner], 1.0, T0)
    image = IOImage([fuel, scanner], [])
    prof = image.profiles["shell/profile"]
    seen = {}
    for k in range(0, 181):
        hw.read(float(k), 1.0, image)
        seen.setdefault(prof.revolution, (k, image.value[1], image.quality[1]))
        if k == 29:
            assert image.value[1] != image.value[1] and image.quality[1] == BAD  # nothing yet
    assert sorted(seen) == [-1, 1, 2, 3, 5]
    assert seen[1][:2] == (30, 1.0) and seen[5][:2] == (150, 5.0)
    assert all(seen[r][2] == UNCERTAIN for r in (1, 2, 3, 5))  # each has a hot point
    pos, vals, q = prof.view()
    np.testing.assert_array_equal(vals, _revolution(5)[1]) and np.testing.assert_array_equal(q, _revolution(5)[2])
    assert prof.ts == T0 + 150.0 and image.value[0] == 18.0
    assert hw.health() == {"recording": "ok"}
    hw.read(150.0 + 91.0, 1.0, image)  # more than three revolution intervals after the last
    assert image.quality[1] == BAD


def test_a_recording_of_profiles_alone_reads(tmp_path):
    out = _write_run(tmp_path, scalars=False)
    assert out.read_text() == "t\n"
    rec = read_recording(out)
    assert len(rec) == 0 and len(rec.profiles["shell/profile"]) == 4


# -- over the bus: a publisher, `kilnd tail`, `kilnd record`, then the reader ------------------
@pytest.mark.integration
@pytest.mark.slow
def test_tail_record_and_read_back_profiles_over_zenoh(zenoh_endpoint, key_prefix, tmp_path, wait_for):
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import open_session
    from kilnd.config.zenoh import ZenohSettings

    session = open_session(ZenohSettings(listen=[zenoh_endpoint], multicast_scouting=False))
    pub = SignalPublisher(session, key_prefix)
    hp = pub.declare("shell/profile", "degC")
    hs = pub.declare("drive/speed", "rpm")
    out = tmp_path / "rec.csv"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    common = ["--connect", zenoh_endpoint]
    rec = subprocess.Popen(
        [sys.executable, "-m", "kilnd.cli", "record", str(out), f"{key_prefix}/**", *common, "--warmup", "0.5"],
        cwd=REPO,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    tl = subprocess.Popen(
        [sys.executable, "-m", "kilnd.cli", "tail", f"{key_prefix}/shell/**", *common, "--lines", "--count", "3"],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for(lambda: pub._pubs[hp].matching_status.matching, 20.0)
        time.sleep(1.0)  # both subscribers: tail's and the recorder's
        for rev in range(1, 6):
            for k in range(5):
                pub.put(hs, 1.9, "good", T0 + 30.0 * rev + k)
            assert pub.put_json(hp, _payload(rev, n=1000))
            time.sleep(0.3)
        tail_out, tail_err = tl.communicate(timeout=20)
        time.sleep(1.0)
        rec.terminate()
        _, rec_err = rec.communicate(timeout=20)
    finally:
        for p in (rec, tl):
            if p.poll() is None:
                p.kill()
        pub.close()
        session.close()
    assert tl.returncode == 0, tail_err
    lines = tail_out.splitlines()
    assert len(lines) == 3 and lines[0].startswith(f"{key_prefix}/shell/profile max 421 @ ")
    assert "degC uncertain n=1000" in lines[0] and "rev=1 good=996 uncertain=1 bad=3" in lines[0]
    assert rec.returncode == 0, rec_err
    assert "5 revolutions (5000 points)" in rec_err
    recording = read_recording(out)
    assert "drive/speed" in recording
    s = recording.profiles["shell/profile"]
    assert list(s.revolution) == [1, 2, 3, 4, 5]
    z, t, q = _revolution(4, n=1000)
    np.testing.assert_array_equal(s.at(3)[1], t)
    np.testing.assert_array_equal(s.at(3)[2], q)
