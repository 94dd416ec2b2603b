"""Client writes: the permitted ones go to the daemon as bus commands, everything else is refused.

asyncua applies a Write request through its AttributeService; this subclass replaces it on
the server (``iserver.attribute_service``), which is the one place every client write passes
with the session's user and can still be answered per node with a StatusCode of our choosing.
(A value setter runs synchronously inside the address space and can only fail the whole request;
a data-change callback runs after the value was stored.) Writes by the server's own internal
session (role Admin) go through unchanged; the gateway's users are never Admin.

For a client: a node that is not writable -> BadNotWritable; a writable node and a user without
the operator role -> BadUserAccessDenied; a value of the wrong type -> BadTypeMismatch. Otherwise
the command is sent and the daemon's reply decides (see :func:`status_of`); while it waits, only
that client's connection waits (asyncua serves each connection's requests in order), not the
gateway.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Awaitable, Callable

from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.address_space import AddressSpace, AttributeService

from kilnd.apps.opcua.bridge import CommandOutcome
from kilnd.apps.opcua.space import Space, WriteRefused
from kilnd.apps.opcua.users import GatewayUser

__all__ = ["GatewayAttributeService", "status_of"]

log = logging.getLogger(__name__)

Sender = Callable[[str, dict], Awaitable[CommandOutcome]]

# Words in a rejection reason -> the StatusCode that says the same to an OPC UA client.
_REASONS = (
    ("out of bounds", ua.StatusCodes.BadOutOfRange),
    ("out of range", ua.StatusCodes.BadOutOfRange),
    ("rate-limited", ua.StatusCodes.BadTooManyOperations),
    ("queue full", ua.StatusCodes.BadTooManyOperations),
    ("unknown command key", ua.StatusCodes.BadNotSupported),
    ("safe state", ua.StatusCodes.BadInvalidState),
    ("send cmd/drive/mode", ua.StatusCodes.BadInvalidState),
)


def status_of(outcome: CommandOutcome, timeout: float) -> tuple[int, str]:
    """(StatusCode, text for LastResult and the log) of a command's outcome."""
    if not outcome.answered:
        if outcome.error:
            return ua.StatusCodes.BadCommunicationError, outcome.error
        if outcome.timed_out:
            return ua.StatusCodes.BadTimeout, f"no reply from the daemon within {timeout:g} s"
        return ua.StatusCodes.BadCommunicationError, "no daemon answered (not running or not reachable)"
    if outcome.error:
        return ua.StatusCodes.BadCommunicationError, f"unusable reply: {outcome.error}"
    if outcome.accepted:
        return ua.StatusCodes.Good, f"accepted: {outcome.reason}" if outcome.reason else "accepted"
    low = outcome.reason.lower()
    code = next((c for words, c in _REASONS if words in low), ua.StatusCodes.BadInvalidArgument)
    return code, f"rejected: {outcome.reason}"


class GatewayAttributeService(AttributeService):
    def __init__(self, aspace: AddressSpace, space: Space, send: Sender, timeout: float) -> None:
        super().__init__(aspace)
        self._aspace_ref = aspace
        self.space = space
        self.send = send
        self.timeout = timeout
        self._ids = itertools.count(1)

    async def write(self, params: ua.WriteParameters, user: User = User(role=UserRole.Admin)) -> list[ua.StatusCode]:
        if user.role == UserRole.Admin:  # the server's own session (e.g. set_application_uri)
            return await super().write(params, user)
        return [ua.StatusCode(await self._write_one(wv, user)) for wv in params.NodesToWrite]

    async def _write_one(self, wv: ua.WriteValue, user: User) -> int:
        who = f"{user.name or '?'} ({getattr(user, 'kilnd_role', '?')})"
        cmd = self.space.commands.get(wv.NodeId)
        if cmd is None:
            if wv.NodeId not in self._aspace_ref:
                return ua.StatusCodes.BadNodeIdUnknown
            log.info("write to read-only %s by %s refused", wv.NodeId.to_string(), who)
            return ua.StatusCodes.BadNotWritable
        if wv.AttributeId != ua.AttributeIds.Value:
            return ua.StatusCodes.BadNotWritable
        if wv.IndexRange:
            return ua.StatusCodes.BadWriteNotSupported
        if not (isinstance(user, GatewayUser) and user.may_write):
            log.warning("write %s by %s refused: only operators may write", cmd.label, who)
            return ua.StatusCodes.BadUserAccessDenied
        variant = wv.Value.Value if wv.Value is not None else None
        value = variant.Value if variant is not None else None
        try:
            fields = cmd.build(value)
        except WriteRefused as exc:
            log.warning("write %s = %r by %s refused: %s", cmd.label, value, who, exc)
            await self.space.show_result(cmd, f"refused by the gateway: {exc}")
            return exc.code
        if fields is None:  # e.g. writing false to an Acknowledge node: nothing to do
            return ua.StatusCodes.Good
        cid = f"opcua-{user.name or 'user'}-{next(self._ids)}"[:64]
        key = f"{cmd.prefix}/cmd/{cmd.kind}"
        outcome = await self.send(key, {"id": cid, **fields})
        code, text = status_of(outcome, self.timeout)
        if code == ua.StatusCodes.Good:
            log.info("write %s = %r by %s: %s (%s id=%s)", cmd.label, value, who, text, key, cid)
        else:
            log.warning(
                "write %s = %r by %s: %s -> %s (%s id=%s)",
                cmd.label,
                value,
                who,
                text,
                ua.StatusCode(code).name,
                key,
                cid,
            )
        await self.space.show_result(cmd, text)
        if code == ua.StatusCodes.Good and cmd.echo:
            shown = float(value) if cmd.vtype == ua.VariantType.Double else value
            await self.space.show(wv.NodeId, ua.Variant(shown, cmd.vtype))
        return code
