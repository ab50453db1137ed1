"""The server's settings: one pydantic-settings object, from the environment or `.env`.

Every setting is listed in `.env.example`. The token is generated when unset, so a fresh
`softarm run` is protected and prints its URL with the token (like Jupyter).
"""

from __future__ import annotations

import secrets
from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """SOFTARM_* environment variables (or a `.env` file in the working directory)."""

    model_config = SettingsConfigDict(env_prefix="SOFTARM_", env_file=".env", extra="ignore")

    host: str = Field("127.0.0.1", description="Address the API server listens on.")
    port: int = Field(8000, ge=1, le=65535, description="Port of the API server (and the operator panel).")
    viser_port: int = Field(8080, ge=1, le=65535, description="Port of the 3D view (localhost only; proxied).")
    token: str = Field(default_factory=lambda: secrets.token_urlsafe(24), min_length=8,
                       description="Access token; generated at start when unset.")  # fmt: skip
    data_dir: Path = Field(Path("data"), description="Run files, the catalog and the audit log.")
    telemetry_hz: float = Field(50.0, gt=0, le=500, description="Default telemetry frame rate, Hz.")
    segment: str = Field("softarm", description="Shared-memory segment of the control process.")
    lease_s: float = Field(30.0, gt=0, le=3600, description="How long a control lease lasts without renewal, s.")
    panel_dir: Path = Field(Path(__file__).resolve().parents[1] / "frontend" / "dist",
                            description="The built operator panel (frontend/dist), served at /.")  # fmt: skip
    cors_origins: list[str] = Field(default_factory=list, description="Origins allowed by CORS (none by default).")

    @property
    def data_root(self) -> Path:
        return self.data_dir.expanduser().resolve()


@lru_cache
def get_settings() -> Settings:
    return Settings()
