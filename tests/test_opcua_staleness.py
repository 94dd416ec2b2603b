"""The gateway's staleness rule on its address space (an asyncua server initialised, not
serving): a key silent for --stale is UncertainLastUsableValue, but a key published once a
revolution (the production kiln's sections) only after three of its own intervals."""

from __future__ import annotations

import asyncio
import json

import pytest
from asyncua import Server, ua

from kilnd.apps.opcua import mapping
from kilnd.apps.opcua.space import Space

pytestmark = pytest.mark.slow  # a unit test; asyncua's server takes 2 s to initialise

PREFIX = "kiln/production"


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _sample(value: float, ts: float) -> tuple[bytes, bool]:
    return json.dumps({"value": value, "unit": "degC", "quality": "uncertain", "ts": ts}).encode(), False


def test_a_key_is_stale_after_stale_s_or_three_of_its_own_intervals():
    async def main():
        server = Server()
        await server.init()
        ns = await server.register_namespace(mapping.NAMESPACE_URI)
        clock = Clock()
        space = Space(server, ns, PREFIX, stale_s=10.0, clock=clock)
        fast, rev = f"{PREFIX}/drive/speed", f"{PREFIX}/thermal/section/1/ti_hat"

        async def status(key: str) -> int:
            dv = await server.get_node(mapping.node_id(key, ns)).read_data_value(raise_on_bad_status=False)
            return dv.StatusCode.value

        for i in range(4):  # a revolution every 15 s; the drive's speed all the while
            clock.t = 15.0 * i
            await space.apply({rev: _sample(900.0 + i, 1e9 + clock.t), fast: _sample(2.0, 1e9 + clock.t)})
            for _ in range(14):
                clock.t += 1.0
                await space.apply({fast: _sample(2.0, 1e9 + clock.t)})
                await space.sweep()
            if i == 0:  # its first interval is not known yet: --stale holds
                assert await status(rev) == mapping.STALE
        assert space.stale_after(rev) == 45.0
        assert await status(rev) == ua.StatusCodes.UncertainSensorNotAccurate  # between revolutions
        t_last = clock.t - 14.0
        clock.t = t_last + 44.0
        await space.sweep()
        assert await status(rev) == ua.StatusCodes.UncertainSensorNotAccurate
        assert await status(fast) == mapping.STALE  # silent 30 s: --stale
        clock.t = t_last + 46.0  # three revolutions missed: the daemon or the link is gone
        await space.sweep()
        assert await status(rev) == mapping.STALE
        # back after an outage: the outage is not a revolution's interval
        clock.t += 600.0
        await space.apply({rev: _sample(950.0, 1e9 + clock.t)})
        assert space.stale_after(rev) == 45.0 and await status(rev) == ua.StatusCodes.UncertainSensorNotAccurate

    asyncio.run(main())
