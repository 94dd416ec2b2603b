"""The historian's pieces that need no database or bus: batching, the spool, the ordered
backlog, and what a history query asks for."""

from __future__ import annotations

import time

import pytest

from kilnd.apps.historian.intake import Batcher, Intake
from kilnd.apps.historian.selector import bucket_sql, count_sql, history_query, sample_sql
from kilnd.apps.historian.spool import Backlog, Batch, Spool, SpoolError
from kilnd.bus.time_range import TimeRangeError

NOW = 1765555200.0


def rows(n: int, start: int = 0) -> list[tuple]:
    return [(f"kiln/1/x/{i % 3}", NOW + i, float(i), 0, "degC", None, None) for i in range(start, start + n)]


def test_a_spooled_batch_survives_the_process_and_reads_back(tmp_path):
    s = Spool(tmp_path, 1 << 20)
    b = Batch(rows(5) + [("kiln/1/p", NOW, None, None, None, None, {"values": [1.0, None]})], NOW)
    assert s.add(b) and b.path is not None and s.bytes == b.nbytes > 0
    (tmp_path / "x.tmp").write_bytes(b"half a batch")  # a write a crash cut short
    again = Spool(tmp_path, 1 << 20)
    assert len(again) == 1 and not (tmp_path / "x.tmp").exists()
    [back] = again.peek(1000)
    assert back.id == b.id and back.rows == b.rows and back.uncertain  # may be in the database already
    again.remove(back)
    assert len(again) == 0 and again.bytes == 0 and not list(tmp_path.glob("*.batch"))


def test_an_unreadable_spool_file_is_set_aside_not_retried(tmp_path):
    s = Spool(tmp_path, 1 << 20)
    s.add(Batch(rows(3), NOW))
    s.add(Batch(rows(3, 3), NOW + 1))
    first = sorted(tmp_path.glob("*.batch"))[0]
    first.write_bytes(b"{not json")
    s2 = Spool(tmp_path, 1 << 20)
    got = s2.peek(1000)
    assert [len(b) for b in got] == [3] and got[0].rows[0][1] == NOW + 3
    assert s2.corrupt == 1 and first.with_suffix(".bad").exists() and len(s2) == 1


def test_the_spool_refuses_what_passes_its_bound(tmp_path):
    s = Spool(tmp_path, 2000)
    added = [s.add(Batch(rows(10, 10 * k), NOW + k)) for k in range(10)]
    assert added[0] and not all(added) and s.bytes <= 2000


def test_a_spool_directory_that_cannot_be_made_is_a_clear_error(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(SpoolError, match="spool directory"):
        Spool(tmp_path / "file" / "spool", 1000)


def test_the_backlog_keeps_batches_in_order_through_memory_and_spool(tmp_path):
    bl = Backlog(Spool(tmp_path, 1 << 20), memory=2)
    batches = [Batch(rows(2, 2 * k), NOW + k) for k in range(6)]
    for b in batches[:3]:
        bl.put(b)  # two in memory, the third to disk
    assert bl.stats()["memory_batches"] == 2 and bl.stats()["spool_batches"] == 1
    taken = bl.take(3, 0.0)
    assert [b.id for b in taken] == [batches[0].id]  # 2 rows + 2 would pass max_rows=3
    bl.done(taken)
    bl.put(batches[3])  # something is spooled: new batches queue behind it on disk
    assert bl.stats()["memory_batches"] == 1 and bl.stats()["spool_batches"] == 2
    order = []
    while True:
        got = bl.take(100, 0.0)
        if not got:
            break
        order += [b.rows[0][1] for b in got]
        bl.done(got)
    assert order == [NOW + 2, NOW + 4, NOW + 6]  # batches 1, 2, 3 in the order they were made
    for b in batches[4:]:
        bl.put(b)  # the spool is empty again: memory
    assert bl.stats()["memory_batches"] == 2
    assert bl.spill() == 4 and bl.stats()["memory_batches"] == 0
    assert [b.rows[0][1] for b in Spool(tmp_path, 1 << 20).peek(100)] == [NOW + 8, NOW + 10]


def test_the_backlog_counts_what_the_full_spool_cannot_take(tmp_path):
    bl = Backlog(Spool(tmp_path, 600), memory=1)
    for k in range(6):
        bl.put(Batch(rows(5, 5 * k), NOW + k))
    st = bl.stats()
    assert st["dropped"] > 0 and st["spool_bytes"] <= 600
    assert st["memory_rows"] + st["dropped"] + sum(len(b) for b in bl.spool.peek(1000)) == 30


class _Sample:
    def __init__(self, key: str, payload: bytes, kind: str = "put") -> None:
        self.key_expr, self.kind, self.timestamp = key, kind, None
        self.payload = type("P", (), {"to_bytes": lambda self_: payload})()


def test_the_callback_only_queues_and_drops_beyond_its_bound_counting():
    intake = Intake(max_queue=3, delete_kind="delete")
    for i in range(5):
        intake.on_sample(_Sample("kiln/1/a", b'{"value": %d, "ts": 1.0}' % i))
    intake.on_sample(_Sample("kiln/1/a", b"", kind="delete"))
    assert (len(intake.queue), intake.received, intake.dropped, intake.ignored) == (3, 3, 2, 1)


def test_the_batcher_decodes_batches_and_counts_what_it_cannot_store(tmp_path):
    intake = Intake(max_queue=100)
    bl = Backlog(Spool(tmp_path, 1 << 20), memory=10)
    for payload in (b'{"value": 1.5, "ts": 10.0}', b"junk", b'{"value": 2.0, "ts": 1e300}', b'{"v": 1}'):
        intake.on_sample(_Sample("kiln/1/a", payload))
    batcher = Batcher(intake, bl, batch_s=0.01)
    batcher.start()
    batcher.stop()
    [batch] = bl.take(100, 0.0)
    assert batcher.rejected == 2 and [r[1] for r in batch.rows][0] == 10.0 and len(batch) == 2
    assert batch.rows[1][6] == {"v": 1} and batch.first_rt <= time.time()


def test_a_history_query_is_its_time_range_limit_and_step():
    assert history_query("", NOW, 100) is None and history_query("_limit=5", NOW, 100) is None
    q = history_query("_time=[now(-1h);30m];_limit=10;step=1m", NOW, 100)
    assert (q.time.start, q.time.end, q.limit, q.step) == (NOW - 3600, NOW - 1800, 10, 60.0)
    for raw, why in (
        ("_time=[now(-1h)..];_limit=0", "_limit"),
        ("_time=[now(-1h)..];_limit=x", "_limit"),
        ("_time=[now(-1h)..];_limit=101", "at most 100"),
        ("_time=[now(-1h)..];step=0", "step"),
        ("_time=[yesterday..]", "not an instant"),
        ("_time=[..];_time=[..]", "twice"),
    ):
        with pytest.raises(TimeRangeError, match=why):
            history_query(raw, NOW, 100)


def test_the_sql_follows_the_bounds():
    q = history_query("_time=]now(-1h)..now()[", NOW, 100)
    text, params = sample_sql([1, 2], q, 7)
    assert "s.ts > %(lo)s" in text and "s.ts < %(hi)s" in text and params["n"] == 7 and params["ids"] == [1, 2]
    text, params = sample_sql([1], history_query("_time=[..]", NOW, 100), 7)
    assert "lo" not in params and "hi" not in params and "ORDER BY s.ts" in text
    text, params = bucket_sql([1], history_query("_time=[now(-1h)..];step=10s", NOW, 100), 5)
    assert "GROUP BY" in text and params["step"] == 10.0 and "s.ts >= %(lo)s" in text
    text, params = count_sql([1], history_query("_time=[now(-1h)..]", NOW, 100), 101)
    assert text.startswith("SELECT count(*)") and params["n"] == 101
