"""`postgresql://...?prefix=P&from=T0&to=T1` as a recording: the same Recording as the CSV of the
same samples, and `kilnd replay`, `kilnd estimate` and `kilnd plot` on it, against a real
PostgreSQL that the historian's own writer filled."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from pg_cluster import PgCluster, pg_unavailable
from test_replay import estimate_config, keep, lab, run_virtual, thesis_kiln

from kilnd.apps.historian.spool import Backlog, Batch, Spool
from kilnd.apps.historian.writer import Writer
from kilnd.bus.time_range import format_instant
from kilnd.config import load_config
from kilnd.signals.quality import LABELS
from kilnd.tools.common import load_recording
from kilnd.tools.csv_format import read_recording, write_history
from kilnd.tools.estimate import main as estimate_main
from kilnd.tools.plot import main as plot_main
from kilnd.tools.replay import main as replay_main
from kilnd.tools.replay import replay

pytestmark = [pytest.mark.integration, pytest.mark.slow]

PREFIX = "kiln/7"


@pytest.fixture(scope="module")
def pg():
    why = pg_unavailable()
    if why:
        pytest.fail(why)
    from kilnd.apps.historian.main import main as historian_main

    cluster = PgCluster()
    assert historian_main(["--db", cluster.url, "--init"]) == 0
    yield cluster
    cluster.close()


def store(url: str, history: dict, prefix: str, tmp: Path, extra_rows: list | None = None) -> int:
    """Samples {signal: [(ts, value, quality)]} into the database through the historian's writer."""
    rows = [
        (f"{prefix}/{name}", ts, None if v is None else float(v), LABELS.index(q), "", None, None)
        for name, samples in history.items()
        for ts, v, q in samples
    ] + (extra_rows or [])
    writer = Writer(url, Backlog(Spool(tmp, 1 << 30), memory=1000), "test")
    writer.start()
    for i in range(0, len(rows), 20_000):
        writer.backlog.put(Batch(rows[i : i + 20_000], time.time()))
    deadline = time.monotonic() + 60
    while writer.rows < len(rows) and time.monotonic() < deadline:
        time.sleep(0.05)
    writer.stop()
    assert writer.rows == len(rows), writer.counters()
    return len(rows)


def source(url: str, prefix: str, t0: float, t1: float | None = None) -> str:
    to = "" if t1 is None else f"&to={format_instant(t1)}"
    return f"{url}?prefix={prefix}&from={format_instant(t0)}{to}"


@pytest.fixture(scope="module")
def thermal(pg, tmp_path_factory):
    """A virtual two minutes of the lab kiln's thermal task: its CSV, and the same in the database
    under kiln/7 (with another kiln's samples and a status object beside them)."""
    tmp = tmp_path_factory.mktemp("thermal")
    _, pub = run_virtual(lab(), 120.0)
    hist = keep(pub.history, "thermal/", "burner/", "pyrometer/")
    csv = tmp / "thermal.csv"
    write_history(csv, hist)
    t = [ts for s in hist.values() for ts, _, _ in s]
    other = [("kiln/8/thermal/slice/1/t2", t[0], 1.0, 0, "degC", None, None)]
    status = [(f"{PREFIX}/status/loop/thermal", t[0], None, None, None, None, {"cycles": 1})]
    store(pg.url, hist, PREFIX, tmp / "spool", other + status)
    return csv, min(t), max(t)


def test_the_database_gives_the_recording_its_csv_gives(pg, thermal):
    csv, t0, t1 = thermal
    from_csv = read_recording(csv)
    from_db = load_recording(source(pg.url, PREFIX, t0 - 1, t1 + 1), None)
    assert from_db.signals and sorted(from_db.signals) == sorted(from_csv.signals)  # kiln/8 and status/ left out
    np.testing.assert_allclose(from_db.t, from_csv.t, rtol=0, atol=1e-6)
    for name in from_csv.signals:
        np.testing.assert_array_equal(from_db.quality[name], from_csv.quality[name], err_msg=name)
        np.testing.assert_allclose(from_db.values[name], from_csv.values[name], rtol=0, atol=0, err_msg=name)
    # a time range and a column filter
    part = load_recording(source(pg.url, PREFIX, t0 + 10, t0 + 20), None, columns={"thermal/slice/2/t2"})
    assert part.signals == ["thermal/slice/2/t2"] and len(part) == 11 and part.t[0] >= t0 + 10 - 1e-6


def test_replay_of_the_database_is_replay_of_the_csv(pg, thermal, tmp_path):
    csv, t0, t1 = thermal
    assert replay_main([source(pg.url, PREFIX, t0, t1), "--out", str(tmp_path / "db.csv"), "--no-progress"]) == 0
    replay(load_config(), read_recording(csv), tmp_path / "csv.csv")
    a, b = read_recording(tmp_path / "db.csv"), read_recording(tmp_path / "csv.csv")
    assert a.signals == b.signals and len(a) == len(b) == 121
    for name in a.signals:
        np.testing.assert_allclose(a.values[name], b.values[name], rtol=0, atol=1e-6, err_msg=name)


def test_plot_draws_the_database(pg, thermal, tmp_path, capsys):
    _, t0, t1 = thermal
    assert plot_main([source(pg.url, PREFIX, t0, t1), "--out", str(tmp_path)]) == 0
    written = {p.name for p in tmp_path.glob("*.png")}
    assert {"temperatures.png", "t1.png", "heat_rate.png"} <= written
    assert "wrote" in capsys.readouterr().err


def test_estimate_reads_the_database_as_it_reads_a_csv(pg, tmp_path, capsys):
    fuel = [[0.0, 1.0], [25.0, 3.0], [50.0, 1.5], [75.0, 2.5], [100.0, 0.8]]
    _, pub = run_virtual(thesis_kiln("ambient", fuel), 120.0)
    hist = keep(pub.history, "thermal/", "burner/", "sim/thermal/")
    write_history(tmp_path / "steps.csv", hist)
    store(pg.url, hist, "kiln/est", tmp_path / "spool")
    t = [ts for s in hist.values() for ts, _, _ in s]
    cfg = str(estimate_config(tmp_path))
    assert estimate_main([str(tmp_path / "steps.csv"), cfg, "--slices", "3"]) == 0
    from_csv = capsys.readouterr().out
    assert estimate_main([source(pg.url, "kiln/est", min(t), max(t)), cfg, "--slices", "3"]) == 0
    from_db = capsys.readouterr().out
    assert "kilnd estimate: postgresql://" in from_db.splitlines()[0]
    assert from_db.splitlines()[1:] == from_csv.splitlines()[1:]  # the same estimates, to the digit


@pytest.mark.parametrize(
    ("query", "why"),
    [
        ("?from=now(-1h)", "give the kiln's prefix"),
        ("?prefix=kiln/7", "give from="),
        ("?prefix=kiln/7&from=1750000000", "not an instant"),
        ("?prefix=kiln/7&from=now()&to=now(-1h)", "is before from"),
        ("?prefix=kiln/nobody&from=now(-1h)", "no samples of kiln/nobody"),
    ],
)
def test_a_bad_source_is_one_clear_line_and_exit_2(pg, query, why, capsys):
    assert plot_main([pg.url + query, "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err
    assert why in err and "Traceback" not in err and err.count("\n") == 1


def test_a_database_without_the_schema_or_not_there_is_a_clear_error(tmp_path, capsys):
    cluster = PgCluster()
    try:
        assert replay_main([cluster.url + "?prefix=kiln/1&from=now(-1h)", "--out", str(tmp_path / "o.csv")]) == 2
        assert "no kilnd schema" in capsys.readouterr().err
    finally:
        cluster.close()
    assert replay_main([cluster.url + "?prefix=kiln/1&from=now(-1h)", "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert "Connection refused" in err and "Traceback" not in err
