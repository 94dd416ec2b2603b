"""`kilnd opcua` with axial profiles: a profile on the bus becomes array variables, read and
subscribed to by a real asyncua client (the gateway a separate process, Zenoh on loopback)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from asyncua import Client, ua
from conftest import _free_port, wait_until

from kilnd.apps.opcua import mapping
from kilnd.signals.profiles import profile_payload
from kilnd.signals.quality import Quality

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # a gateway process, seconds to start

REPO = Path(__file__).resolve().parents[1]
GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
T0 = 1765555200.0


def _profile(rev: int, n: int = 800):
    z = np.linspace(0.0, 70.0, n)
    t = 220.0 + rev + 0.01 * np.arange(n)
    t[100:130] = np.nan
    q = np.where(np.isnan(t), BAD, GOOD)
    q[500] = UNCERTAIN
    return z, t, q, profile_payload(z, t, "degC", q, T0 + 30.0 * rev, rev)


class Gateway:
    def __init__(self, tmp: Path, prefix: str, zenoh: str) -> None:
        self.url = f"opc.tcp://127.0.0.1:{_free_port()}/kilnd"
        self.lines: list[str] = []
        args = ["opcua", "--prefix", prefix, "--connect", zenoh, "--endpoint", self.url]
        args += ["--state-dir", str(tmp / "state"), "--allow-no-security", "--allow-anonymous", "--stale", "60"]
        self.p = subprocess.Popen(
            [sys.executable, "-m", "kilnd.cli", *args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        threading.Thread(target=lambda: [self.lines.append(x) for x in self.p.stdout], daemon=True).start()

    def stop(self) -> int:
        self.p.terminate()
        try:
            return self.p.wait(20)
        except subprocess.TimeoutExpired:
            self.p.kill()
            return self.p.wait(5)


def test_a_profile_is_array_variables_read_and_subscribed(tmp_path, zenoh_endpoint, key_prefix):
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import open_session
    from kilnd.config.zenoh import ZenohSettings

    session = open_session(ZenohSettings(listen=[zenoh_endpoint], multicast_scouting=False))
    pub = SignalPublisher(session, key_prefix)
    h = pub.declare("shell/profile", "degC")
    gw = Gateway(tmp_path, key_prefix, zenoh_endpoint)
    stop = threading.Event()
    rev = {"n": 0}

    def publish() -> None:  # a revolution every 0.4 s (a kiln: every 15-60 s)
        while not stop.is_set():
            rev["n"] += 1
            pub.put_json(h, _profile(rev["n"])[3])
            stop.wait(0.4)

    try:
        assert wait_until(lambda: any("serving" in x for x in gw.lines) or gw.p.poll() is not None, 60.0)
        assert gw.p.poll() is None, "".join(gw.lines)
        threading.Thread(target=publish, daemon=True).start()

        async def main():
            async with Client(gw.url, timeout=20) as c:
                ns = await c.get_namespace_index(mapping.NAMESPACE_URI)
                key = f"{key_prefix}/shell/profile"

                def node(field: str):
                    return c.get_node(ua.NodeId(f"{key}#{field}", ns))

                deadline = time.monotonic() + 30
                while True:
                    try:
                        dv = await node("Values").read_data_value(raise_on_bad_status=False)
                        if dv.Value is not None and dv.Value.Value:
                            break
                    except ua.UaError:
                        pass
                    assert time.monotonic() < deadline, "".join(gw.lines)
                    await asyncio.sleep(0.2)
                # the browse path is the documented one, and the arrays are one-dimensional
                obj = await c.nodes.objects.get_child([f"{ns}:Kiln({key_prefix})", f"{ns}:Shell", f"{ns}:Profile"])
                assert obj.nodeid == ua.NodeId(key, ns)
                assert await node("Values").read_value_rank() == ua.ValueRank.OneDimension
                assert await node("Values").read_data_type_as_variant_type() == ua.VariantType.Double

                # one Read of a whole revolution: every field from the same sample
                values, positions, quality, revolution, when = await c.read_values(
                    [node(f) for f in ("Values", "Positions", "Quality", "Revolution", "Time")]
                )
                z, t, q, _ = _profile(revolution)
                assert len(values) == 800
                np.testing.assert_array_equal(np.array(values), t)  # NaN where the bus had null
                np.testing.assert_array_equal(np.array(positions), z)
                assert list(quality) == q.tolist()
                assert when.replace(tzinfo=UTC) == datetime.fromtimestamp(T0 + 30.0 * revolution, UTC)
                dv = await node("Values").read_data_value(raise_on_bad_status=False)
                assert dv.StatusCode.value == ua.StatusCodes.UncertainSensorNotAccurate  # point 500
                eu = await (await node("Values").get_child(["0:EngineeringUnits"])).read_value()
                assert eu.DisplayName.Text == "°C"
                eu = await (await node("Positions").get_child(["0:EngineeringUnits"])).read_value()
                assert eu.DisplayName.Text == "m"

                # a subscription gets every new revolution's array
                got: list[tuple[int, list]] = []

                class Handler:
                    def datachange_notification(self, n, val, data):
                        got.append((time.monotonic(), val))

                sub = await c.create_subscription(50, Handler())
                await sub.subscribe_data_change([node("Values")], queuesize=4)
                await asyncio.sleep(2.5)
                await sub.delete()
                arrays = [np.array(v) for _, v in got]
                assert len(arrays) >= 4
                firsts = [a[0] for a in arrays]
                assert all(b > a for a, b in zip(firsts, firsts[1:]))  # 220 + revolution: new ones
                assert all(len(a) == 800 and np.isnan(a[100:130]).all() for a in arrays)

        asyncio.run(main())

        # a revolution with no value at all is Bad as a whole
        stop.set()
        time.sleep(0.5)
        pub.put_json(h, profile_payload([0.0, 1.0], [None, None], "degC", "good", T0, 999))

        async def bad():
            async with Client(gw.url, timeout=20) as c:
                ns = await c.get_namespace_index(mapping.NAMESPACE_URI)
                rev_node = c.get_node(ua.NodeId(f"{key_prefix}/shell/profile#Revolution", ns))
                for _ in range(50):
                    if await rev_node.read_value() == 999:
                        break
                    await asyncio.sleep(0.1)
                dv = await c.get_node(ua.NodeId(f"{key_prefix}/shell/profile#Values", ns)).read_data_value(
                    raise_on_bad_status=False
                )
                assert dv.StatusCode.is_bad()

        asyncio.run(bad())
    finally:
        stop.set()
        rc = gw.stop()
        pub.close()
        session.close()
    out = "".join(gw.lines)
    assert rc == 0 and "Traceback" not in out, out
