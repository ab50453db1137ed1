"""The panel's generated types match the server: a schema change without `make types` fails here."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from backend.typegen import FRONTEND_API, openapi_text, telemetry_ts

FRONTEND = FRONTEND_API.parents[1]
HINT = "run `make types` (python -m backend.typegen, then npm run gen:api) and commit the result"


def test_openapi_json_is_what_the_server_serves() -> None:
    assert (FRONTEND_API / "openapi.json").read_text() == openapi_text(), HINT


def test_telemetry_layout_is_what_the_server_sends() -> None:
    assert (FRONTEND_API / "telemetry.gen.ts").read_text() == telemetry_ts(), HINT


def test_schema_d_ts_is_generated_from_that_openapi(tmp_path: Path) -> None:
    tool = FRONTEND / "node_modules" / ".bin" / "openapi-typescript"
    if not tool.exists():
        pytest.fail(f"{tool} missing: `make test` installs the frontend's packages (npm ci)")
    assert shutil.which("node"), "node is needed for the frontend"
    out = tmp_path / "schema.d.ts"
    src = tmp_path / "openapi.json"
    src.write_text(openapi_text())
    flags = json.loads((FRONTEND / "package.json").read_text())["scripts"]["gen:api"].split("schema.d.ts", 1)[1].split()
    subprocess.run([str(tool), str(src), "-o", str(out), *flags], check=True, capture_output=True, cwd=FRONTEND)
    assert (FRONTEND_API / "schema.d.ts").read_text() == out.read_text(), HINT
