"""Commands that talk to a running softarm server (`softarm calibrate`, `softarm queue`): where it
is, its token, its lease, and its refusals as one line each.

They use the REST API as the panel does, so what they do is audited and leased like any client.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator
from typing import Any

from app.cli.common import UsageError
from app.errors import one_line

URL = argparse.ArgumentParser(add_help=False)
"""The parent parser of a command that talks to the server: --url."""
URL.add_argument("--url", default=None, metavar="URL",
                 help="the server (default: http://SOFTARM_HOST:SOFTARM_PORT of the settings)")  # fmt: skip

FORCE = argparse.ArgumentParser(add_help=False)
"""The parent parser of a command that takes the lease: --force."""
FORCE.add_argument("--force", action="store_true",
                   help="take the lease from whoever holds it (audited as a takeover)")  # fmt: skip


class NoServerError(UsageError):
    """No softarm server answers where the settings point (or no token to ask it with)."""


def operator(command: str) -> str:
    """Who this command acts as, for the lease and the audit log: `softarm queue (user@host)`."""
    import getpass
    import socket

    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no name for this uid (a container's)
        user = f"uid {os.getuid()}"
    name = f"softarm {command} ({user}@{socket.gethostname()})"
    # A header carries ASCII: a user or host named in another script is spelt with '?' rather than
    # failing the request (an e-stop above all).
    return "".join(c if c.isascii() and c.isprintable() else "?" for c in name)[:64]


def base_url(url: str | None, host: str, port: int) -> str:
    """The server's address: --url, else the settings' host (a wildcard one as localhost) and port."""
    if url is not None:
        if not url.startswith(("http://", "https://")):
            raise UsageError(f"--url: an http:// or https:// address (got {url!r})")
        return url.rstrip("/")
    return f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}"


def detail(r: Any) -> str:
    """A refusal's detail as one line (the server names the field and what is allowed)."""
    try:
        body = r.json()
        text = body.get("detail", r.text) if isinstance(body, dict) else r.text
    except ValueError:
        text = r.text
    if isinstance(text, dict):
        text = text.get("message", str(text))
    return str(text).splitlines()[0] if text else f"HTTP {r.status_code}"


@contextlib.contextmanager
def connect(url: str | None, command: str) -> Iterator[Any]:
    """An httpx.Client on the server with the token, after a health check that names what is wrong."""
    import httpx

    from app.settings import load_settings

    settings = load_settings()
    if "token" not in settings.model_fields_set:
        raise NoServerError(f"SOFTARM_TOKEN: softarm {command} needs the server's token (the one in its panel URL); "
                         "set SOFTARM_TOKEN in the environment or .env")  # fmt: skip
    base = base_url(url, settings.host, settings.port)
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {settings.token}"}, timeout=10.0,
                      trust_env=False) as http:  # fmt: skip
        try:
            health = http.get("/api/health")
        except httpx.HTTPError as exc:
            where = "--url" if url is not None else "SOFTARM_HOST, SOFTARM_PORT"
            raise NoServerError(f"{where}: no softarm server answers at {base} ({one_line(exc)}); start `softarm run` "
                             "or `softarm serve --headless`") from None  # fmt: skip
        if health.status_code == 401:
            raise UsageError(f"SOFTARM_TOKEN: the server at {base} refuses this token")
        try:
            yield http
        except UsageError:  # the command's own one line (a refusal the server explained)
            raise
        except httpx.HTTPError as exc:  # it stopped answering, or timed out, after the health check
            raise UsageError(f"{base}: the server did not answer softarm {command} ({one_line(exc)})") from None
        except ValueError as exc:  # an answer that is not softarm's JSON (another server on that port)
            raise UsageError(f"{base}: not a softarm server's answer to softarm {command} ({one_line(exc)})") from None


@contextlib.contextmanager
def leased(http: Any, holder: str, force: bool = False) -> Iterator[dict[str, str]]:
    """The lease taken as `holder` for the block (released after): the X-Lease header to send.

    Held by someone else: one line naming them (the server's), and that --force takes it."""
    r = http.post("/api/lease", json={"holder": holder, "force": force})
    if r.status_code != 200:
        hint = " (--force, audited), or wait for it" if r.status_code == 409 else ""
        raise UsageError(f"{detail(r)}{hint}")
    lease = {"X-Lease": r.json()["lease_id"]}
    try:
        yield lease
    finally:
        http.delete("/api/lease", headers=lease)
