"""FastAPI dependencies as Annotated aliases (one place, as the full-stack template keeps them).

Access: a token for everything (Bearer header, or `?token=` once and then a cookie); writes
also need the control lease in `X-Lease`. The e-stop needs the token only.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Response
from fastapi.security import APIKeyCookie, APIKeyHeader, APIKeyQuery, HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from app.experiments.audit import AuditLog
from app.rt.client import ControlClient
from app.settings import Settings
from backend.control import ControlLink
from backend.events import EventBus
from backend.lease import Lease, LeaseManager
from backend.sweeps import SweepJobs

TOKEN_COOKIE = "softarm_token"
TOKEN_QUERY = "token"
_bearer = HTTPBearer(auto_error=False, description="The access token (printed by softarm run).")
_query = APIKeyQuery(name=TOKEN_QUERY, auto_error=False, description="The access token, once; a cookie keeps it.")
_cookie = APIKeyCookie(name=TOKEN_COOKIE, auto_error=False)
_lease_header = APIKeyHeader(name="X-Lease", auto_error=False, description="The control lease (POST /api/lease).")


@dataclass
class Services:
    """What the routes share, held on app.state.services."""

    settings: Settings
    link: ControlLink
    leases: LeaseManager
    audit: AuditLog
    events: EventBus
    sweeps: SweepJobs


# Dependencies are async on purpose: a sync one is run in the thread pool, one thread hop
# (~1 ms under load) per dependency per request; these only compare strings and read memory.


async def get_services(request: Request) -> Services:
    return request.app.state.services  # type: ignore[no-any-return]


ServicesDep = Annotated[Services, Depends(get_services)]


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


def set_token_cookie(response: Response, settings: Settings) -> None:
    """The cookie that carries the token after a `?token=` (the panel, /docs, their fetches)."""
    response.set_cookie(TOKEN_COOKIE, settings.token, httponly=True, samesite="strict")


async def require_token(
    response: Response,
    services: ServicesDep,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    query: Annotated[str | None, Depends(_query)],
    cookie: Annotated[str | None, Depends(_cookie)],
) -> str:
    """The token from the header, the query (then set as a cookie) or the cookie; else 401."""
    settings = services.settings
    if bearer is not None and valid_token(settings, bearer.credentials):
        return "bearer"
    if valid_token(settings, query):
        set_token_cookie(response, settings)
        return "query"
    if valid_token(settings, cookie):
        return "cookie"
    raise HTTPException(status_code=401, detail="token: missing or wrong (Bearer header, ?token= or cookie)")


TokenDep = Annotated[str, Depends(require_token)]


async def require_lease(
    _: TokenDep, services: ServicesDep, lease_id: Annotated[str | None, Depends(_lease_header)]
) -> Lease:
    """The caller's lease (X-Lease) if it is the current one; else 403."""
    lease = services.leases.check(lease_id)
    if lease is None:
        cur = services.leases.current()
        held = f"held by {cur.holder!r}" if cur is not None else "not held"
        raise HTTPException(status_code=403, detail=f"X-Lease: a current control lease is required (lease {held})")
    return lease


LeaseDep = Annotated[Lease, Depends(require_lease)]


async def require_control(services: ServicesDep) -> ControlClient:
    """The live control process's client; 503 while it is down."""
    return services.link.get()


ControlDep = Annotated[ControlClient, Depends(require_control)]
