"""The tools through `kilnd router`, with the settings docs/plant.md gives (`--connect` the router,
`--mode client`): `kilnd tail`, `kilnd record` and `kilnd opcua` against two `kilnd run` daemons
(kiln/1, kiln/2) that are peers of the router. The dashboard's plant view is
tests/test_dashboard_plant.py's; the historian's, tests/test_plant.py's."""

from __future__ import annotations

import asyncio
import time

import pytest
from conftest import _free_port, wait_until
from plant_procs import Proc, start_router
from test_plant import kiln_config

from kilnd.tools.csv_format import read_recording

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_tail_record_and_opcua_reach_every_kiln_through_the_router(tmp_path):
    pytest.importorskip("asyncua", reason="the opcua extra (part of the test extra)")
    from asyncua import Client, ua

    from kilnd.apps.opcua import mapping

    ep = f"tcp/127.0.0.1:{_free_port()}"
    procs: list[Proc] = []
    try:
        procs.append(start_router(ep))
        for k in (1, 2):
            procs.append(Proc(["run", str(kiln_config(tmp_path, k, ep)), "--duration", "180"]))
        bus = ["--connect", ep, "--mode", "client"]

        # tail: both kilns' alive tokens and signals
        def tail_sees_both() -> bool:
            t = Proc(["tail", "kiln/**", "--once", "--duration", "3", *bus])
            t.p.wait(30)
            out = t.output()
            return all(f"kiln/{k}/status/alive" in out and f"kiln/{k}/drive/speed" in out for k in (1, 2))

        assert wait_until(tail_sees_both, 90.0, poll=1.0)

        # record: one kiln's file from the plant's bus
        out = tmp_path / "kiln2.csv"
        rec = Proc(["record", str(out), "kiln/2/**", *bus, "--duration", "8"])
        assert rec.p.wait(60) == 0, rec.output()
        r = read_recording(out)
        assert "thermal/slice/3/t1_hat" in r and "drive/speed" in r and len(r) > 10

        # opcua: a Kiln object per prefix seen, values from both
        url = f"opc.tcp://127.0.0.1:{_free_port()}/kilnd"
        gw = Proc(
            [
                "opcua",
                *bus,
                "--endpoint",
                url,
                "--state-dir",
                str(tmp_path / "opcua"),
                "--allow-anonymous",
                "--allow-no-security",
            ]
        )
        procs.append(gw)
        assert wait_until(lambda: "serving" in gw.output() or gw.p.poll() is not None, 60.0), gw.output()

        async def read_both() -> dict:
            c = Client(url, timeout=20)
            await c.connect()
            try:
                ns = await c.get_namespace_index(mapping.NAMESPACE_URI)
                values = {}
                deadline = time.monotonic() + 60
                while len(values) < 2 and time.monotonic() < deadline:
                    for k in (1, 2):
                        node = c.get_node(ua.NodeId(f"kiln/{k}/thermal/slice/3/t1_hat", ns))
                        try:
                            dv = await node.read_data_value(raise_on_bad_status=False)
                        except Exception:  # the node is made when its first sample arrives
                            continue
                        if dv.StatusCode.is_good() or dv.StatusCode.is_uncertain():
                            values[k] = dv.Value.Value
                    await asyncio.sleep(0.5)
                return values
            finally:
                await c.disconnect()

        values = asyncio.run(read_both())
        assert set(values) == {1, 2} and all(800 < v < 1600 for v in values.values()), values
    finally:
        for p in procs[::-1]:
            p.stop()
