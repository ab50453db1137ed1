"""The operator server: FastAPI over the control process's shared memory.

It reads the segment and writes commands to its mailbox; it never runs a control law, and
nothing it does can slow the loop (the loop never waits on a reader).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import sys
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse

from app.experiments.audit import AuditLog
from app.rt import shm
from backend.control import ControlLink
from backend.deps import Services, require_token, valid_token
from backend.events import EventBus, watch_state
from backend.hub import TelemetryHub
from backend.lease import LeaseManager
from backend.panel import mount_panel
from backend.routers import controller, experiments, lease, runs, sweeps, system, ws
from backend.routers.viewer_proxy import viewer_router
from backend.settings import Settings, get_settings
from backend.sweeps import SweepJobs

log = logging.getLogger(__name__)


def _field_message(exc: RequestValidationError) -> str:
    """One line naming the first bad field and what is allowed."""
    errors = exc.errors()
    if not errors:
        return "invalid request"
    err = errors[0]
    loc = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path"))
    return f"{loc or 'request'}: {err.get('msg', 'invalid')}"


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API server for one control process (settings.segment)."""
    settings = settings or get_settings()
    services = Services(
        settings=settings,
        link=ControlLink(settings.segment),
        leases=LeaseManager(settings.lease_s),
        audit=AuditLog(settings.data_root),
        events=EventBus(),
        sweeps=SweepJobs(settings.data_root),
    )
    hub = TelemetryHub(settings.segment)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        services.events.bind(asyncio.get_running_loop())
        tasks = [asyncio.create_task(hub.run()), asyncio.create_task(watch_state(services.events, services.link))]
        try:
            yield
        finally:
            for t in tasks:
                t.cancel()
            services.link.close()

    app = FastAPI(
        title="softarm",
        version="0.1.0",
        description="Operator API of the softarm control process: state, controller, experiments, runs, lease.",
        lifespan=lifespan,
    )
    app.state.services = services
    app.state.hub = hub
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"], allow_credentials=True)  # fmt: skip

    @app.exception_handler(shm.SegmentError)
    async def segment_error(request: Request, exc: shm.SegmentError) -> JSONResponse:
        return JSONResponse(status_code=503, content={"detail": f"control process unavailable: {exc}"})

    @app.exception_handler(RequestValidationError)
    async def validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": _field_message(exc), "errors": _jsonable(exc.errors())})

    for r in (system.router, controller.router, experiments.router, runs.router, sweeps.router, lease.router,
              ws.router):  # fmt: skip
        app.include_router(r)
    # The 3D view (viser, localhost only) behind the token, from the same origin as the panel.
    app.include_router(
        viewer_router(
            f"http://127.0.0.1:{settings.viser_port}",
            require_token,
            valid_token=functools.partial(valid_token, settings),
        )
    )

    mount_panel(app, settings)
    return app


def _jsonable(errors: Any) -> Any:
    out = []
    for e in errors:
        out.append({k: (v if isinstance(v, str | int | float | list | type(None)) else str(v)) for k, v in e.items()})
    return out


def serve(settings: Settings | None = None) -> None:
    """Run the API server with uvicorn (what `softarm api` does)."""
    import uvicorn

    settings = settings or get_settings()
    # A route's worker thread waking from its wait for the loop's acknowledgement would
    # otherwise queue for the GIL behind the event loop for up to 5 ms (CPython's default).
    sys.setswitchinterval(0.0005)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="warning")
