"""The settings of every softarm process: one pydantic-settings object, from the environment or `.env`.

Every setting is a `SOFTARM_*` environment variable (or a line of `.env` in the working
directory; the environment wins) and is listed in `.env.example`. The catalog, the recorder,
the CLI's defaults and the server all read this one object, so `SOFTARM_DATA_DIR` in `.env`
means the same to each of them. A bad value is a `UsageError` naming the variable and what is
allowed (the CLI's one line and exit status 2), raised before anything starts. The token is
generated when unset, so a fresh `softarm run` is protected and prints its URL with the token.
"""

from __future__ import annotations

import json
import secrets
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, ValidationError, ValidationInfo, field_validator
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from app.bounds import field_bounds
from app.errors import UsageError, error_line
from app.rt.naming import DEFAULT_NAME, SEGMENT_RULE, check_segment_name

ENV_PREFIX = "SOFTARM_"
DEFAULT_SEGMENT = DEFAULT_NAME


class Settings(BaseSettings):
    """SOFTARM_* environment variables (or a `.env` file in the working directory)."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, env_file=".env", env_ignore_empty=True, extra="ignore")

    host: str = Field("127.0.0.1", min_length=1, description="Address the API server listens on.")
    port: int = Field(8000, ge=1, le=65535, description="Port of the API server (and the operator panel).")
    viser_port: int = Field(8080, ge=1, le=65535, description="Port of the 3D view (localhost only; proxied).")
    token: str = Field(default_factory=lambda: secrets.token_urlsafe(24), min_length=8,
                       description="Access token; generated at start when unset.")  # fmt: skip
    data_dir: Path = Field(Path("data"), description="Run files, the catalog and the audit log.")
    telemetry_hz: float = Field(50.0, gt=0, le=500, allow_inf_nan=False, description="Default telemetry rate, Hz.")
    segment: str = Field(DEFAULT_SEGMENT, description="Shared-memory segment of the control process.")
    lease_s: float = Field(30.0, gt=0, le=3600, allow_inf_nan=False,
                           description="How long a control lease lasts without renewal, s.")  # fmt: skip
    panel_dir: Path = Field(Path(__file__).resolve().parents[1] / "frontend" / "dist",
                            description="The built operator panel (frontend/dist), served at /.")  # fmt: skip
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Origins allowed by CORS, a JSON list (none by default)."
    )

    @field_validator("segment")
    @classmethod
    def _plain_segment_name(cls, v: str) -> str:
        """The one rule of app.rt.naming.segment_path (the message names the variable, not `name`)."""
        try:
            return check_segment_name(v)
        except UsageError:
            raise ValueError(SEGMENT_RULE) from None

    @field_validator("viser_port")
    @classmethod
    def _not_the_api_port(cls, v: int, info: ValidationInfo) -> int:
        if v == info.data.get("port"):
            raise ValueError("a port other than SOFTARM_PORT, the API server's")
        return v

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _json_list(cls, v: Any) -> Any:
        if not isinstance(v, str):
            return v
        try:
            parsed = json.loads(v)
        except json.JSONDecodeError:
            parsed = None
        if not isinstance(parsed, list) or not all(isinstance(o, str) for o in parsed):
            raise ValueError('a JSON list of origins, e.g. ["http://lab.example:5173"]')
        return parsed

    @property
    def data_root(self) -> Path:
        """The data directory as an absolute path."""
        return self.data_dir.expanduser().resolve()


def env_name(field: str) -> str:
    """The environment variable of a setting: `port` → `SOFTARM_PORT`."""
    return f"{ENV_PREFIX}{field.upper()}"


def _allowed(info: FieldInfo | None) -> str:
    """What a numeric setting allows ('an integer from 1 to 65535'), or '' for other settings."""
    bounds = field_bounds(info) if info is not None else None
    return bounds.describe() if bounds is not None and bounds.bounded else ""


_NOT_ECHOED = object()  # what error_line is given for a secret's value: never echoed


def settings_error(exc: ValidationError) -> UsageError:
    """One line naming the first bad setting's variable and what is allowed (app.errors.error_line).

    The value is echoed when short and safe, never the token's. A check across settings
    (no field in its location) says its own line. No SettingsError reaches here: the one
    setting pydantic-settings would JSON-decode, cors_origins, is NoDecode and parsed by its validator.
    """
    err: dict[str, Any] = dict(exc.errors()[0])
    if err.get("loc"):
        field = str(err["loc"][0])
        err["loc"] = (env_name(field),)
        own = err.get("type") == "value_error"  # a validator's own message says more than the bounds
        allowed = "" if own else _allowed(Settings.model_fields.get(field))
        err["msg"] = allowed or str(err.get("msg", "invalid")).removeprefix("Value error, ")
        if field == "token":
            err["input"] = _NOT_ECHOED
    return UsageError(error_line([err]))


def unknown_dotenv_keys(path: Path = Path(".env")) -> list[tuple[str, str | None]]:
    """The SOFTARM_* keys of `.env` that are no setting (a misspelling is otherwise ignored in
    silence), each with the setting it most likely meant (None: none close)."""
    import difflib

    from dotenv import dotenv_values

    if not path.is_file():
        return []
    known = [ENV_PREFIX + name.upper() for name in Settings.model_fields]
    try:
        keys = [k for k in dotenv_values(path) if k.upper().startswith(ENV_PREFIX)]
    except (OSError, UnicodeDecodeError):
        return []
    return [(k, next(iter(difflib.get_close_matches(k.upper(), known, 1, 0.8)), None)) for k in keys
            if k.upper() not in known]  # fmt: skip


def load_settings(**values: Any) -> Settings:
    """The settings, read now from the environment and `.env` (`values` override them); UsageError if bad."""
    try:
        return Settings(**values)
    except ValidationError as exc:
        raise settings_error(exc) from None


@lru_cache
def get_settings() -> Settings:
    """The process's settings, read once (the server's; the CLI reads them when a command starts)."""
    return load_settings()
