"""FastAPI dependencies as Annotated aliases (one place, as the full-stack template keeps them).

Access: a token for everything (Bearer header, or `?token=` once and then a cookie); writes
also need the control lease in `X-Lease`. The e-stop needs the token only.
"""

from __future__ import annotations

import logging
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request, Response, WebSocket
from fastapi.security import APIKeyCookie, APIKeyHeader, APIKeyQuery, HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from app.rt.client import ControlClient
from app.rt.shm import SegmentError
from app.settings import Settings
from backend.context import Services
from backend.lease import QUEUE_HOLDER, Lease, LeaseManager

TOKEN_COOKIE = "softarm_token"
TOKEN_QUERY = "token"
_bearer = HTTPBearer(auto_error=False, description="The access token (printed by softarm run).")
_query = APIKeyQuery(name=TOKEN_QUERY, auto_error=False, description="The access token, once; a cookie keeps it.")
_cookie = APIKeyCookie(name=TOKEN_COOKIE, auto_error=False)
lease_header = APIKeyHeader(name="X-Lease", auto_error=False, description="The control lease (POST /api/lease).")


# Dependencies are async on purpose: a sync one is run in the thread pool, one thread hop
# (~1 ms under load) per dependency per request; these only compare strings and read memory.


async def get_services(request: Request) -> Services:
    return request.app.state.services  # type: ignore[no-any-return]


ServicesDep = Annotated[Services, Depends(get_services)]


log = logging.getLogger(__name__)

TokenValidator = Callable[[str | None], bool]
"""A token check, `(token) -> bool`: the server's is valid_token bound to its settings."""

UNAUTHORIZED_DETAIL = f"token: missing or wrong (Bearer header, ?{TOKEN_QUERY}= or the {TOKEN_COOKIE} cookie)"
WS_CLOSE_UNAUTHORIZED = 4401
"""The close code of a WebSocket without a valid token (the browser sees it, unlike a refused handshake)."""
WS_CLOSE_INVALID = 4422
"""The close code of a WebSocket with a bad query parameter (the reason names it and what is allowed)."""
WS_REASON_BYTES = 123  # RFC 6455: a close frame's payload is at most 125 bytes, 2 of them the code


async def close_with(ws: WebSocket, code: int, reason: str) -> None:
    """Accept, then close with `code` and `reason` (cut to what a close frame carries): a handshake
    refused before accepting is a bare HTTP 403 to the client, without the code or the reason."""
    raw = reason.encode()[:WS_REASON_BYTES].decode("utf-8", "ignore")
    await ws.accept()
    await ws.close(code=code, reason=raw)


def token_candidates(conn: HTTPConnection) -> list[str]:
    """Tokens a request or WebSocket carries: Bearer header, `token` query, `softarm_token` cookie."""
    found: list[str] = []
    auth = conn.headers.get("authorization", "")
    if auth[:7].lower() == "bearer ":
        found.append(auth[7:].strip())
    for token in (conn.query_params.get(TOKEN_QUERY), conn.cookies.get(TOKEN_COOKIE)):
        if token:
            found.append(token)
    return found


def valid_token(settings: Settings, token: str | None) -> bool:
    return token is not None and secrets.compare_digest(token.encode(), settings.token.encode())


def server_token_check(conn: HTTPConnection) -> TokenValidator:
    """The server's own token check, from the settings of the app the connection reached."""
    settings: Settings = conn.app.state.services.settings
    return lambda token: valid_token(settings, token)


def accepts(valid: TokenValidator, token: str | None) -> bool:
    """valid(token), failing closed: only True accepts; an exception rejects and is logged."""
    try:
        return valid(token) is True
    except Exception:
        log.exception("token check failed (treated as a wrong token)")
        return False


def authorized(conn: HTTPConnection, valid: TokenValidator | None = None) -> bool:
    """Whether a token the request or WebSocket carries passes `valid` (the server's by default).

    The one token check of every route, WebSocket and the viewer proxy; None is tried when the
    connection carries no token (a validator may accept that; the server's never does).
    """
    check = valid or server_token_check(conn)
    tokens: list[str | None] = [*token_candidates(conn)] or [None]
    return any(accepts(check, token) for token in tokens)


def unauthorized() -> HTTPException:
    """The 401 of a request without a valid token."""
    return HTTPException(status_code=401, detail=UNAUTHORIZED_DETAIL, headers={"WWW-Authenticate": "Bearer"})


def set_token_cookie(response: Response, conn: HTTPConnection, token: str) -> None:
    """The cookie that carries a valid token after a `?token=` (the panel, /docs, the 3D view and
    their fetches and WebSockets, whose URLs drop the query): HttpOnly, SameSite strict, Secure
    over https."""
    response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict", secure=conn.url.scheme == "https")


async def require_token(
    request: Request,
    response: Response,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    query: Annotated[str | None, Depends(_query)],
    cookie: Annotated[str | None, Depends(_cookie)],
) -> str:
    """How the request carried a valid token ("bearer", "query": then set as a cookie, "cookie"); else 401.

    The three parameters document the ways in the schema; `authorized` decides.
    """
    if not authorized(request):
        raise unauthorized()
    check = server_token_check(request)
    if bearer is not None and accepts(check, bearer.credentials):
        return "bearer"
    if query is not None and accepts(check, query):
        set_token_cookie(response, request, query)
        return "query"
    return "cookie"


TokenDep = Annotated[str, Depends(require_token)]


async def require_lease(
    _: TokenDep, services: ServicesDep, lease_id: Annotated[str | None, Depends(lease_header)]
) -> Lease:
    """The caller's lease (X-Lease) if it is the current one; else 403."""
    lease = services.leases.check(lease_id)
    if lease is None:
        cur = services.leases.current()
        held = f"held by {cur.holder!r}" if cur is not None else "not held"
        raise HTTPException(status_code=403, detail=f"X-Lease: a current control lease is required (lease {held})")
    return lease


LeaseDep = Annotated[Lease, Depends(require_lease)]

_operator_header = APIKeyHeader(name="X-Operator", auto_error=False,
                                description="Who acts, for the audit log, when no lease names them (the CLI sends "
                                            "`softarm queue pause (user@host)` and the like).")  # fmt: skip
OPERATOR_MAX = 64
OPERATOR_RULE = f"1 to {OPERATOR_MAX} printable characters"


@dataclass(frozen=True)
class Actor:
    """Who acts on the queue or stops the rig: the lease's holder when the request carries the current
    lease, else the X-Operator name (or the token's way in). `other` is a lease someone else holds."""

    who: str
    lease: Lease | None
    other: Lease | None

    def require_lease_free(self, leases: LeaseManager | None = None) -> None:
        """Refuse (409) a change while another operator holds the lease (pause and abort never are);
        with `leases`, as the lease stands now (a check again after an await)."""
        other = self.other if leases is None else _others_lease(leases, self.lease)
        if other is not None:
            held = f"lease: held by {other.holder!r} for {other.expires_s:.0f} s more"
            raise HTTPException(status_code=409, detail=f"{held}; take it with force (POST /api/lease, `--force`)")


def _others_lease(leases: LeaseManager, mine: Lease | None) -> Lease | None:
    """The current lease when it is another operator's: not the caller's, not the queue runner's
    (its own lease is nobody's: it never stands in an operator's way)."""
    cur = leases.current()
    if cur is None or cur.holder == QUEUE_HOLDER or (mine is not None and cur.lease_id == mine.lease_id):
        return None
    return cur


def operator_name(raw: str) -> str:
    """An X-Operator name as the audit records it: printable, at most 64 characters (a stop is never
    refused over how its sender is named)."""
    clean = "".join(c if c.isprintable() else "?" for c in raw).strip()[:OPERATOR_MAX]
    return clean or "?"


async def require_stopper(
    how: TokenDep,
    services: ServicesDep,
    lease_id: Annotated[str | None, Depends(lease_header)],
    operator: Annotated[str | None, Depends(_operator_header)],
) -> Actor:
    """The caller (token checked), its lease if it carries the current one, and anyone else's lease.
    As a stop's caller (the e-stop, the queue's pause and abort) it is never refused for its name,
    which the audit records cleaned (operator_name)."""
    lease = services.leases.check(lease_id)
    if lease is not None:
        return Actor(lease.holder, lease, None)
    return Actor(operator_name(operator) if operator else f"token ({how})", None, _others_lease(services.leases, None))


async def require_actor(
    actor: Annotated[Actor, Depends(require_stopper)],
    operator: Annotated[str | None, Depends(_operator_header)],
) -> Actor:
    """The caller of any other write: as require_stopper's, but a bad X-Operator is 422 naming it
    (it changes nothing)."""
    if operator is not None and not (0 < len(operator) <= OPERATOR_MAX and operator.isprintable()):
        raise HTTPException(status_code=422, detail=f"X-Operator: {OPERATOR_RULE} (got {operator[:80]!r})")
    return actor


ActorDep = Annotated[Actor, Depends(require_actor)]
StopperDep = Annotated[Actor, Depends(require_stopper)]


async def require_control(services: ServicesDep) -> ControlClient:
    """The live control process's client; 503 while it is down."""
    return services.link.get()


ControlDep = Annotated[ControlClient, Depends(require_control)]


@dataclass(frozen=True)
class JointRef:
    """The rig's joint a request addresses: its index in the rig and its name ("" for the testbed's
    one joint when no rig was named)."""

    index: int
    name: str
    named: bool = False  # whether the request named it (else the first, by default)

    @property
    def given(self) -> int | None:
        """Its index if the request named it, else None (a path then runs on its own first joint)."""
        return self.index if self.named else None


JOINT_QUERY_HELP = "The rig's joint this addresses, by name (default: its first; GET /api/rig lists them)."


async def require_joint(
    client: ControlDep, joint: Annotated[str | None, Query(max_length=32, description=JOINT_QUERY_HELP)] = None
) -> JointRef:
    """`?joint=NAME` as the live rig's joint; 422 naming it and the rig's joints when it has none so named."""
    try:
        index = client.seg.joint_index(joint)
    except SegmentError as exc:
        raise HTTPException(status_code=422, detail=str(exc)) from None
    return JointRef(index, client.seg.joints[index], joint is not None)


JointDep = Annotated[JointRef, Depends(require_joint)]
