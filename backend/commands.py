"""Sending a command: audited, answered, and a refusal raised as the backend's domain error.

Routes that command are async and await the loop's answer on the event loop: a worker
thread would add a hop and, under telemetry load, a wait for the GIL (p99 11.6 ms against
6.9 ms for a gain change, measured with a 500 Hz telemetry client beside it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from app.rt.client import Ack, Command, CommandRefusedError, ControlClient
from backend.context import Services
from backend.control import raise_for
from backend.refusals import InvalidError, UnavailableError


async def audited(
    services: Services,
    who: str,
    action: str,
    request: Any,
    client: ControlClient,
    build: Callable[[], Command],
    field: str | None = None,
) -> Ack:
    """Build and send a command; record it with its outcome; a refusal is ConflictError or InvalidError naming
    the cause, no answer in time UnavailableError."""
    try:
        ack = await client.acall(build(), check=False)
    except ValueError as exc:  # the client-side validation named the field
        services.audit.record(who, action, request, "invalid", str(exc))
        raise InvalidError(str(exc)) from None
    except (TimeoutError, CommandRefusedError) as exc:
        services.audit.record(who, action, request, "error", str(exc))
        raise UnavailableError(str(exc)) from None
    services.audit.record(who, action, request, "applied" if ack.applied else "refused", ack.reason)
    return raise_for(ack, field)
