"""The operator server: FastAPI over the control process's shared memory.

It reads the segment and writes commands to its mailbox; it never runs a control law, and
nothing it does can slow the loop (the loop never waits on a reader).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import importlib
import logging
import sys
import threading
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI, Request, WebSocket
from fastapi.exceptions import RequestValidationError, WebSocketRequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse

from app.errors import error_line, json_safe, safe_echo
from app.experiments.audit import AuditLog
from app.experiments.plans import PLAN_KINDS, warm_up
from app.rt import lifeline, shm
from app.settings import Settings, get_settings
from backend.calibration_job import CalibrationJobs
from backend.context import Services
from backend.control import ControlLink
from backend.deps import WS_CLOSE_INVALID, TokenDep, close_with, set_token_cookie, valid_token
from backend.events import EventBus, watch_state
from backend.hub import TelemetryHub
from backend.lease import LeaseManager
from backend.panel import mount_panel
from backend.queue import QueueRunner
from backend.refusals import RefusedError
from backend.routers import calibration, controller, experiments, lease, queue, replay, runs, sweeps, system, ws
from backend.routers.viewer_proxy import viewer_router
from backend.status import watch_status
from backend.sweeps import SweepJobs

log = logging.getLogger(__name__)

DESCRIPTION = """Operator API of the softarm control process: state, controller, experiments, runs, lease.

Every route needs the token (Bearer header, or `?token=` once and then a cookie); writes also need
the control lease (`X-Lease`). Bad input is answered 422 with `detail` naming the field and what is
allowed; numbers must be finite and within their ranges (`1e400` is refused, as are booleans where
a number is expected). Gains that reach the control loop (PUT /api/controller/gains, gains in
POST /api/experiments) pass the stability gate: 409 with the analysis unless `force`. Sweeps run
on the simulator in a child process and never reach the loop: they are bounded, not gated.
"""


_SOURCES = ("body", "query", "path", "header", "cookie")  # where FastAPI says a value came from


def _field_message(exc: RequestValidationError | WebSocketRequestValidationError) -> str:
    """One line naming the first bad field and what is allowed (the value only when safe to echo)."""
    errors = exc.errors()
    if errors and errors[0].get("type") == "json_invalid":
        return f"body: not valid JSON ({errors[0].get('ctx', {}).get('error', 'decode error')})"
    return error_line(errors, tags=PLAN_KINDS, skip=_SOURCES)


def jsonable_errors(errors: Any) -> list[dict[str, Any]]:
    """pydantic's errors for a 422 body: loc, msg, type, ctx; the input only when safe to echo.

    The input is what was sent: `1e400` arrives as inf, which JSON cannot carry back, and a
    whole body is no help in an error, so a value is echoed only as safe_echo allows.
    """
    out = []
    for e in errors:
        item = {k: json_safe(v) for k, v in e.items() if k in ("type", "loc", "msg", "ctx")}
        got = safe_echo(e.get("input"))
        if got is not None:
            item["input"] = json_safe(e.get("input"))
        out.append(item)
    return out


WARM_IMPORTS: tuple[str, ...] = ("control", "app.ident.response")
"""What the server's first analysis and first calibration fit need and its start does not load
(python-control with matplotlib, SciPy's signal package: 2.5 s and 0.8 s): loaded in a thread once
it serves, so neither a start nor a first request waits for them (the import lock orders the two)."""


def _warm_imports() -> None:
    for name in WARM_IMPORTS:
        importlib.import_module(name)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API server for one control process (settings.segment)."""
    settings = settings or get_settings()
    services = Services(
        settings=settings,
        link=ControlLink(settings.segment),
        leases=LeaseManager(settings.lease_s),
        audit=AuditLog(settings.data_root, segment=settings.segment),
        events=EventBus(),
        sweeps=SweepJobs(settings.data_root),
        calibration=CalibrationJobs(),
    )
    hub = TelemetryHub(settings.segment)
    services.replay.on_change = lambda state: services.events.publish("replay", **state.model_dump())
    runner = services.queue = QueueRunner(services)

    running = threading.Lock()  # held by the lifespan that runs the background tasks

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # One app, one set of background tasks: a second lifespan entered while one runs (a test
        # client beside another, each on its own event loop) shares them and tears nothing down,
        # or two queue runners would step one queue and the second's shutdown close the first's store.
        if not running.acquire(blocking=False):
            log.warning("a second lifespan of this app: it shares the running one's tasks")
            yield
            return
        try:
            async with _tasks():
                yield
        finally:
            running.release()

    @contextlib.asynccontextmanager
    async def _tasks() -> AsyncIterator[None]:
        """The server's background tasks, from start-up to shutdown."""
        services.events.bind(asyncio.get_running_loop())
        await asyncio.to_thread(warm_up)  # before it serves: no request loads the compiled plans
        threading.Thread(target=_warm_imports, name="warm-imports", daemon=True).start()
        watcher = watch_state(
            services.events,
            services.link,
            data_root=services.settings.data_root,
            on_trip=services.replay.stop,  # a trip ends a replay: every view shows the live joint in its fault
            audit=services.audit,
        )
        status = watch_status(services.events, services.link, services.leases)
        tasks = [asyncio.create_task(hub.run()), asyncio.create_task(watcher), asyncio.create_task(status),
                 asyncio.create_task(runner.run())]  # fmt: skip
        try:
            yield
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.to_thread(services.sweeps.stop_all)  # no sweep outlives its server
            await services.calibration.close()  # nor a calibration sequence its plan
            await runner.close()
            services.audit.close()  # every thread's connection: a server made and stopped leaves no file open
            services.link.close()

    app = FastAPI(
        title="softarm",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        # The schema and its pages need the token like everything else (below).
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.services = services
    app.state.hub = hub
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"], allow_credentials=True)  # fmt: skip

    @app.exception_handler(RefusedError)
    async def refused(request: Request, exc: RefusedError) -> JSONResponse:
        """A service's refusal (backend.refusals) as the HTTP answer of its kind: 409, 422 or 503."""
        return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail})

    @app.exception_handler(shm.SegmentError)
    async def segment_error(request: Request, exc: shm.SegmentError) -> JSONResponse:
        return JSONResponse(status_code=503, content={"detail": f"control process unavailable: {exc}"})

    @app.exception_handler(RequestValidationError)
    async def validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        detail = _field_message(exc)
        kind = request.headers.get("content-type", "").split(";")[0].strip()
        errors = exc.errors()
        if errors and tuple(errors[0].get("loc", ())) == ("body",) and kind != "application/json":
            # curl's -d sends a form: the body is not read as JSON at all, so say what to send
            detail = f"body: send JSON with Content-Type: application/json (got {kind or 'no Content-Type'})"
        return JSONResponse(status_code=422, content={"detail": detail, "errors": jsonable_errors(errors)})

    @app.exception_handler(WebSocketRequestValidationError)
    async def ws_validation(ws: WebSocket, exc: WebSocketRequestValidationError) -> None:
        """A WebSocket's bad query: accepted, then closed with WS_CLOSE_INVALID and the one line naming
        the field (closed before accepting, a browser would see a bare HTTP 403 and no reason)."""
        await close_with(ws, WS_CLOSE_INVALID, _field_message(exc))

    _schema_routes(app, settings)

    for r in (system.router, controller.router, experiments.router, runs.router, sweeps.router, lease.router,
              calibration.router, replay.router, queue.router, ws.router):  # fmt: skip
        app.include_router(r)
    # The 3D view (viser, localhost only) behind the token, from the same origin as the panel.
    viser_url = f"http://127.0.0.1:{settings.viser_port}"
    app.include_router(viewer_router(viser_url, functools.partial(valid_token, settings)))

    mount_panel(app, settings)
    return app


def _schema_routes(app: FastAPI, settings: Settings) -> None:
    """/openapi.json and /docs behind the token (a browser: `/docs?token=…` once, then the cookie).

    The schema lists every route and field of a lab rig's control server: it is not public.
    `python -m backend.typegen` builds it in-process (app.openapi()), without a request.
    """

    @app.get("/openapi.json", include_in_schema=False)
    async def openapi(_: TokenDep) -> JSONResponse:
        return JSONResponse(app.openapi())

    @app.get("/docs", include_in_schema=False)
    async def docs(how: TokenDep, request: Request) -> HTMLResponse:
        page = get_swagger_ui_html(openapi_url="/openapi.json", title=f"{app.title} API")
        if how == "query":  # the page's fetch of /openapi.json carries no query: the cookie does
            set_token_cookie(page, request, settings.token)
        return page


def serve(settings: Settings | None = None) -> None:
    """Run the API server with uvicorn (what `softarm api` does)."""
    import uvicorn

    settings = settings or get_settings()
    lifeline.watch()  # started by `softarm run`/`serve`: stop when the supervisor dies
    # A route's worker thread waking from its wait for the loop's acknowledgement would
    # otherwise queue for the GIL behind the event loop for up to 5 ms (CPython's default).
    sys.setswitchinterval(0.0005)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="warning")
