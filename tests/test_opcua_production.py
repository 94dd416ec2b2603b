"""`kilnd opcua` against the production kiln's daemon: `kilnd run config/production-kiln.toml`
(simulated backend, its own Zenoh port and prefix) and the gateway as processes, a real asyncua
client reading what a DCS would: the scanner's profile and T_I hat per section as arrays, the
sections' own nodes, the burning zone; each compared with what the daemon published (a Zenoh
subscriber beside the gateway) for the same revolution."""

from __future__ import annotations

import asyncio
import math
import time
from datetime import UTC

import numpy as np
import pytest
from asyncua import Client, ua
from conftest import _free_port, wait_until
from daemon_process import Collector, Proc, kilnd_args, production_config, subscriber_session

from kilnd.apps.opcua import mapping
from kilnd.config import load_config
from kilnd.signals.profiles import parse_profile

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # a daemon and a gateway, a minute

N = 28
POINTS = 1000  # the scanner's points per revolution
TYRES_M = (8.75, 33.75, 61.25)
STALE_S = 10.0  # the gateway's default --stale: shorter than a revolution at 4 rpm (15 s)


@pytest.fixture
def production(tmp_path, key_prefix):
    """(config, prefix, gateway URL, a Collector of what the daemon publishes, daemon, gateway)."""
    zport = _free_port()
    cfg = production_config(tmp_path, key_prefix, zport)
    endpoint = f"tcp/127.0.0.1:{zport}"
    url = f"opc.tcp://127.0.0.1:{_free_port()}/kilnd"
    daemon = Proc(kilnd_args("run", str(cfg), "--duration", "200"))
    got = Collector()
    bus = gateway = None
    try:
        bus = subscriber_session(endpoint)
        bus.declare_subscriber(f"{key_prefix}/**", got)
        gateway = Proc(
            kilnd_args(
                "opcua",
                str(cfg),  # the prefix and the endpoint from the daemon's own config
                "--endpoint",
                url,
                "--state-dir",
                str(tmp_path / "state"),
                "--allow-anonymous",
                "--allow-no-security",
            )
        )
        assert wait_until(lambda: "serving" in gateway.text() or gateway.p.poll() is not None, 60.0)
        assert gateway.p.poll() is None, gateway.text()
        yield load_config(cfg), key_prefix, url, got, daemon, gateway
    finally:
        rc = gateway.stop() if gateway is not None else 0
        daemon.stop()
        if bus is not None:
            bus.close()
        print(gateway.text()[-3000:] if gateway is not None else "", daemon.text()[-3000:])
    assert rc == 0 and "Traceback" not in gateway.text(), gateway.text()[-3000:]


def _sample_at(got: Collector, key: str, when) -> dict | None:
    """The bus sample of ``key`` whose ts is the OPC UA SourceTimestamp ``when``."""
    t = when.replace(tzinfo=UTC).timestamp()
    with got.lock:
        for _, payload in reversed(got.samples[key]):
            if math.isclose(payload["ts"], t, abs_tol=1e-3):
                return payload
    return None


def test_the_production_kiln_through_the_gateway(production):
    cfg, prefix, url, got, daemon, gateway = production
    centres = cfg.sections.centres()
    scanner = f"{prefix}/status/scanner"

    def revolutions() -> int:
        return got.last(scanner)["revolutions"] if scanner in got.keys() else 0

    # two revolutions on the bus: the observers have started and stepped once
    assert wait_until(lambda: revolutions() >= 2, 90.0), (got.keys(), daemon.text()[-2000:])

    async def main():
        async with Client(url, timeout=20) as c:
            ns = await c.get_namespace_index(mapping.NAMESPACE_URI)

            def node(key: str, field: str | None = None):
                return c.get_node(mapping.node_id(f"{prefix}/{key}", ns, field))

            async def dv(key: str, field: str | None = None) -> ua.DataValue:
                return await node(key, field).read_data_value(raise_on_bad_status=False)

            async def revolution(key: str) -> int | None:
                try:
                    return (await dv(key, "Revolution")).Value.Value
                except ua.UaError:  # not made yet
                    return None

            # the gateway shows the revolution the bus has (both profiles)
            deadline = time.monotonic() + 30.0
            while not (
                await revolution("shell/profile")
                == await revolution("thermal/profile/ti_hat")
                == got.last(scanner)["revolution"]
            ):
                assert time.monotonic() < deadline, gateway.text()[-2000:]
                await asyncio.sleep(0.2)

            # -- the profiles: one Read of a revolution, the arrays the daemon published ----------
            for key, length in (("shell/profile", POINTS), ("thermal/profile/ti_hat", N)):
                values, positions, quality, rev = await c.read_values(
                    [node(key, f) for f in ("Values", "Positions", "Quality", "Revolution")]
                )
                vdv = await dv(key, "Values")
                sent = next(p for _, p in reversed(got.samples[f"{prefix}/{key}"]) if p["revolution"] == rev)
                z, v, q, unit, ts, _ = parse_profile(sent)
                assert len(values) == len(positions) == len(quality) == length, key
                np.testing.assert_array_equal(np.array(positions), z)
                np.testing.assert_array_equal(np.array(values), v)  # NaN where the bus had null
                assert list(quality) == q.tolist()
                assert vdv.SourceTimestamp.replace(tzinfo=UTC).timestamp() == pytest.approx(ts, abs=1e-3)
                worst = ("good", "uncertain", "bad")[int(q[np.isfinite(v)].max())]
                assert vdv.StatusCode.value == mapping.quality_status(worst), (key, vdv.StatusCode)
                eu = await (await node(key, "Values").get_child(["0:EngineeringUnits"])).read_value()
                assert eu.DisplayName.Text == "°C" and unit == "degC"
            z = np.array((await dv("shell/profile", "Positions")).Value.Value)
            v = np.array((await dv("shell/profile", "Values")).Value.Value)
            q = np.array((await dv("shell/profile", "Quality")).Value.Value)
            assert z[0] == pytest.approx(0.0, abs=0.01) and z[-1] > 69.9 and np.all(np.diff(z) > 0)
            for zt in TYRES_M:  # the scanner cannot see under a tyre
                behind = np.abs(z - zt) < 0.6
                assert np.all(np.isnan(v[behind])) and np.all(q[behind] == 2)
            assert np.mean(q == 0) > 0.85 and 150.0 < np.nanmean(v) < 450.0
            zi = np.array((await dv("thermal/profile/ti_hat", "Positions")).Value.Value)
            vi = np.array((await dv("thermal/profile/ti_hat", "Values")).Value.Value)
            np.testing.assert_allclose(zi, centres)
            assert np.all((vi > 150.0) & (vi < 1700.0)), vi

            # -- every section's own nodes, at the documented browse path ------------------------
            kiln = await c.nodes.objects.get_child([f"{ns}:Kiln({prefix})", f"{ns}:Thermal"])
            for n in (1, N):
                for field, name in (("ts", "Ts"), ("ti_hat", "Ti_hat"), ("q_hat", "Q_hat")):
                    key = f"thermal/section/{n}/{field}"
                    var = await kiln.get_child([f"{ns}:Section{n:02d}", f"{ns}:{name}"])
                    assert var.nodeid == node(key).nodeid
                    d = await var.read_data_value(raise_on_bad_status=False)
                    sent = _sample_at(got, f"{prefix}/{key}", d.SourceTimestamp)
                    assert sent is not None, (key, d)
                    assert d.Value.Value == pytest.approx(sent["value"]) and math.isfinite(d.Value.Value)
                    assert d.StatusCode.value == mapping.quality_status(sent["quality"]), (key, d.StatusCode, sent)
                    if field == "ti_hat":  # the Kalman filter's std beside it
                        std = (
                            await (await var.get_child([f"{ns}:Std"])).read_data_value(raise_on_bad_status=False)
                        ).Value.Value
                        assert std == pytest.approx(sent["std"]) and std > 0.0
                        assert 150.0 < d.Value.Value < 1700.0
                        assert d.Value.Value == pytest.approx(vi[n - 1], abs=0.05)  # the profile's, rounded
                    if field == "ts":
                        assert 150.0 < d.Value.Value < 450.0

            # -- the burning zone: the hottest section's T_I hat, where it is --------------------
            bzt = await dv("thermal/bzt_hat")
            sent = _sample_at(got, f"{prefix}/thermal/bzt_hat", bzt.SourceTimestamp)
            assert sent is not None and bzt.Value.Value == pytest.approx(sent["value"])
            assert bzt.StatusCode.value == mapping.quality_status(sent["quality"])
            section = (await dv("thermal/bzt_hat", "Section")).Value.Value
            position = (await dv("thermal/bzt_hat", "PositionM")).Value.Value
            assert section == sent["section"] and position == pytest.approx(centres[int(section) - 1])
            assert bzt.Value.Value == pytest.approx(float(np.max(vi)), abs=0.05)

            # -- a revolution's values stay as published until the next one (15 s here), though
            # that is longer than --stale: the daemon publishes them once a revolution
            rev = await revolution("thermal/profile/ti_hat")
            deadline = time.monotonic() + 30.0
            while await revolution("thermal/profile/ti_hat") == rev:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.1)
            rev = await revolution("thermal/profile/ti_hat")
            await asyncio.sleep(STALE_S + 2.5)  # the gateway sweeps once a second
            assert await revolution("thermal/profile/ti_hat") == rev  # still the same revolution
            for key in ("thermal/section/1/ti_hat", f"thermal/section/{N}/ts", "thermal/bzt_hat"):
                d = await dv(key)
                sent = _sample_at(got, f"{prefix}/{key}", d.SourceTimestamp)
                assert sent is not None, key
                assert d.StatusCode.value == mapping.quality_status(sent["quality"]), (key, d.StatusCode)
            assert (await dv("shell/profile", "Values")).StatusCode.value != mapping.STALE

    asyncio.run(main())
    assert daemon.p.poll() is None, daemon.text()[-2000:]
