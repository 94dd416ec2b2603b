"""Signal publishers for the cyclic loop: declare once at start-up, ``put`` every cycle.

``put`` is built for the loop's real-time thread: an integer handle indexes pre-declared zenoh
Publishers and pre-built encoders, a transport error is counted (never raised), and every
Publisher uses ``CongestionControl.DROP`` so a slow subscriber or a congested link never blocks the
loop. With DROP, zenoh may still wait up to
``transport/link/tx/queue/congestion_control/drop/wait_before_drop`` (1000 us by default) for a
free batch before dropping; lower it through ``[zenoh] json5`` if that matters.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from kilnd.bus.encoding import QUALITIES, SignalEncoder, dumps, float_texts, status_head, ts_text, values_json
from kilnd.bus.errors import BusError, zenoh_message
from kilnd.signals.names import check_key
from kilnd.signals.profiles import Decimals, ProfileEncoder

__all__ = ["SignalPublisher"]

log = logging.getLogger(__name__)

_time = time.time
_QUALITIES = frozenset(QUALITIES)
_MAX_BATCHES = 64  # handle lists kept (a task has a few call sites; beyond, each call makes its own)


class _Batch:
    """The handles of one ``put_many`` call site (with its extra fields) or one round of
    republished status objects: their publishers, for ``put_many`` one str template of every
    sample (NUL between them: JSON escapes control characters, so no payload has one), and how
    many times it was sent (the handles' `sent` counts, kept lazily while it is kept)."""

    __slots__ = ("handles", "pubs", "parts", "nulls", "template", "count", "kept")

    def __init__(
        self,
        handles: tuple[int, ...],
        names: tuple[str, ...] | None,
        pubs: list[zenoh.Publisher],
        encoders: list[SignalEncoder],
        kept: bool,
    ) -> None:
        self.handles = handles
        self.pubs = [pubs[h] for h in handles]
        templates = [] if names is None else [encoders[h].batch_templates(names) for h in handles]
        self.parts = [t for t, _ in templates]
        self.nulls = [t for _, t in templates]  # for a non-finite value
        self.template = "\0".join(self.parts)
        self.count = 0
        self.kept = kept

    def with_nulls(self, texts: list[str]) -> str:
        """The template of a cycle with non-finite values (``null``) among them: those samples
        null and bad, as `SignalEncoder.encode_text` makes them."""
        parts = self.parts.copy()
        for k, text in enumerate(texts):
            if text == "null":
                parts[k] = self.nulls[k]
        return "\0".join(parts)


def _json_items(items: list[Any], n: int) -> list[str] | None:
    """The JSON text of each of ``n`` items (`values_json`: floats, ints, bools, strings); None
    when they are not all such, or a string among them has a comma."""
    text = values_json(items)
    if text is None:
        return None
    texts = text.decode()[1:-1].split(",")
    return texts if len(texts) == n else None


class SignalPublisher:
    """Publishers on ``{prefix}/{suffix}`` with JSON payloads (``Encoding.APPLICATION_JSON``).

    Not a session owner: ``close()`` undeclares the publishers, the caller closes the session.
    ``put``/``put_json`` may be called from one thread (the loop) while another reads the
    counters; ``declare`` and ``close`` belong to start-up and shut-down.
    """

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self.session = session
        self.prefix = check_key(prefix, "prefix")
        self._pubs: list[zenoh.Publisher] = []
        self._encoders: list[SignalEncoder] = []
        self._keys: list[str] = []
        self._by_suffix: dict[str, int] = {}
        self._errors: list[int] = []
        self._sent: list[int] = []
        self._last_error: list[str | None] = []
        self._heads: list[bytes | None] = []  # a status object's payload up to its ts, to republish
        self._ts: tuple[float, bytes] = (float("nan"), b"")  # the last ts and its text
        self._ts_str: tuple[float, str] = (float("nan"), "")  # the same as str
        self._profiles: dict[int, ProfileEncoder] = {}  # by handle, made at a profile's first put
        self._batches: dict[tuple[int | str | None, ...], _Batch] = {}  # by handles and extras
        self._closed = False
        self._lock = threading.Lock()  # declare/close only; never taken by put

    # -- start-up -------------------------------------------------------------------------
    def declare(self, suffix: str, unit: str = "") -> int:
        """Declare the publisher ``{prefix}/{suffix}`` and return its handle (a small int).

        Declaring the same suffix again returns the same handle (the unit must match).
        Raises ValueError for a bad suffix and ``BusError`` when zenoh refuses the declaration.
        """
        check_key(suffix, "signal suffix")
        with self._lock:
            if self._closed:
                raise RuntimeError("SignalPublisher is closed")
            h = self._by_suffix.get(suffix)
            if h is not None:
                if self._encoders[h].unit != unit:
                    raise ValueError(
                        f"signal {suffix!r} already declared with unit {self._encoders[h].unit!r}, not {unit!r}"
                    )
                return h
            key = f"{self.prefix}/{suffix}"
            try:
                pub = self.session.declare_publisher(
                    key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.DROP,
                )
            except zenoh.ZError as exc:
                raise BusError(f"cannot declare the publisher {key!r}: {zenoh_message(exc)}") from None
            h = len(self._pubs)
            self._pubs.append(pub)
            self._encoders.append(SignalEncoder(unit))
            self._keys.append(key)
            self._errors.append(0)
            self._sent.append(0)
            self._last_error.append(None)
            self._heads.append(None)
            self._by_suffix[suffix] = h
            return h

    # -- the loop ---------------------------------------------------------------------------
    def put(self, handle: int, value: Any, quality: str = "good", ts: float | None = None, **extra: Any) -> bool:
        """Publish one sample; True when handed to zenoh, False (and counted) on a bus error.

        ``ts`` is Unix seconds of the measurement (now when None). NaN/inf values publish as
        ``null`` with quality ``"bad"``. A bad quality string or handle is a programming error
        and raises (ValueError / IndexError).
        """
        payload = self._encoders[handle].encode_text(None, value, quality, self._ts_text(ts), extra)
        return self._send(handle, payload)

    def _ts_text(self, ts: float | None) -> bytes:
        """A cycle's samples share one ts: format it once."""
        if ts is None:
            ts = _time()
        last = self._ts
        if ts is last[0]:
            return last[1]
        text = ts_text(ts)
        self._ts = (ts, text)
        self._ts_str = (ts, text.decode())
        return text

    def _ts_str_of(self, ts: float) -> str:
        last = self._ts_str  # (a task's thread may replace it meanwhile: read once)
        if ts is last[0]:
            return last[1]
        return self._ts_text(ts).decode()

    def put_many(
        self,
        handles: list[int],
        values: list[float],
        qualities: list[str],
        ts: float,
        extras: dict[str, list[Any]] | None = None,
    ) -> int:
        """Publish one sample on each handle, all of time ``ts`` (one cycle's): ``values`` Python
        floats (NaN and +-inf publish as null, bad), ``qualities`` labels, ``extras`` per field a
        list with each sample's value (None: no such field on that sample). The same payloads as
        one `put` each, with the values formatted in one call. Returns how many were handed to
        zenoh (the rest failed and were counted)."""
        if values:
            ok = self._put_batch(handles, values, qualities, ts, extras)
            if ok >= 0:
                return ok
        tsb = self._ts_text(ts)
        texts = float_texts(values)
        encoders, pubs, sent = self._encoders, self._pubs, self._sent
        names = list(extras) if extras else []
        ok = 0
        for k, h in enumerate(handles):
            text = texts[k]
            enc = encoders[h]
            if not names:  # the usual sample: one template, formatted here
                if text is None:
                    payload = enc.null % (tsb,)
                else:
                    try:
                        payload = enc.plain[qualities[k]] % (text, tsb)
                    except KeyError:
                        raise ValueError(f"quality must be one of good, uncertain, bad, got {qualities[k]!r}") from None
            else:
                extra = {n: extras[n][k] for n in names if extras[n][k] is not None}  # type: ignore[index]
                if text is None:
                    payload = enc.encode_null(tsb, extra)
                else:
                    payload = enc.encode_text(text, None, qualities[k], tsb, extra)
            try:
                pubs[h].put(payload)
            except Exception as exc:  # zenoh.ZError (session closed, ...) or anything from the binding
                self._count(h, str(exc))
                continue
            sent[h] += 1
            ok += 1
        return ok

    def _put_batch(
        self,
        handles: list[int],
        values: list[float],
        qualities: list[str],
        ts: float,
        extras: dict[str, list[Any]] | None,
    ) -> int:
        """`put_many` of floats with known qualities (and extra fields of numbers or strings,
        one for every sample) in one '%' format and one encode; -1 when that is not the case
        (the caller formats each)."""
        n = len(values)
        if len(handles) != n or len(qualities) != n:
            raise ValueError("put_many: handles, values and qualities differ in length")
        if not _QUALITIES.issuperset(qualities):
            return -1  # the caller's path says which
        texts = _json_items(values, n)
        if texts is None:
            return -1
        names: tuple[str, ...] = ()
        columns = []
        if extras:
            names = tuple(extras)
            for name in names:
                column = extras[name]
                items = None if len(column) != n or None in column else _json_items(column, n)
                if items is None:  # a sample without this field, or not numbers nor strings
                    return -1
                columns.append(items)
        batch = self._batch(handles, names)
        template = batch.template if "null" not in texts else batch.with_nulls(texts)
        stride = 3 + len(names)
        args: list[Any] = [self._ts_str_of(ts)] * (stride * n)
        args[0::stride] = texts
        args[1::stride] = qualities
        for j, items in enumerate(columns):
            args[3 + j :: stride] = items
        payloads = (template % tuple(args)).encode().split(b"\0")
        self._count_sent(batch)
        k = 0
        try:
            for k, pub in enumerate(batch.pubs):
                pub.put(payloads[k])
        except Exception as exc:  # the rare failure: count it, send the rest one by one
            return n - self._batch_failed(batch, payloads, k, str(exc))
        return n

    def _batch(self, handles: list[int], names: tuple[str, ...] | None = ()) -> _Batch:
        """The batch of these handles and extra fields (None: a republish round), made at their
        first put together; once `_MAX_BATCHES` are kept, made for the one call."""
        key: tuple[int | str | None, ...] = (*handles, *(names if names is not None else (None,)))
        batch = self._batches.get(key)  # (names str, handles int: a key is one batch's)
        if batch is None:
            kept = len(self._batches) < _MAX_BATCHES
            batch = _Batch(tuple(handles), names, self._pubs, self._encoders, kept)
            if kept:
                batch = self._batches.setdefault(key, batch)
        return batch

    def _count_sent(self, batch: _Batch) -> None:
        """One more sample of each of the batch's handles (a failed put takes its own back)."""
        if batch.kept:
            batch.count += 1
        else:
            for h in batch.handles:
                self._sent[h] += 1

    def _batch_failed(self, batch: _Batch, payloads: list[bytes], k: int, message: str) -> int:
        """After the put of ``payloads[k]`` raised: count it, put the rest; the number failed."""
        failed = 1
        self._sent[batch.handles[k]] -= 1  # the batch's count includes it
        self._count(batch.handles[k], message)
        for j in range(k + 1, len(payloads)):
            h = batch.handles[j]
            try:
                batch.pubs[j].put(payloads[j])
            except Exception as exc:
                self._sent[h] -= 1
                self._count(h, str(exc))
                failed += 1
        return failed

    def put_json(self, handle: int, obj: dict[str, Any]) -> bool:
        """Publish a status object (loop statistics, ...) as compact JSON; NaN becomes null. An
        object whose last field is ``ts`` can then be sent again with a new time: `republish`."""
        try:
            payload = dumps(obj)
        except (TypeError, ValueError) as exc:
            self._count(handle, f"not JSON serialisable: {exc}")
            return False
        self._heads[handle] = status_head(payload)
        return self._send(handle, payload)

    def republish(self, handle: int, ts: float) -> bool:
        """Send the last status object of this handle again with ``ts`` as its time (an alarm
        republished unchanged); False when there is none to send this way (then put_json it)."""
        head = self._heads[handle]
        if head is None:
            return False
        return self._send(handle, head + self._ts_text(ts) + b"}")

    def republish_many(self, handles: list[int], ts: float) -> list[int]:
        """`republish` of each handle; returns those that had nothing to send this way."""
        tail = self._ts_text(ts) + b"}"
        heads = [self._heads[h] for h in handles]
        if None not in heads:  # the usual round: every one has its last payload
            batch = self._batch(handles, None)
            self._count_sent(batch)
            k = 0
            whole: list[bytes] = heads  # type: ignore[assignment]
            try:
                for k, pub in enumerate(batch.pubs):
                    pub.put(whole[k] + tail)
            except Exception as exc:
                self._batch_failed(batch, [head + tail for head in whole], k, str(exc))
            return []
        pubs, sent = self._pubs, self._sent
        missing = []
        for h, head in zip(handles, heads):
            if head is None:
                missing.append(h)
                continue
            try:
                pubs[h].put(head + tail)
            except Exception as exc:
                self._count(h, str(exc))
                continue
            sent[h] += 1
        return missing

    def wants(self, handle: int) -> bool:
        return True  # every declared signal goes on the bus

    def put_profile(
        self,
        handle: int,
        positions_m: Any,
        values: Any,
        quality: Any,
        ts: float,
        revolution: int,
        decimals: Decimals = (None, None),
    ) -> bool:
        """Publish an axial profile (the payload of kilnd.signals.profiles, in the declared unit),
        encoded in bulk by the handle's ProfileEncoder (the positions' text kept while they do
        not change); a malformed one is counted, not raised."""
        enc = self._profiles.get(handle)
        if enc is None or enc.decimals != decimals:
            enc = self._profiles[handle] = ProfileEncoder(self._encoders[handle].unit, decimals)
        try:
            payload = enc.encode(positions_m, values, quality, ts, revolution)
        except (TypeError, ValueError, IndexError) as exc:
            self._count(handle, f"not a profile: {exc}")
            return False
        return self._send(handle, payload)

    def _send(self, handle: int, payload: bytes) -> bool:
        try:
            self._pubs[handle].put(payload)
        except IndexError:
            raise
        except Exception as exc:  # zenoh.ZError (session closed, ...) or anything from the binding
            self._count(handle, str(exc))
            return False
        self._sent[handle] += 1
        return True

    def _count(self, handle: int, message: str) -> None:
        self._errors[handle] += 1
        self._last_error[handle] = message
        if self._errors[handle] == 1:  # once per signal; the daemon reports the counters
            log.warning("publishing %s failed (further errors only counted): %s", self._keys[handle], message)

    # -- counters -----------------------------------------------------------------------------
    def key(self, handle: int) -> str:
        return self._keys[handle]

    def errors(self, handle: int) -> int:
        """Number of failed puts on this handle."""
        return self._errors[handle]

    def sent(self, handle: int) -> int:
        """Number of samples handed to zenoh on this handle."""
        n = self._sent[handle]
        for b in list(self._batches.values()):  # a snapshot: the loop may add one meanwhile
            if handle in b.handles:
                n += b.count * b.handles.count(handle)
        return n

    def last_error(self, handle: int) -> str | None:
        return self._last_error[handle]

    @property
    def total_errors(self) -> int:
        return sum(self._errors)

    def error_counts(self) -> dict[str, int]:
        """``{key: failed puts}`` for every declared signal."""
        return dict(zip(self._keys, self._errors))

    def __len__(self) -> int:
        return len(self._pubs)

    # -- shut-down ----------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare every publisher (idempotent). Later puts fail and are counted."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for pub in self._pubs:
                try:
                    pub.undeclare()
                except Exception:  # session already closed: nothing left to undeclare
                    pass

    def __enter__(self) -> SignalPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
