"""JSON payloads of the signals published on the bus.

A signal sample is one JSON object::

    {"value": 812.25, "unit": "degC", "quality": "good", "ts": 1700000000.123456, "std": 0.4}

``value`` is a number (``null`` when there is none: NaN and +-inf publish as ``null`` with the
quality forced to ``"bad"``, so the payload stays valid JSON for REST gateways and historians),
``unit`` a string, ``quality`` one of ``"good" | "uncertain" | "bad"``, ``ts`` Unix seconds (the
time of the measurement, float) and any extra fields after them (e.g. ``std``).

The loop encodes from its real-time thread, a few hundred messages a second, so
:class:`SignalEncoder` pre-builds the constant parts once per signal (one bytes template per
quality) and encodes with a single bytes ``%`` format: no ``json.dumps``, no dict, no str->bytes
copy. Floats are written with ``repr`` (the shortest text that round-trips exactly); that
formatting is most of the cost, so a cycle's samples, which share one ``ts``, format it once
(``ts_text``), and :func:`float_texts` formats a whole list of values in one call.

A cycle's values are formatted together by ``orjson`` (:func:`values_json`), ~30 times faster
than ``repr`` (~0.6 us for a full-precision double) and the same text: the shortest digits that
round-trip, but for magnitudes below 1e-4 (``0.00005`` for ``5e-05``, ``1e-8`` for ``1e-08``),
which are seen in its text and formatted by ``repr`` instead, so that the bytes stay those of
``repr`` and of ``json.dumps``. The samples put together (``SignalPublisher.put_many``) are then
made by one ``str %`` of the templates of all of them (``SignalEncoder.batch_templates``).
"""

from __future__ import annotations

import json
import math
from typing import Any

import orjson

__all__ = ["QUALITIES", "SignalEncoder", "decode", "dumps", "float_texts", "status_head", "ts_text"]

QUALITIES = ("good", "uncertain", "bad")
_RESERVED = frozenset({"value", "unit", "quality", "ts"})


def _quote(s: str) -> bytes:
    """A JSON string literal as UTF-8 bytes, '%'-escaped for use inside a bytes template."""
    return json.dumps(s, ensure_ascii=False).encode("utf-8").replace(b"%", b"%%")


def _number(v: Any) -> bytes:
    """A JSON number (or null/true/false) for an extra field value of a numeric kind."""
    if v is None:
        return b"null"
    if v is True:
        return b"true"
    if v is False:
        return b"false"
    if type(v) is int:
        return b"%d" % v
    f = float(v)  # numpy scalars, Decimal, ...; raises TypeError/ValueError otherwise
    return b"%r" % f if f - f == 0.0 else b"null"


class SignalEncoder:
    """Encode samples of one signal (fixed unit) to JSON bytes, cheaply.

    ``encode(value, quality, ts, **extra)``; ``ts`` is Unix seconds; ``quality`` is ``"good"``, ``"uncertain"`` or
    ``"bad"`` (a ``str``-valued enum works too). An unknown quality or a reserved extra name is a
    programming error and raises ValueError.
    """

    __slots__ = ("unit", "_head", "_closed", "_open", "_bad_null_closed", "_bad_null_open", "_keys", "plain", "null")

    def __init__(self, unit: str) -> None:
        if not isinstance(unit, str):
            raise TypeError(f"unit must be a str, not {type(unit).__name__}")
        self.unit = unit
        u = _quote(unit)
        # Templates: value, ts are the two '%' slots. One per quality, closed ('}') for the
        # common case without extra fields, open for appending extras.
        self._closed: dict[str, bytes] = {}
        self._open: dict[str, bytes] = {}
        for q in QUALITIES:
            t = b'{"value":%s,"unit":' + u + b',"quality":"' + q.encode() + b'","ts":%s'
            self._open[q] = t
            self._closed[q] = t + b"}"
        self._bad_null_closed = self._closed["bad"].replace(b"%s", b"null", 1)
        self._bad_null_open = self._open["bad"].replace(b"%s", b"null", 1)
        # For a caller that formats itself (SignalPublisher.put_many): quality -> the template of
        # a sample without extras, `plain[q] % (value_text, ts_text)`; `null % ts_text`.
        self.plain = self._closed
        self.null = self._bad_null_closed
        self._keys: dict[str, bytes] = {}  # extra field name -> b',"name":'

    def batch_templates(self, names: tuple[str, ...] = ()) -> tuple[str, str]:
        """For samples formatted by one str '%' (SignalPublisher.put_many): the template of a
        sample whose slots are the value's JSON text, the quality label, the ts text and each
        extra field's JSON text, in ``names``' order; and that of a sample without a value
        (null and bad, whatever value and quality it is given: '%.0s' prints nothing)."""
        unit = _quote(self.unit).decode("utf-8")
        tail = "".join(self._key(n).decode("utf-8") + "%s" for n in names) + "}"
        return (
            '{"value":%s,"unit":' + unit + ',"quality":"%s","ts":%s' + tail,
            '%.0s%.0s{"value":null,"unit":' + unit + ',"quality":"bad","ts":%s' + tail,
        )

    def _key(self, name: str) -> bytes:
        frag = self._keys.get(name)
        if frag is None:
            if name in _RESERVED:
                raise ValueError(f"extra field {name!r} would shadow a standard field")
            frag = self._keys[name] = b"," + _quote(name) + b":"
        return frag

    def encode(self, value: Any, quality: str, ts: float, **extra: Any) -> bytes:
        return self.encode_text(None, value, quality, ts_text(ts), extra)

    def encode_text(self, text: bytes | None, value: Any, quality: str, ts: bytes, extra: dict | None = None) -> bytes:
        """`encode` with ``ts`` already formatted (`ts_text`) and, when ``text`` is given, the
        value's text too (`float_texts`: None there for a non-finite value)."""
        if text is None:
            # Fast path: a finite float. `v - v == 0.0` is False for NaN and +-inf.
            if type(value) is float and value - value == 0.0:
                text = b"%r" % value
            else:
                if quality not in self._closed:
                    raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}")
                text = _value_bytes(value)
                if text is None:  # no usable value: null, and the quality can only be bad
                    head = (self._bad_null_closed if not extra else self._bad_null_open) % (ts,)
                    return head if not extra else self._extras(head, extra)
        try:
            head = (self._closed if not extra else self._open)[quality] % (text, ts)
        except KeyError:
            raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}") from None
        return head if not extra else self._extras(head, extra)

    def encode_null(self, ts: bytes, extra: dict | None = None) -> bytes:
        """A sample without a value: null, bad."""
        head = (self._bad_null_closed if not extra else self._bad_null_open) % (ts,)
        return head if not extra else self._extras(head, extra)

    def _extras(self, head: bytes, extra: dict) -> bytes:
        parts = [head]
        for name, v in extra.items():
            parts.append(self._key(name))
            if type(v) is float:
                parts.append(b"%r" % v if v - v == 0.0 else b"null")
            elif isinstance(v, str):
                parts.append(json.dumps(v, ensure_ascii=False).encode("utf-8"))
            else:
                try:
                    parts.append(_number(v))
                except (TypeError, ValueError):
                    parts.append(dumps(v))
        parts.append(b"}")
        return b"".join(parts)

    __call__ = encode


def ts_text(ts: float) -> bytes:
    """The JSON text of a sample time (finite Unix seconds; ValueError otherwise)."""
    ts = float(ts)
    if ts - ts != 0.0:  # NaN or inf: never publish invalid JSON
        raise ValueError(f"ts must be finite Unix seconds, got {ts!r}")
    return b"%r" % ts


def repr_like(text: bytes) -> bool:
    """Whether orjson's ``text`` of numbers is what ``repr`` (and ``json.dumps``) writes: it is
    unless a magnitude below 1e-4 is among them, which orjson writes ``0.00005`` or ``1e-8``
    where ``repr`` has ``5e-05`` and ``1e-08`` (a false alarm, as in ``10.00001``, only costs
    the slower way)."""
    return b"e-" not in text and b"0.0000" not in text


def values_json(values: list[float]) -> bytes | None:
    """A list of Python floats as one JSON array (orjson: each the text ``repr`` gives,
    ``null`` for NaN and +-inf); None when an item is not a float or an int, or orjson's text
    is not ``repr``'s (`repr_like`)."""
    try:
        text = orjson.dumps(values)
    except TypeError:  # orjson.JSONEncodeError: numpy scalars and the like
        return None
    return text if repr_like(text) else None


def float_texts(values: list[float]) -> list[bytes | None]:
    """The JSON text of each of a list of floats, formatted in one call (`values_json`: the
    shortest round-trip text of each); None for NaN and +-inf (no value)."""
    if not values:
        return []
    text = values_json(values)
    if text is not None and text.count(b",") == len(values) - 1:  # (not a list among them)
        out: list[bytes | None] = text[1:-1].split(b",")  # type: ignore[assignment]
        if b"n" in text:  # null (true and false have no n)
            out = [None if t == b"null" else t for t in out]
        return out
    text = repr(values).encode()  # numpy scalars and the like: what their repr says
    out = text[1:-1].split(b", ")  # type: ignore[assignment]
    if b"n" in text:  # nan, inf (a float's repr has no other n): no JSON number
        out = [None if t is None or t.endswith((b"nan", b"inf")) else t for t in out]
    return out


def status_head(payload: bytes) -> bytes | None:
    """The part of a status object's payload before its ``ts`` value, when ``ts`` is its last
    field (``{..., "ts": 1.7e9}``): republishing it with a new time is head + text + ``}``."""
    k = payload.rfind(b',"ts":')
    if k < 0 or not payload.endswith(b"}"):
        return None
    tail = payload[k + 6 : -1]
    try:
        float(tail)
    except ValueError:
        return None
    return payload[: k + 6]


def _value_bytes(value: Any) -> bytes | None:
    """JSON text of a non-fast-path value, or None when there is no finite number."""
    if value is None:
        return None
    if value is True:
        return b"true"
    if value is False:
        return b"false"
    if type(value) is int:
        return b"%d" % value
    try:
        f = float(value)  # numpy scalars etc.
    except (TypeError, ValueError):
        raise ValueError(f"signal value must be a number, bool or None, got {value!r}") from None
    return b"%r" % f if f - f == 0.0 else None


def _default(o: Any) -> Any:
    # numpy without importing it: scalars have .item(), arrays .tolist()
    for attr in ("tolist", "item"):
        f = getattr(o, attr, None)
        if callable(f):
            return f()
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _finite(o: Any) -> Any:
    """A copy of ``o`` with non-finite floats replaced by None (JSON has no NaN)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def dumps(obj: Any) -> bytes:
    """Compact, strictly valid JSON bytes for a status object (NaN/inf become null), by orjson
    (a tenth of the json module's time, the same bytes); what it refuses (a key not a str, an
    int past 64 bits) or writes otherwise (`repr_like`) the json module's way."""
    try:
        text = orjson.dumps(obj, default=_default)
        if repr_like(text):
            return text
    except TypeError:
        pass
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False, default=_default).encode(
            "utf-8"
        )
    except ValueError:
        # Rare path: some float is NaN/inf (e.g. a mean over zero samples). Convert numpy
        # values first so that their NaNs are seen too.
        plain = json.loads(json.dumps(obj, default=_default))
        return json.dumps(_finite(plain), separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode("utf-8")


def decode(payload: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """Parse a JSON object payload (a signal, a status object, or an axial profile with its
    arrays: ``kilnd.signals.profiles.parse_profile`` checks one); unknown fields are kept.

    Raises ValueError with a short reason when the payload is not UTF-8 JSON or not an object.
    """
    if not isinstance(payload, str):
        try:  # explicitly UTF-8: json.loads(bytes) would guess UTF-16/32 from a BOM
            payload = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"payload is not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    try:
        obj = json.loads(payload)
    except json.JSONDecodeError as exc:
        raise ValueError(f"payload is not valid JSON: {exc.msg} at position {exc.pos}") from None
    if not isinstance(obj, dict):
        raise ValueError(f"payload is JSON but not an object (got {type(obj).__name__})")
    return obj
