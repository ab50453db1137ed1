"""The operator panel's static files at `/` (the built frontend), open without a token.

`/?token=…` sets the token cookie and redirects to `/`, so the token leaves the address bar
and every later request (fetch, WebSocket, the 3D view's iframe) carries the cookie. The
page itself holds no data: everything it shows comes from the token-protected API.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles

from app.settings import Settings
from backend.deps import TOKEN_QUERY, set_token_cookie, valid_token

NOT_BUILT = """<!doctype html><meta charset="utf-8"><title>softarm</title>
<p>The operator panel is not built. <code>make run</code> builds it (npm ci, then the build);
the API is at <a href="/docs">/docs</a>.</p>"""


def mount_panel(app: FastAPI, settings: Settings) -> None:
    """Serve index.html at / and the hashed bundles under /assets/."""
    root = settings.panel_dir
    assets = root / "assets"
    if assets.is_dir():
        app.mount("/assets", StaticFiles(directory=assets), name="panel-assets")

    @app.get("/", include_in_schema=False)
    async def index(request: Request) -> Response:
        token = request.query_params.get(TOKEN_QUERY)
        if token is not None:
            response: Response = RedirectResponse("/", status_code=303)
            if valid_token(settings, token):
                set_token_cookie(response, request, token)
            return response
        page = root / "index.html"
        if not page.is_file():
            return HTMLResponse(NOT_BUILT)
        return FileResponse(page, headers={"Cache-Control": "no-cache"})
