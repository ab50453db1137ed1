"""The server's settings are every process's settings: `app.settings` (re-exported here).

They moved to app/ so that the catalog, the recorder and the CLI read the same object as the
server (app/ may not import backend/).
"""

from __future__ import annotations

from app.settings import Settings, get_settings, load_settings

__all__ = ["Settings", "get_settings", "load_settings"]
