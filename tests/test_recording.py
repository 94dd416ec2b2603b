"""The recording format (kilnd.tools.csv_format) and the recorder's sample handling (kilnd.tools.record),
without a bus: round trips, the writer's rows, warm-up and flushing, malformed files with line
numbers, the column map."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from kilnd.tools.csv_format import (
    BAD,
    GOOD,
    NO_SAMPLE,
    UNCERTAIN,
    Recording,
    RecordingError,
    RecordingWriter,
    load_column_map,
    read_recording,
    write_history,
)
from kilnd.tools.record import SampleSink, split_key

T0 = 1765555200.123456


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def lines_of(path) -> list[str]:
    return path.read_text().splitlines()


# ---------------------------------------------------------------------------------------------
# round trip
# ---------------------------------------------------------------------------------------------
def test_round_trip_keeps_values_exactly_with_qualities_and_empty_cells(tmp_path):
    path = tmp_path / "r.csv"
    a, b = "thermal/slice/1/t2", "sim/thermal/slice/1/t1"
    with RecordingWriter(path, [a, b, "drive/torque_hat"]) as w:
        w.add(a, T0, 812.2512345678901, "good")
        w.add(b, T0, 1287.4, "good")
        w.add(a, T0 + 1.0, None, "bad")  # null on the bus: a sample without a value
        w.add(b, T0 + 1.0, 1288.0, "uncertain")
        w.add("drive/torque_hat", T0 + 1.02, np.float64(0.75), "good")  # another task's row
        w.add(a, T0 + 2.0, float("nan"), "good")  # NaN is bad whatever the label
    assert lines_of(path)[0] == (
        "t,thermal/slice/1/t2,thermal/slice/1/t2#quality,sim/thermal/slice/1/t1,"
        "sim/thermal/slice/1/t1#quality,drive/torque_hat,drive/torque_hat#quality"
    )
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.t, [T0, T0 + 1.0, T0 + 1.02, T0 + 2.0])  # ts exactly (repr)
    assert rec.values[a][0] == 812.2512345678901
    np.testing.assert_array_equal(rec.quality[a], [GOOD, BAD, NO_SAMPLE, BAD])
    np.testing.assert_array_equal(rec.quality[b], [GOOD, UNCERTAIN, NO_SAMPLE, NO_SAMPLE])
    assert math.isnan(rec.values[a][1]) and math.isnan(rec.values[b][2])
    np.testing.assert_array_equal(rec.present("drive/torque_hat"), [False, False, True, False])
    t, v, q = rec.samples(b)
    np.testing.assert_array_equal(t, [T0, T0 + 1.0])
    np.testing.assert_array_equal(v, [1287.4, 1288.0])
    assert rec.median_interval([a, b]) == pytest.approx(1.0)
    assert "drive/speed" not in rec and not rec.present("drive/speed").any()


def test_a_file_without_quality_columns_is_good_where_it_has_values(tmp_path):
    path = tmp_path / "plain.csv"
    path.write_text("t,thermal/slice/1/t2\n0,100.5\n10,\n20,101\n")
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.quality["thermal/slice/1/t2"], [GOOD, NO_SAMPLE, GOOD])


def test_std_columns_round_trip(tmp_path):
    path = tmp_path / "std.csv"
    history = {
        "thermal/slice/1/t1_hat": [(T0, 900.0, "good"), (T0 + 1, 901.0, "uncertain")],
        "thermal/slice/1/t1_hat#std": [(T0, 2.5, "good"), (T0 + 1, 2.4, "uncertain")],
    }
    assert write_history(path, history) == 2
    assert lines_of(path)[0] == "t,thermal/slice/1/t1_hat,thermal/slice/1/t1_hat#quality,thermal/slice/1/t1_hat#std"
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.values["thermal/slice/1/t1_hat#std"], [2.5, 2.4])
    np.testing.assert_array_equal(rec.quality["thermal/slice/1/t1_hat"], [GOOD, UNCERTAIN])


# ---------------------------------------------------------------------------------------------
# the writer: rows by ts, hold, flush, warm-up, late samples
# ---------------------------------------------------------------------------------------------
def test_rows_are_written_in_time_order_once_their_hold_is_over(tmp_path):
    clock = FakeClock()
    path = tmp_path / "w.csv"
    w = RecordingWriter(path, ["a", "b"], hold_s=0.25, flush_interval_s=0.5, clock=clock)
    w.add("b", T0 + 0.02, 2.0)  # a drive row arrives before the thermal row of an earlier ts
    w.add("a", T0, 1.0)
    w.add("a", T0 + 1.0, 3.0)
    clock.t += 0.1
    w.tick()
    assert w.rows == 0  # still open: more samples of these cycles may come
    w.add("b", T0, 1.5)  # same ts as the first 'a': the same row
    clock.t += 0.2
    w.tick()
    assert w.rows == 3
    clock.t += 0.3
    w.tick()  # flushed: on disk although the writer is still open
    text = path.read_text()
    rows = list(csv.reader(text.splitlines()))
    assert [r[0] for r in rows[1:]] == [repr(T0), repr(T0 + 0.02), repr(T0 + 1.0)]
    assert rows[1][1:] == ["1.0", "good", "1.5", "good"]
    assert rows[2][1:] == ["", "", "2.0", "good"]
    assert text.endswith("\n")
    w.close()


def test_a_sample_later_than_its_row_is_dropped_and_counted(tmp_path):
    clock, notices = FakeClock(), []
    w = RecordingWriter(tmp_path / "l.csv", ["a"], hold_s=0.25, clock=clock, on_notice=notices.append)
    w.add("a", T0 + 1.0, 1.0)
    clock.t += 1.0
    w.tick()
    assert not w.add("a", T0, 0.5)  # older than a written row
    assert not w.add("a", T0 + 1.0, 0.6)  # its own row is already written
    assert w.late == 2 and len(notices) == 1
    w.close()
    assert read_recording(tmp_path / "l.csv").values["a"].tolist() == [1.0]


def test_warm_up_decides_the_columns_and_a_later_signal_is_skipped_with_one_notice(tmp_path):
    clock, notices = FakeClock(), []
    path = tmp_path / "warm.csv"
    w = RecordingWriter(path, None, warmup_s=2.0, hold_s=0.25, clock=clock, on_notice=notices.append)
    w.add("thermal/slice/10/t2", T0, 1.0)
    w.add("thermal/slice/2/t2", T0, 2.0)
    clock.t += 1.0
    w.tick()
    assert path.read_text() == ""  # nothing before the header is known
    w.add("drive/speed", T0 + 1.0, 1.9)
    clock.t += 1.5
    w.tick()
    w.add("pyrometer/1/temperature", T0 + 3.0, 1100.0)
    w.add("pyrometer/1/temperature", T0 + 4.0, 1101.0)
    w.add("drive/speed", T0 + 4.0, 1.9)
    w.close()
    assert w.skipped == {"pyrometer/1/temperature": 2}
    assert len(notices) == 1 and "pyrometer/1/temperature" in notices[0]
    rec = read_recording(path)
    assert rec.signals == ["drive/speed", "thermal/slice/2/t2", "thermal/slice/10/t2"]  # natural order
    np.testing.assert_array_equal(rec.t, [T0, T0 + 1.0, T0 + 4.0])


def test_a_writer_stopped_during_its_warm_up_leaves_an_empty_file_the_reader_names(tmp_path):
    w = RecordingWriter(tmp_path / "e.csv", None, warmup_s=10.0)
    w.close()
    with pytest.raises(RecordingError, match="empty file"):
        read_recording(tmp_path / "e.csv")


def test_names_the_format_cannot_hold_are_refused(tmp_path):
    with pytest.raises(ValueError):
        RecordingWriter(tmp_path / "x.csv", ["t"])
    with pytest.raises(ValueError):
        RecordingWriter(tmp_path / "y.csv", ["a#quality"])


# ---------------------------------------------------------------------------------------------
# malformed files: clear errors with line numbers
# ---------------------------------------------------------------------------------------------
GOOD_HEAD = "t,a,a#quality\n"


@pytest.mark.parametrize(
    "body, match",
    [
        (GOOD_HEAD + "0,1,good\n1,2\n2,3,good\n", r"line 3: 2 fields, the header has 3"),
        (GOOD_HEAD + "0,1,good\n1,2,good,extra\n", r"line 3: 4 fields"),
        (GOOD_HEAD + "0,1,good\n1,abc,good\n", r"line 3: column 'a': 'abc' is not a number"),
        (GOOD_HEAD + '0,1,good\n1,"2,5",good\n', r"line 3: .*decimal comma"),
        (GOOD_HEAD + "0,1,good\n1,2,fine\n", r"line 3: column 'a#quality': quality 'fine'"),
        (GOOD_HEAD + "5,1,good\n4,2,good\n", r"line 3: time goes backwards"),
        (GOOD_HEAD + "0,1,good\n,2,good\n", r"line 3: column 't': empty time"),
        (GOOD_HEAD + "0,1,good\nyesterday,2,good\n", r"line 3: .*neither seconds nor an ISO 8601"),
        ("time,a\n0,1\n", r"line 1: no time column 't'"),
        ("t,a,a\n0,1,2\n", r"line 1: columns 2 and 3 are both 'a'"),
        ("t,a,b#quality\n0,1,good\n", r"line 1: quality column 'b#quality' has no value column 'b'"),
        ("t;a;b\n0;1;2\n", r"semicolon-separated"),
        ("t,a,,b\n0,1,2,3\n", r"line 1: column 3 has no name"),
        (GOOD_HEAD, r"no data rows"),
        ("", r"empty file"),
    ],
)
def test_malformed_files_are_refused_with_the_line(tmp_path, body, match):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(RecordingError, match=match):
        read_recording(path)


def test_a_last_line_cut_off_by_a_killed_writer_is_dropped_with_a_notice(tmp_path):
    path = tmp_path / "cut.csv"
    path.write_text(GOOD_HEAD + "0,1,good\n1,2,good\n2,3")  # no newline: the writer died mid-line
    rec = read_recording(path)
    assert rec.t.tolist() == [0.0, 1.0]
    assert any("line 4" in n and "cut off" in n for n in rec.notices)


def test_not_utf8_and_a_missing_file_are_clear_errors(tmp_path):
    path = tmp_path / "latin1.csv"
    path.write_bytes(b"t,temp\xe9rature\n0,1\n")
    with pytest.raises(RecordingError, match="not UTF-8"):
        read_recording(path)
    with pytest.raises(RecordingError, match="cannot open"):
        read_recording(tmp_path / "nope.csv")


# ---------------------------------------------------------------------------------------------
# the column map: vendor columns, time in other units or as date-times
# ---------------------------------------------------------------------------------------------
def test_a_labview_export_is_read_through_a_column_map(tmp_path):
    path = tmp_path / "labview.csv"
    path.write_text(
        "\ufeffTime (min), Slice1_TC_N ,Slice1_TC_K,Slice1_TC_N_status,Comment\n"
        "0,812.5,300.1,good,x\n"
        "0.5,813.0,300.2,Uncertain,y\n"
    )  # BOM, padded names, capitalised label
    cmap = {
        "Time (min)": "t[min]",
        "Slice1_TC_N": "thermal/slice/1/t2",
        "Slice1_TC_K": "thermal/slice/1/t3",
        "Slice1_TC_N_status": "thermal/slice/1/t2#quality",
        "Slice2_TC_N": "thermal/slice/2/t2",
    }
    rec = read_recording(path, cmap, columns={"thermal/slice/1/t2", "thermal/slice/1/t3"})
    np.testing.assert_array_equal(rec.t, [0.0, 30.0])
    assert rec.signals == ["thermal/slice/1/t2", "thermal/slice/1/t3"]  # 'Comment' not asked for
    np.testing.assert_array_equal(rec.values["thermal/slice/1/t2"], [812.5, 813.0])
    np.testing.assert_array_equal(rec.quality["thermal/slice/1/t2"], [GOOD, UNCERTAIN])
    assert any("Slice2_TC_N" in n for n in rec.notices)  # a map entry the file does not have


def test_iso_8601_times_are_unix_seconds_utc_unless_given_an_offset(tmp_path):
    path = tmp_path / "iso.csv"
    path.write_text(
        "Timestamp,Slice1_TC_N\n2025-03-01T12:00:00,1\n2025-03-01 12:00:10.5,2\n"
        "2025-03-01T13:00:20+01:00,3\n2025-03-01T12:00:30Z,4\n"
    )
    rec = read_recording(path, {"Timestamp": "t", "Slice1_TC_N": "thermal/slice/1/t2"})
    np.testing.assert_allclose(rec.t - 1740830400.0, [0.0, 10.5, 20.0, 30.0])


def test_column_maps_load_from_toml(tmp_path):
    flat = tmp_path / "flat.toml"
    flat.write_text('"Slice1_TC_N" = "thermal/slice/1/t2"\nTime = "t"\n')
    table = tmp_path / "table.toml"
    table.write_text('[columns]\n"Slice1_TC_N" = "thermal/slice/1/t2"\n')
    assert load_column_map(flat) == {"Slice1_TC_N": "thermal/slice/1/t2", "Time": "t"}
    assert load_column_map(table) == {"Slice1_TC_N": "thermal/slice/1/t2"}
    bad = tmp_path / "bad.toml"
    bad.write_text("x = 3\n")
    with pytest.raises(RecordingError, match="must be a string"):
        load_column_map(bad)


def test_from_arrays_treats_nan_without_quality_as_no_sample():
    rec = Recording.from_arrays([0.0, 1.0], {"a": [1.0, np.nan]})
    np.testing.assert_array_equal(rec.quality["a"], [GOOD, NO_SAMPLE])


# ---------------------------------------------------------------------------------------------
# the recorder's handling of bus samples (kilnd record, without zenoh)
# ---------------------------------------------------------------------------------------------
def payload(value, quality="good", ts=T0, **extra) -> bytes:
    return json.dumps({"value": value, "unit": "degC", "quality": quality, "ts": ts, **extra}).encode()


def test_the_prefix_is_the_part_before_the_first_signal_root():
    assert split_key("kiln/lab/thermal/slice/1/t2") == ("kiln/lab", "thermal/slice/1/t2")
    assert split_key("kiln/lab/sim/thermal/slice/1/t1") == ("kiln/lab", "sim/thermal/slice/1/t1")
    assert split_key("plant/sim/kiln1/drive/speed") == ("plant/sim/kiln1", "drive/speed")
    assert split_key("kiln/lab/status/loop/drive") == ("kiln/lab", "status/loop/drive")
    assert split_key("some/other/thing") is None


def test_the_sink_strips_the_prefix_skips_status_and_other_daemons(tmp_path):
    notes = []
    w = RecordingWriter(tmp_path / "s.csv", None, warmup_s=0.0, hold_s=0.0)
    sink = SampleSink(w, note=notes.append)
    assert sink.handle("kiln/lab/thermal/slice/1/t1_hat", payload(901.5, std=2.5))
    assert sink.handle("kiln/lab/sim/thermal/slice/1/t1", payload(900.0))
    assert sink.handle("kiln/lab/thermal/slice/1/t2", payload(None, "bad"))
    assert not sink.handle("kiln/lab/status/loop/thermal", json.dumps({"cycles": 3}).encode())
    for _ in range(2):
        assert not sink.handle("kiln/k2/thermal/slice/1/t2", payload(1.0))
        assert not sink.handle("kiln/lab/thermal/slice/1/t3", b"not json")
        assert not sink.handle("kiln/lab/thermal/slice/1/t4", json.dumps({"value": 1.0}).encode())
    assert sink.prefix == "kiln/lab" and sink.status == 1
    assert sum("kiln/k2" in n for n in notes) == 1  # once, however often
    assert sum("thermal/slice/1/t3" in n for n in notes) == 1
    assert sum("thermal/slice/1/t4" in n and "ts" in n for n in notes) == 1
    w.close()
    rec = read_recording(tmp_path / "s.csv")
    assert set(rec.signals) == {
        "thermal/slice/1/t1_hat",
        "thermal/slice/1/t1_hat#std",
        "sim/thermal/slice/1/t1",
        "thermal/slice/1/t2",
    }
    assert rec.quality["thermal/slice/1/t2"].tolist() == [BAD]
    assert rec.values["thermal/slice/1/t1_hat#std"].tolist() == [2.5]


def test_a_given_prefix_is_used_as_is(tmp_path):
    w = RecordingWriter(tmp_path / "p.csv", None, warmup_s=0.0, hold_s=0.0)
    sink = SampleSink(w, prefix="plant/sim/kiln1/")
    assert sink.handle("plant/sim/kiln1/thermal/slice/1/t2", payload(5.0))
    assert not sink.handle("plant/other/thermal/slice/1/t2", payload(5.0))
    w.close()
    assert read_recording(tmp_path / "p.csv").signals == ["thermal/slice/1/t2"]


# ---------------------------------------------------------------------------------------------
# the column-wise reader gives what the careful one gives
# ---------------------------------------------------------------------------------------------
def _same(a: Recording, b: Recording) -> None:
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.lines, b.lines)
    assert a.signals == b.signals and a.notices == b.notices
    for name in a.signals:
        np.testing.assert_array_equal(a.values[name], b.values[name])  # NaN where NaN
        np.testing.assert_array_equal(a.quality[name], b.quality[name])
        assert a.quality[name].dtype == b.quality[name].dtype == np.int8


FAST_CASES = {
    # kilnd's own: qualities, empty cells (another task's row), a sample without a value, std
    "own": "t,a,a#quality,b,b#quality,a#std\n"
    "1765555200.5,812.25,good,,,0.5\n1765555201.0,,,7.0,uncertain,\n1765555201.5,,bad,8.5,,\n"
    "1765555202.0,-1e-300,bad,inf,good,0.25\n",
    # labels as an export spells them, numbers with spaces around
    "labels": "t,a,a#quality\n0, 1.5 ,Good\n1,2.5, BAD\n2,3.5,uncertain\n3,4,\n",
    # no quality columns at all, ints and exponents
    "plain": "t,x,y\n0,1,2e3\n10,-4,5.5E-2\n20,,7\n",
    "iso": "Timestamp,Slice1_TC_N\n2025-03-01T12:00:00,1\n2025-03-01 12:00:10.5,2\n"
    "2025-03-01T13:00:20+01:00,3\n2025-03-01T12:00:30Z,4\n",
    "minutes": "\ufeffTime (min), Slice1_TC_N ,Slice1_TC_N_status\n0,812.5,good\n0.5,813.0,Uncertain\n",
}
FAST_MAPS = {
    "iso": {"Timestamp": "t", "Slice1_TC_N": "thermal/slice/1/t2"},
    "minutes": {"Time (min)": "t[min]", "Slice1_TC_N": "s", "Slice1_TC_N_status": "s#quality", "gone": "g"},
}


@pytest.mark.parametrize("case", sorted(FAST_CASES))
def test_the_column_reader_equals_the_careful_reader(tmp_path, monkeypatch, case):
    from kilnd.tools import csv_fast

    path = tmp_path / f"{case}.csv"
    path.write_text(FAST_CASES[case], encoding="utf-8")
    cmap = FAST_MAPS.get(case, {})
    assert csv_fast.read_fast(str(path), cmap, None) is not None  # this reader takes the file
    _same(read_recording(path, cmap), read_recording(path, cmap, careful=True))
    if case == "own":
        _same(read_recording(path, columns={"b"}), read_recording(path, columns={"b"}, careful=True))
    monkeypatch.setattr(csv_fast, "BLOCK_CHARS", 24)  # a block of a line or two: many blocks
    _same(read_recording(path, cmap), read_recording(path, cmap, careful=True))


@pytest.mark.parametrize(
    "body",
    [
        'a,b\n"0",1\n',  # quotes
        "t,a\r\n0,1\r\n1,2\r\n",  # CRLF
        "t,a\n0,1\n\n1,2\n",  # a blank line
        "t,a\n0,1\n1,2",  # the last line cut off
        "t,a\n0,1\n1, \n",  # a blank but not empty cell
    ],
)
def test_files_out_of_the_ordinary_go_to_the_careful_reader(tmp_path, body):
    from kilnd.tools import csv_fast

    path = tmp_path / "odd.csv"
    path.write_text(body, encoding="utf-8", newline="")
    assert csv_fast.read_fast(str(path), {}, None) is None
    try:
        careful = read_recording(path, careful=True)
    except RecordingError as exc:
        with pytest.raises(RecordingError, match=str(exc).split(": ", 1)[1][:20]):
            read_recording(path)
    else:
        _same(read_recording(path), careful)
