"""The Zenoh bus layer against real zenoh sessions (loopback TCP, scouting off, no mocks)."""

from __future__ import annotations

import json
import math
import socket
import threading

import numpy as np
import pytest
import zenoh
from pydantic import ValidationError

from kilnd.bus.encoding import SignalEncoder, decode, dumps
from kilnd.bus.errors import BusError
from kilnd.bus.publisher import SignalPublisher
from kilnd.bus.session import build_config, declare_alive, open_session
from kilnd.config.zenoh import ZenohSettings

pytestmark = pytest.mark.integration  # real zenoh sessions over loopback


class Inbox:
    """Subscriber callback target: samples stored under a lock, decoded by the test."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes, str, object]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), sample.kind))

    def keys(self) -> set[str]:
        with self.lock:
            return {s[0] for s in self.samples}

    def last(self, key: str) -> tuple[str, bytes, str, object]:
        with self.lock:
            return [s for s in self.samples if s[0] == key][-1]


def _error_fields(exc: ValidationError) -> set[str]:
    return {str(e["loc"][0]) for e in exc.errors()}


# ------------------------------------------------------------------------------------ settings
def test_default_settings_are_valid() -> None:
    s = ZenohSettings()
    assert (s.mode, s.prefix, s.listen, s.connect) == ("peer", "kiln/lab", [], [])
    assert s.multicast_scouting is True and s.publish_sim_truth is True
    assert s.config_file is None and s.json5 == {}


@pytest.mark.parametrize(
    "prefix",
    ["kiln/*", "kiln/**", "/kiln/lab", "kiln/lab/", "kiln//lab", "kiln/l$*b", "kiln/#", "kiln/a?b", "kiln/a b", ""],
)
def test_bad_prefix_is_a_validation_error_naming_prefix(prefix: str) -> None:
    with pytest.raises(ValidationError) as ei:
        ZenohSettings(prefix=prefix)
    assert _error_fields(ei.value) == {"prefix"}


@pytest.mark.parametrize("prefix", ["kiln/lab", "kiln/site-1/kiln_2", "a", "kiln/lab/3"])
def test_good_prefixes_are_concrete_zenoh_keys(prefix: str) -> None:
    assert ZenohSettings(prefix=prefix).prefix == prefix
    assert str(zenoh.KeyExpr(prefix)) == prefix  # zenoh agrees, canonical already


@pytest.mark.parametrize("field", ["listen", "connect"])
@pytest.mark.parametrize(
    "endpoint",
    ["127.0.0.1:7447", "tcp/", "tcp/127.0.0.1", "tcp/host:99999", "tcp/127.0.0.1:74a7", "TCP 127.0.0.1:7447", ""],
)
def test_bad_endpoint_shape_names_the_field(field: str, endpoint: str) -> None:
    with pytest.raises(ValidationError) as ei:
        ZenohSettings(**{field: [endpoint]})
    assert _error_fields(ei.value) == {field}


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/[::1]:7447",
        "udp/0.0.0.0:7448",
        "tls/kiln-pc.local:7447",
        "tcp/10.0.0.2:7447#iface=eth0",
        "unixsock-stream//tmp/kilnd.sock",
        "quic/localhost:7447",
    ],
)
def test_good_endpoints(endpoint: str) -> None:
    assert ZenohSettings(connect=[endpoint]).connect == [endpoint]


def test_unknown_setting_is_rejected() -> None:
    with pytest.raises(ValidationError) as ei:
        ZenohSettings(moode="client")  # type: ignore[call-arg]
    assert _error_fields(ei.value) == {"moode"}


def test_bad_mode_names_mode() -> None:
    with pytest.raises(ValidationError) as ei:
        ZenohSettings(mode="server")  # type: ignore[arg-type]
    assert _error_fields(ei.value) == {"mode"}


# ------------------------------------------------------------------------------------- session
def test_port_in_use_is_a_bus_error_naming_listen(free_tcp_port: int) -> None:
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", free_tcp_port))
        blocker.listen()
        ep = f"tcp/127.0.0.1:{free_tcp_port}"
        with pytest.raises(BusError) as ei:
            open_session(ZenohSettings(listen=[ep], multicast_scouting=False))
    msg = str(ei.value)
    assert "zenoh.listen" in msg and ep in msg and "in use" in msg
    assert ".rs:" not in msg  # no Rust source locations for the user


def test_unknown_protocol_is_a_bus_error_naming_listen() -> None:
    with pytest.raises(BusError, match=r"zenoh\.listen.*foo"):
        open_session(ZenohSettings(listen=["foo/127.0.0.1:1"], multicast_scouting=False))


def test_client_without_router_is_a_bus_error_naming_connect(free_tcp_port: int) -> None:
    settings = ZenohSettings(mode="client", connect=[f"tcp/127.0.0.1:{free_tcp_port}"], multicast_scouting=False)
    with pytest.raises(BusError, match=r"zenoh\.connect"):
        open_session(settings)


def test_bad_json5_key_and_value_name_the_entry() -> None:
    with pytest.raises(BusError, match=r"zenoh\.json5\['transport/nonsense'\]"):
        build_config(ZenohSettings(json5={"transport/nonsense": 1}))
    with pytest.raises(BusError, match=r"zenoh\.json5\['scouting/multicast/enabled'\]"):
        build_config(ZenohSettings(json5={"scouting/multicast/enabled": "perhaps"}))


def test_json5_extras_are_inserted() -> None:
    key = "transport/link/tx/queue/congestion_control/drop/wait_before_drop"
    cfg = build_config(ZenohSettings(json5={key: 250}))
    assert json.loads(cfg.get_json(key)) == 250


def test_missing_or_invalid_config_file_names_config_file(tmp_path) -> None:
    with pytest.raises(BusError, match="zenoh.config_file"):
        build_config(ZenohSettings(config_file=str(tmp_path / "absent.json5")))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', bogus: 1 }")
    with pytest.raises(BusError, match=r"zenoh\.config_file.*bogus"):
        build_config(ZenohSettings(config_file=str(bad)))


def test_config_file_is_loaded_and_only_explicit_fields_override(tmp_path) -> None:
    f = tmp_path / "zenoh.json5"
    f.write_text("""{ mode: "client", connect: { endpoints: ["tcp/10.1.2.3:7447"] },
                     scouting: { multicast: { enabled: false } } }""")
    cfg = build_config(ZenohSettings(config_file=str(f)))
    assert json.loads(cfg.get_json("mode")) == "client"  # the default "peer" did not clobber it
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.1.2.3:7447"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    cfg = build_config(ZenohSettings(config_file=str(f), mode="peer", connect=["tcp/10.9.9.9:7447"]))
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.9.9.9:7447"]


def test_config_file_endpoints_really_apply(tmp_path, zenoh_endpoint, key_prefix, wait_for) -> None:
    f = tmp_path / "zenoh.json5"
    f.write_text(json.dumps({"listen": {"endpoints": [zenoh_endpoint]}, "scouting": {"multicast": {"enabled": False}}}))
    with (
        open_session(ZenohSettings(config_file=str(f))) as server,
        open_session(ZenohSettings(connect=[zenoh_endpoint], multicast_scouting=False)) as client,
    ):
        inbox = Inbox()
        client.declare_subscriber(f"{key_prefix}/**", inbox)
        pub = SignalPublisher(server, key_prefix)
        h = pub.declare("x", "K")
        assert wait_for(lambda: pub.put(h, 1.0, "good") and inbox.samples, 5.0)


# --------------------------------------------------------------------------------- encoding
def test_encoder_fields_and_types() -> None:
    enc = SignalEncoder("degC")
    obj = json.loads(enc.encode(812.25, "good", 1700000000.125))
    assert obj == {"value": 812.25, "unit": "degC", "quality": "good", "ts": 1700000000.125}
    assert list(obj) == ["value", "unit", "quality", "ts"]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, None])
def test_non_finite_or_missing_value_is_null_and_bad(value) -> None:
    for q in ("good", "uncertain", "bad"):
        obj = json.loads(SignalEncoder("K").encode(value, q, 1.0, std=0.1))  # strict JSON
        assert obj["value"] is None and obj["quality"] == "bad" and obj["std"] == 0.1


def test_encoder_extras_units_and_value_kinds() -> None:
    import numpy as np

    enc = SignalEncoder("%")  # '%' must not break the bytes template
    b = enc.encode(np.float32(0.5), "uncertain", 2, std=math.nan, n=3, ok=True, src="ai-3", arr=np.arange(2))
    assert json.loads(b) == {
        "value": 0.5,
        "unit": "%",
        "quality": "uncertain",
        "ts": 2.0,
        "std": None,
        "n": 3,
        "ok": True,
        "src": "ai-3",
        "arr": [0, 1],
    }
    assert json.loads(SignalEncoder('°C "x"').encode(7, "good", 1.0))["unit"] == '°C "x"'
    assert json.loads(enc.encode(True, "good", 1.0))["value"] is True
    # floats round-trip exactly
    x = 0.1 + 0.2
    assert json.loads(enc.encode(x, "good", 1700000000.123456789))["value"] == x


def test_encoder_rejects_programming_errors() -> None:
    enc = SignalEncoder("K")
    with pytest.raises(ValueError, match="quality"):
        enc.encode(1.0, "ok", 1.0)
    with pytest.raises(ValueError, match="quality"):
        enc.encode(math.nan, "fine", 1.0)
    with pytest.raises(ValueError, match="shadow"):
        enc.encode(1.0, "good", 1.0, unit="K")
    with pytest.raises(ValueError, match="ts"):
        enc.encode(1.0, "good", math.nan)
    with pytest.raises(ValueError, match="number"):
        enc.encode("hot", "good", 1.0)


def test_str_enum_quality_is_accepted() -> None:
    import enum

    class Q(enum.StrEnum):
        GOOD = "good"

    assert json.loads(SignalEncoder("K").encode(1.0, Q.GOOD, 1.0))["quality"] == "good"


def test_decode_tolerant_and_strict_about_json() -> None:
    assert decode(b'{"value":1,"unit":"K","quality":"good","ts":1,"future":{"x":1}}')["future"] == {"x": 1}
    assert decode(memoryview(b'{"a":1}')) == {"a": 1}
    for bad, reason in [
        (b'{"value":', "not valid JSON"),
        (b"\xff\xfe", "UTF-8"),
        (b"[1,2]", "not an object"),
        (b"", "not valid JSON"),
    ]:
        with pytest.raises(ValueError, match=reason):
            decode(bad)


def test_dumps_status_objects_strict_json() -> None:
    import numpy as np

    b = dumps(
        {
            "cycles": 3,
            "latency": {"mean": math.nan, "max": np.float64(1e-4)},
            "hist": np.array([1, 2]),
            "x": np.float32(math.inf),
        }
    )
    assert json.loads(b) == {"cycles": 3, "latency": {"mean": None, "max": 1e-4}, "hist": [1, 2], "x": None}
    assert b"NaN" not in b and b"Infinity" not in b


# -------------------------------------------------------------------------------- publisher
def test_signals_arrive_with_documented_fields(zenoh_pair, key_prefix, wait_for) -> None:
    server, client, _ = zenoh_pair
    inbox = Inbox()
    client.declare_subscriber(f"{key_prefix}/**", inbox)
    with SignalPublisher(server, key_prefix) as pub:
        t1 = pub.declare("thermal/slice/3/t1_hat", "degC")
        spd = pub.declare("drive/speed", "rpm")
        st = pub.declare("status/loop/drive")
        assert pub.declare("thermal/slice/3/t1_hat", "degC") == t1  # idempotent
        k_t1, k_spd, k_st = (
            f"{key_prefix}/thermal/slice/3/t1_hat",
            f"{key_prefix}/drive/speed",
            f"{key_prefix}/status/loop/drive",
        )

        def all_arrived() -> bool:
            pub.put(t1, 812.5, "good", 1700000000.5, std=1.25)
            pub.put(spd, math.nan, "good", 1700000000.5)
            pub.put_json(st, {"cycles": 10, "overruns": 0, "latency": {"max": math.nan}})
            return inbox.keys() >= {k_t1, k_spd, k_st}

        assert wait_for(all_arrived, 5.0, poll=0.02), inbox.keys()

        key, payload, encoding, kind = inbox.last(k_t1)
        assert encoding == "application/json" and kind == zenoh.SampleKind.PUT
        obj = decode(payload)
        assert obj == {"value": 812.5, "unit": "degC", "quality": "good", "ts": 1700000000.5, "std": 1.25}
        assert isinstance(obj["value"], float) and isinstance(obj["ts"], float)
        obj = decode(inbox.last(k_spd)[1])
        assert obj["value"] is None and obj["quality"] == "bad" and obj["unit"] == "rpm"
        assert decode(inbox.last(k_st)[1]) == {"cycles": 10, "overruns": 0, "latency": {"max": None}}
        # the loop-facing guarantees
        assert pub._pubs[t1].congestion_control == zenoh.CongestionControl.DROP
        assert str(pub._pubs[t1].encoding) == "application/json"
        assert pub.errors(t1) == 0 and pub.sent(t1) >= 1 and pub.total_errors == 0
        assert pub.key(spd) == k_spd and len(pub) == 3


def test_a_profile_arrives_as_the_documented_payload(zenoh_pair, key_prefix, wait_for) -> None:
    from kilnd.signals.profiles import parse_profile, profile_payload

    server, client, _ = zenoh_pair
    inbox = Inbox()
    client.declare_subscriber(f"{key_prefix}/**", inbox)
    pub = SignalPublisher(server, key_prefix)
    h = pub.declare("shell/profile", "degC")
    z, v, q = [0.0004, 0.5, 1.0], [231.46, math.nan, -0.04], [0, 1, 0]
    assert wait_for(lambda: pub.put_profile(h, z, v, q, 1765555200.0, 12, (3, 1)) and inbox.samples, 5.0, poll=0.02)
    payload = inbox.last(f"{key_prefix}/shell/profile")[1]
    assert decode(payload) == profile_payload(z, v, "degC", q, 1765555200.0, 12, (3, 1))
    pos, vals, codes, unit, ts, rev = parse_profile(decode(payload))
    assert list(pos) == [0.0, 0.5, 1.0] and vals[0] == 231.5 and math.isnan(vals[1]) and str(vals[2]) == "-0.0"
    assert list(codes) == [0, 2, 0] and (unit, ts, rev) == ("degC", 1765555200.0, 12)
    # a malformed profile is counted against the signal, not sent and not raised
    sent = pub.sent(h)
    assert pub.put_profile(h, [1.0, 0.0], [1.0, 2.0], "good", 1.0, 13) is False
    assert pub.put_profile(h, [0.0, 1.0], [1.0], "good", 1.0, 14) is False
    assert pub.errors(h) == 2 and pub.sent(h) == sent and "not a profile" in (pub.last_error(h) or "")


def test_put_without_ts_uses_wall_clock(zenoh_pair, key_prefix, wait_for) -> None:
    import time

    server, client, _ = zenoh_pair
    inbox = Inbox()
    client.declare_subscriber(f"{key_prefix}/**", inbox)
    pub = SignalPublisher(server, key_prefix)
    h = pub.declare("x", "K")
    before = time.time()
    assert wait_for(lambda: pub.put(h, 1) and inbox.samples, 5.0, poll=0.02)
    obj = decode(inbox.samples[0][1])
    assert before <= obj["ts"] <= time.time() and obj["value"] == 1


def test_transport_errors_are_counted_not_raised(key_prefix) -> None:
    session = open_session(ZenohSettings(multicast_scouting=False))
    pub = SignalPublisher(session, key_prefix)
    h = pub.declare("x", "K")
    assert pub.put(h, 1.0, "good", 1.0) is True
    session.close()
    assert pub.put(h, 2.0, "good", 1.0) is False
    assert pub.put_json(h, {"a": 1}) is False
    assert pub.errors(h) == 2 and pub.error_counts() == {f"{key_prefix}/x": 2}
    assert pub.last_error(h)
    pub.close()
    pub.close()  # idempotent
    assert pub.put(h, 3.0, "good", 1.0) is False and pub.errors(h) == 3
    with pytest.raises(IndexError):  # a bad handle is a bug, not a transport error
        pub.put(99, 1.0, "good", 1.0)


def test_declare_rejects_bad_suffix_and_unit_clash(key_prefix) -> None:
    with open_session(ZenohSettings(multicast_scouting=False)) as session:
        pub = SignalPublisher(session, key_prefix)
        pub.declare("drive/speed", "rpm")
        with pytest.raises(ValueError, match="unit"):
            pub.declare("drive/speed", "rad/s")
        for bad in ("drive/*", "/drive", "drive//x", ""):
            with pytest.raises(ValueError):
                pub.declare(bad, "rpm")
        with pytest.raises(ValueError):
            SignalPublisher(session, "kiln/**")


# ------------------------------------------------------------------------------- liveliness
def test_liveliness_token_seen_then_gone_when_session_closes(zenoh_endpoint, key_prefix, wait_for) -> None:
    daemon = open_session(ZenohSettings(listen=[zenoh_endpoint], multicast_scouting=False))
    watcher = open_session(ZenohSettings(connect=[zenoh_endpoint], multicast_scouting=False))
    try:
        events: list[tuple[str, object]] = []
        watcher.liveliness().declare_subscriber(
            f"{key_prefix}/**", lambda s: events.append((str(s.key_expr), s.kind)), history=True
        )
        token = declare_alive(daemon, key_prefix)
        alive_key = f"{key_prefix}/status/alive"

        def queried() -> list[str]:
            return [
                str(r.ok.key_expr)
                for r in watcher.liveliness().get(f"{key_prefix}/**", timeout=1.0)
                if r.ok is not None
            ]

        assert wait_for(lambda: queried() == [alive_key], 5.0, poll=0.05)
        assert wait_for(lambda: (alive_key, zenoh.SampleKind.PUT) in events, 5.0)
        daemon.close()
        assert wait_for(lambda: (alive_key, zenoh.SampleKind.DELETE) in events, 5.0), events
        assert queried() == []
        del token
    finally:
        watcher.close()
        daemon.close()


# -------------------------------------------------------------------------------- topologies
def test_clients_through_a_python_router(zenoh_endpoint, key_prefix, wait_for) -> None:
    router = open_session(ZenohSettings(mode="router", listen=[zenoh_endpoint], multicast_scouting=False))
    try:
        with (
            open_session(ZenohSettings(mode="client", connect=[zenoh_endpoint], multicast_scouting=False)) as a,
            open_session(ZenohSettings(mode="client", connect=[zenoh_endpoint], multicast_scouting=False)) as b,
        ):
            inbox = Inbox()
            b.declare_subscriber(f"{key_prefix}/**", inbox)
            pub = SignalPublisher(a, key_prefix)
            h = pub.declare("drive/speed", "rpm")
            assert wait_for(lambda: pub.put(h, 1.9, "good", 1.0) and inbox.samples, 5.0, poll=0.02)
            assert decode(inbox.samples[0][1])["value"] == 1.9
    finally:
        router.close()


def test_put_many_and_republish_send_what_put_and_put_json_send(zenoh_pair, key_prefix, wait_for) -> None:
    # A cycle's samples in one put_many (values formatted in one call, one ts) are byte for byte
    # the payloads one put each gives (with these values: below 1e-4 the exponent's form may
    # differ); a status object republished with a new ts is the one put_json would send with that ts.
    server, client, _ = zenoh_pair
    inbox = Inbox()
    client.declare_subscriber(f"{key_prefix}/**", inbox)
    enc = {"degC": SignalEncoder("degC"), "W": SignalEncoder("W")}
    with SignalPublisher(server, key_prefix) as pub:
        specs = [("a", "degC"), ("b", "W"), ("c", "degC"), ("d", "degC"), ("e", "W")]
        hs = [pub.declare(s, u) for s, u in specs]
        st = pub.declare("alarms/x")
        values = [812.25, math.nan, -0.0, 1e-300, math.inf]
        quality = ["good", "uncertain", "bad", "good", "good"]
        ts = 1765555200.123456
        faults = [None, "device", None, "frozen", None]
        obj = {"name": "x", "state": "normal", "value": None, "limit": 1450.0, "ts": 1.5}
        assert wait_for(lambda: client.info.peers_zid() and server.info.peers_zid(), 5.0)

        def arrived() -> bool:
            with inbox.lock:
                inbox.samples.clear()
            assert pub.put_many(hs, values, quality, ts, {"fault": faults}) == 5
            assert pub.put_many(hs[:2], values[:2], quality[:2], ts) == 2
            assert pub.put_json(st, obj) and pub.republish(st, ts) and pub.republish_many([st, hs[0]], 2.5) == [hs[0]]
            return wait_for(lambda: len(inbox.samples) == 10, 1.0)

        assert wait_for(arrived, 10.0, poll=0.1)
        got = [s[1] for s in inbox.samples]
        for k, (s, u) in enumerate(specs):
            extra = {"fault": faults[k]} if faults[k] else {}
            assert got[k] == enc[u].encode(values[k], quality[k], ts, **extra), s
        assert got[5:7] == [enc["degC"].encode(812.25, "good", ts), enc["W"].encode(math.nan, "uncertain", ts)]
        assert got[7] == dumps(obj)
        assert got[8] == dumps({**obj, "ts": ts}) and got[9] == dumps({**obj, "ts": 2.5})
        assert decode(got[1])["quality"] == "bad" and decode(got[1])["value"] is None
        with pytest.raises(ValueError, match="quality"):
            pub.put_many(hs[:1], [1.0], ["fine"], ts)


def test_put_many_decodes_as_put_for_every_kind_of_float(zenoh_pair, key_prefix, wait_for) -> None:
    # put_many's one-format path (orjson's text of the values): each sample decodes to the float
    # one put gives (the same bits, sign of zero too), the same JSON types (5.0 stays a float),
    # null and bad for NaN and inf, every field in order; and the handles' sent counts add up.
    server, client, _ = zenoh_pair
    inbox = Inbox()
    client.declare_subscriber(f"{key_prefix}/**", inbox)
    rng = np.random.default_rng(7)
    special = [math.nan, math.inf, -math.inf, -0.0, 0.0, 5.0, -3.0, 1e22, 1e-300, 5e-324, 0.1, 1287.4]
    values = (rng.uniform(-1, 1, 60) * 10.0 ** rng.integers(-30, 30, 60)).tolist()
    values[::5] = special
    values = values[:60]
    quality = [("good", "uncertain", "bad")[k % 3] for k in range(60)]
    units = ["degC", "W", "100%", "°C", 'a"b']
    ts = 1765555200.123456
    with SignalPublisher(server, key_prefix) as pub:
        hs = [pub.declare(f"s/{k}", units[k % len(units)]) for k in range(60)]
        assert wait_for(lambda: server.info.peers_zid(), 5.0)

        rounds = []

        def arrived() -> bool:
            with inbox.lock:
                inbox.samples.clear()
            rounds.append(1)
            assert pub.put_many(hs, values, quality, ts) == 60
            assert pub.put_many(hs[1:4], values[1:4], quality[1:4], ts) == 3  # all finite, non-integral
            assert pub.put_many(hs, values, quality, ts, extras) == 60
            return wait_for(lambda: len(inbox.samples) >= 123, 1.0)

        extras = {"std": values[::-1], "source": [f"é,{k % 2}" if k % 7 == 0 else "x" for k in range(60)]}
        assert wait_for(arrived, 10.0, poll=0.1)
        with inbox.lock:
            samples = list(inbox.samples)
        got = {key: p for key, p, _, _ in samples if b'"std"' not in p}
        with_extras = {key: p for key, p, _, _ in samples if b'"std"' in p}
        for k in range(len(hs)):
            enc = SignalEncoder(units[k % len(units)])
            mine = decode(with_extras[f"{key_prefix}/s/{k}"])
            one = decode(enc.encode(values[k], quality[k], ts, **{n: c[k] for n, c in extras.items()}))
            assert list(mine) == list(one) and json.dumps(mine) == json.dumps(one), k  # (NaN std: null)
            mine = decode(got[f"{key_prefix}/s/{k}"])
            one = decode(enc.encode(values[k], quality[k], ts))
            assert list(mine) == list(one) and mine == one, k
            assert [type(v) for v in mine.values()] == [type(v) for v in one.values()], k
            if isinstance(one["value"], float):
                assert math.copysign(1.0, mine["value"]) == math.copysign(1.0, one["value"]), k
        assert decode(got[f"{key_prefix}/s/0"])["value"] is None  # NaN
        sent = [pub.sent(h) for h in hs]
        n = len(rounds)
        assert sent[0] == sent[4] == 2 * n and sent[1] == 3 * n and sum(sent) == 123 * n


def test_put_many_counts_every_sample_past_the_kept_call_sites(zenoh_pair, key_prefix) -> None:
    # A publisher keeps the formatting of a few dozen call sites; a put with yet another handle
    # list is formatted for the call, and every sample handed to zenoh is counted either way.
    server, _, _ = zenoh_pair
    with SignalPublisher(server, key_prefix) as pub:
        hs = [pub.declare(f"c/{k}", "degC") for k in range(80)]
        for k in range(1, 81):  # 80 handle lists
            assert pub.put_many(hs[:k], [1.5] * k, ["good"] * k, 1.0) == k
        assert pub.put_many(hs[:2], [2.5, 3.5], ["good", "bad"], 2.0) == 2
        st = [pub.declare(f"st/{k}") for k in range(3)]
        for h in st:
            assert pub.put_json(h, {"n": h, "ts": 1.0})
        assert pub.republish_many(st, 2.0) == [] and pub.republish_many(st[:1], 3.0) == []
        assert [pub.sent(h) for h in hs] == [80 - k + (k < 2) for k in range(80)]
        assert [pub.sent(h) for h in st] == [3, 2, 2] and pub.total_errors == 0
