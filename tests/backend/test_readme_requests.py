"""Every curl request the README shows is answered with success as written: its token, lease and
content type included (examples without them once met 401, then 422 with no hint).

The lines are read from the README's shell blocks and sent as curl would send them, to the API
server over a live control process (tests/backend/conftest.py), with the README's variables
($SOFTARM_URL, $SOFTARM_TOKEN, $LEASE) and `ID` (a calibration profile) filled in.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.ident.profiles import new_profile, save_profile
from drivers.params import JointParams
from tests.backend.conftest import AUTH, TOKEN
from tests.readme import shell_lines

pytestmark = pytest.mark.system


def _curls() -> list[str]:
    """Each `curl …` line, and the curl of each `NAME=$(curl … | …)` (the lease taken in a shell)."""
    out = []
    for line in shell_lines():
        inner = re.match(r"^\w+=\$\((curl .*?)\s*\|", line)
        if line.startswith("curl ") or inner is not None:
            out.append(inner.group(1) if inner is not None else line)
    return out


def _request(line: str, env: dict[str, str]) -> tuple[str, str, dict[str, str], str | None]:
    """(method, path, headers, body) of a curl line, its $VARIABLES and its comment resolved."""
    words = shlex.split(line, comments=True)[1:]
    method, url, headers, body = "GET", "", {}, None
    it = iter(words)
    for w in it:
        if w == "-X":
            method = next(it)
        elif w == "-H":
            name, _, value = next(it).partition(":")
            headers[name.strip()] = value.strip()
        elif w in ("-d", "--data"):
            body = next(it)
            method = "POST" if method == "GET" else method
        elif w in ("-s", "-S", "-f", "--fail"):
            continue
        elif not w.startswith("-"):
            url = w
        else:
            pytest.fail(f"{line!r}: {w} is not an option this test reads; teach it, or keep the README to -X -H -d")
    fill = lambda text: re.sub(r"\$\{?(\w+)\}?", lambda m: env[m.group(1)], text)  # noqa: E731
    headers = {k: fill(v) for k, v in headers.items()}
    if body is not None:
        headers.setdefault("Content-Type", "application/x-www-form-urlencoded")  # what curl -d sends
    return method, fill(url), headers, None if body is None else fill(body).replace('"ID"', f'"{env["ID"]}"')


def test_the_readme_shows_requests() -> None:
    assert len(_curls()) >= 3


@pytest.mark.parametrize("line", _curls())
def test_every_request_the_readme_shows_succeeds_as_written(api: TestClient, data_dir: Path, line: str) -> None:
    profile = new_profile({"params": {}, "runs": [], "fit_pct": {}, "warnings": []}, JointParams(), "readme")
    save_profile(data_dir, profile)
    lease = api.post("/api/lease", headers=AUTH, json={"holder": "readme", "force": True}).json()["lease_id"]
    h = {**AUTH, "X-Lease": lease}
    api.put("/api/controller/mode", headers=h, json={"mode": "off"})
    if "$LEASE" not in line:  # a line that takes the lease itself: it is free, as for the README's reader
        api.delete("/api/lease", headers=h)
    env = {"SOFTARM_URL": "", "SOFTARM_TOKEN": TOKEN, "LEASE": lease, "ID": profile.id}
    method, path, headers, body = _request(line, env)
    r = api.request(method, path, headers=headers, content=body)
    assert r.status_code < 300, (line, r.status_code, r.text)
    lease = api.post("/api/lease", headers=AUTH, json={"holder": "readme", "force": True}).json()["lease_id"]
    h = {**AUTH, "X-Lease": lease}  # leave nothing running for the next line
    cur = api.get("/api/experiments/current", headers=AUTH).json()
    if cur["active"]:
        api.post(f"/api/experiments/{cur['run_id']}/abort", headers=h)
    api.delete("/api/calibration/sequence", headers=h)
    api.put("/api/calibration", headers=h, json={"profile_id": None})
