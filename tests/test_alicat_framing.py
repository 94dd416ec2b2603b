"""Alicat ASCII framing, bytes only: requests, data frames, '?' replies, partial input, and
every kind of malformed line."""

from __future__ import annotations

import math

import pytest

from drivers.mfc.alicat_framing import (
    GAS_INDEX,
    GASES,
    MAX_LINE,
    FrameError,
    LineSplitter,
    Rejected,
    Reply,
    ReplyDecoder,
    Request,
    decode_reply,
    decode_request,
    encode_gas,
    encode_poll,
    encode_reply,
    encode_setpoint,
    format_number,
)

FRAME = b"A +014.70 +025.00 +018.10 +018.00 +018.00    CH4"


# -- requests ----------------------------------------------------------------------------------


def test_request_bytes():
    assert encode_poll("A") == b"A\r"
    assert encode_poll("Z") == b"Z\r"
    assert encode_setpoint("A", 18.5) == b"AS18.5\r"
    assert encode_setpoint("B", 20) == b"BS20\r"
    assert encode_setpoint("A", 0.1234) == b"AS0.123\r"
    assert encode_setpoint("A", -0.0001) == b"AS0\r"  # never "-0"
    assert encode_gas("A", 2) == b"AG2\r"
    assert encode_gas("C", 255) == b"CG255\r"


@pytest.mark.parametrize(
    "value, text", [(18.5, "18.5"), (20.0, "20"), (0.0, "0"), (1e-5, "0"), (123456.789, "123456.789"), (-2.5, "-2.5")]
)
def test_format_number_is_plain_decimal(value, text):
    assert format_number(value) == text


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e6, -1e7])
def test_setpoint_the_device_cannot_take(bad):
    with pytest.raises(ValueError):
        encode_setpoint("A", bad)


@pytest.mark.parametrize("unit", ["a", "AA", "", "1", "@"])
def test_unit_id_is_one_capital_letter(unit):
    with pytest.raises(ValueError, match="unit id"):
        encode_poll(unit)


@pytest.mark.parametrize("bad", [-1, 256, 2.0, True, "2"])
def test_gas_number_is_an_integer_0_255(bad):
    with pytest.raises(ValueError, match="gas number"):
        encode_gas("A", bad)


def test_decode_request_as_a_device_reads_it():
    assert decode_request(b"A") == Request("A", "poll")
    assert decode_request(b"AS18.5") == Request("A", "setpoint", 18.5)
    assert decode_request(b"as 18.5 ") == Request("A", "setpoint", 18.5)  # case, spaces
    assert decode_request(b"ag8") == Request("A", "gas", 8)
    assert decode_request(b"BG 13") == Request("B", "gas", 13)
    for req, expect in [
        (encode_poll("Q"), Request("Q", "poll")),
        (encode_setpoint("Q", 7.25), Request("Q", "setpoint", 7.25)),
        (encode_gas("Q", 36), Request("Q", "gas", 36)),
    ]:
        assert decode_request(req.rstrip(b"\r")) == expect


@pytest.mark.parametrize(
    "line",
    [b"", b"  ", b"1S3", b"AS", b"ASx", b"AS1e3", b"AG", b"AG1.5", b"AG256", b"AX", b"A$$L", b"A49408", b"A\xffS1"],
)
def test_decode_request_malformed(line):
    with pytest.raises(FrameError):
        decode_request(line)


# -- replies -----------------------------------------------------------------------------------


def test_decode_a_data_frame():
    r = decode_reply(FRAME, "A")
    assert r == Reply("A", 14.70, 25.00, 18.10, 18.00, 18.00, "CH4", frozenset(), 0.01)
    r = decode_reply(b"A +014.70 -010.50 +0050.0 +0049.9 +0050.0     N2 MOV HLD", "A")
    assert (r.temperature, r.volumetric_flow, r.mass_flow) == (-10.5, 50.0, 49.9)
    assert r.status == {"MOV", "HLD"} and r.gas == "N2"
    assert r.setpoint_step == pytest.approx(0.1)
    assert decode_reply(b"A 14 25 18 18 18 Air", "A").setpoint_step == 1.0


def test_reply_round_trip():
    for n, gas in GASES.items():
        for status in (frozenset(), frozenset({"TMF"}), frozenset({"ADC", "LCK", "VOV"})):
            r = Reply("K", round(14.7 + n / 100, 2), -3.25, n * 1.5, n * 1.25, 499.99, gas, status, 0.01)
            assert decode_reply(encode_reply(r).rstrip(b"\r"), "K") == r
    r1 = Reply("A", 14.7, 25.0, 180.5, 180.5, 200.0, "Air", frozenset(), 0.1)
    assert decode_reply(encode_reply(r1, decimals=1)[:-1], "A") == r1
    assert encode_reply(decode_reply(FRAME, "A")) == FRAME + b"\r"  # the bytes a device sends


def test_gas_table():
    assert (GASES[0], GASES[2], GASES[8], GASES[13], GASES[16]) == ("Air", "CH4", "N2", "nC4H10", "iC4H10")
    assert GAS_INDEX["CH4"] == 2 and len(GAS_INDEX) == len(GASES)
    assert all(len(g) <= 6 and " " not in g for g in GASES.values())  # fits the frame's field


def test_question_mark_replies():
    assert decode_reply(b"?", "A") == Rejected(None)
    assert decode_reply(b"A ?", "A") == Rejected("A")
    with pytest.raises(FrameError, match="unit 'B'"):
        decode_reply(b"B ?", "A")


@pytest.mark.parametrize(
    "line, match",
    [
        (FRAME.replace(b"A ", b"B ", 1), r"reply from unit 'B', expected 'A'"),
        (b"a" + FRAME[1:], "unit id"),
        (b"+014.70 +025.00 +018.10 +018.00 +018.00 CH4", "unit id"),
        (b"A +014.70 +025.00 +018.10 +018.00    CH4", "wrong field count: 6"),  # a meter: no set point
        (b"A +014.70 +025.00 +018.10 +018.00 +018.00 +000123.4 CH4", "wrong field count: numeric"),
        (b"A +014.70", "wrong field count: 2"),
        (b"", "empty"),
        (b"A +014.7O +025.00 +018.10 +018.00 +018.00 CH4", "non-numeric pressure"),
        (b"A +014.70 +025.00 nan +018.00 +018.00 CH4", "non-numeric volumetric_flow"),
        (b"A +014.70 +025.00 +018.10 1e3 +018.00 CH4", "non-numeric mass_flow"),
        (b"A +014.70 +025.00 +018.10 +018.00 1_8 CH4", "non-numeric setpoint"),
        (b"A +014.70 -- +018.10 +018.00 +018.00 CH4", "non-numeric temperature"),
        (FRAME + b" MOV XYZ", "unknown status word 'XYZ'"),
        (FRAME[:20] + b"\xb0" + FRAME[21:], "non-ASCII byte 0xb0 at 20"),
        (FRAME[:5] + b"\x00" + FRAME[6:], "control character 0x00"),
    ],
)
def test_malformed_replies(line, match):
    with pytest.raises(FrameError, match=match):
        decode_reply(line, "A")


# -- partial input -----------------------------------------------------------------------------


def test_partial_feeds_byte_by_byte():
    dec = ReplyDecoder("A")
    wire = FRAME + b"\r" + b"?\r" + FRAME + b" OPL\r"
    got = []
    for i in range(len(wire)):
        got += dec.feed(wire[i : i + 1])
        if i < len(FRAME):
            assert got == [] and dec.pending == i + 1
    assert got[0].mass_flow == 18.0 and got[1] == Rejected(None) and got[2].status == {"OPL"}
    assert dec.pending == 0


def test_several_replies_in_one_chunk_and_cr_lf_and_stray_cr():
    dec = ReplyDecoder("A")
    got = dec.feed(b"\r" + FRAME + b"\r\n" + FRAME + b"\r\r")
    assert len(got) == 2 and got[0] == got[1]
    assert dec.feed(b"") == [] and dec.pending == 0


def test_bad_line_loses_nothing_else():
    dec = ReplyDecoder("A")
    with pytest.raises(FrameError, match="unit 'C'"):
        dec.feed(FRAME + b"\rC" + FRAME[1:] + b"\rA ?\r" + FRAME[:10])
    # the reply before the bad line and the one after it come out next time; the partial waits
    assert dec.feed(b"") == [decode_reply(FRAME, "A"), Rejected("A")]
    assert dec.feed(FRAME[10:] + b"\r") == [decode_reply(FRAME, "A")]


def test_over_long_line_reported_once_and_stream_resyncs():
    dec = ReplyDecoder("A")
    assert dec.feed(b"A" * MAX_LINE) == []  # at the limit: still a line in the making
    with pytest.raises(FrameError, match=f"longer than {MAX_LINE} bytes without a CR"):
        dec.feed(b"AAAA")
    assert dec.feed(b"A" * 10_000) == []  # reported already; memory stays bounded
    assert dec.pending <= MAX_LINE + 1
    assert dec.feed(b"AAA\r" + FRAME + b"\r") == [decode_reply(FRAME, "A")]


def test_over_long_line_in_one_chunk():
    dec = ReplyDecoder("A")
    with pytest.raises(FrameError, match=f"longer than {MAX_LINE}"):
        dec.feed(b"A " + b"1" * (MAX_LINE + 5) + b"\r" + FRAME + b"\r")
    assert dec.feed(b"") == [decode_reply(FRAME, "A")]


def test_reset_drops_partial_input():
    dec = ReplyDecoder("A")
    dec.feed(FRAME[:30])
    dec.reset()
    assert dec.pending == 0
    assert dec.feed(FRAME + b"\r")[0].gas == "CH4"


def test_line_splitter():
    s = LineSplitter(8)
    assert s.feed(b"ab") == [] and s.pending == 2
    assert s.feed(b"c\rde\r\nf") == [b"abc", b"de"]
    assert s.feed(b"\r") == [b"f"]  # the LF after a CR is dropped with the next line's start
    assert s.feed(b"123456789ABCDEF\rok\r") == [b"123456789", b"ok"]  # capped at max_len + 1
    assert s.feed(b"x" * 20) == [] and s.pending == 9
    assert s.feed(b"\r") == [b"x" * 9]
