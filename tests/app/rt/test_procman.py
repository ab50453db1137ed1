"""The supervisor's logs: one file per segment and child, and a failed start names its own last line."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest

from app.errors import UsageError
from app.rt.procman import Child, Supervisor
from app.settings import Settings


def _failing(segment: str, log_dir: Path, says: str) -> Supervisor:
    """A supervisor whose control child writes `says` (if anything) to stderr and exits."""
    code = f"import sys; sys.stderr.write({says!r}); sys.exit(3)"
    return Supervisor(segment, [Child("control", [sys.executable, "-c", code], control=True)], log_dir=log_dir)


def test_a_failed_start_reports_its_own_childs_last_line(tmp_path: Path) -> None:
    """Two softarms sharing a data dir, and an earlier failed start: neither line is reported as this one's."""
    with pytest.raises(UsageError, match=r"r3-a: no driver here$") as a:
        _failing("r3-a", tmp_path, "r3-a: no driver here\n").start()
    assert str(a.value).endswith(": r3-a: no driver here")
    with pytest.raises(UsageError) as b:
        _failing("r3-b", tmp_path, "r3-b: port taken\n").start()
    assert str(b.value).endswith(": r3-b: port taken")
    with pytest.raises(UsageError) as again:
        _failing("r3-a", tmp_path, "").start()  # silent this time: the earlier line is not this start's
    assert str(again.value) == "control did not start publishing on /dev/shm/r3-a"
    assert (tmp_path / "r3-a" / "control.log").read_text() == "r3-a: no driver here\n"  # kept, not overwritten
    assert (tmp_path / "r3-b" / "control.log").read_text() == "r3-b: port taken\n"


def test_the_claim_checks_the_ports_of_the_settings_it_was_given(tmp_path: Path) -> None:
    """Not the environment's strings (with defaults of its own): what the children are given."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        settings = Settings(port=port, viser_port=19398, data_dir=tmp_path)
        sup = Supervisor("r3-claim", [Child("api", ["true"])], env={"SOFTARM_PORT": "19399"}, settings=settings)
        with pytest.raises(UsageError, match=rf"^SOFTARM_PORT {port}: 127.0.0.1:{port} is in use"):
            sup.claim()
    sup.claim()  # free now
    sup.release()


def _api_child(port: int, delay_s: float, then: str = "serve") -> Child:
    """An "api" child that answers GET with 200 on `port` after `delay_s` (or exits saying why)."""
    code = f"""import http.server, sys, time
time.sleep({delay_s})
if {then!r} == "exit":
    sys.stderr.write("softarm: error: SOFTARM_TOKEN: too short\\n"); sys.exit(2)
class H(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        self.send_response(200); self.end_headers(); self.wfile.write(b"ok")
    def log_message(self, *args): pass
http.server.HTTPServer(("127.0.0.1", {port}), H).serve_forever()
"""
    return Child("api", [sys.executable, "-c", code])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_user_is_told_the_url_only_once_the_server_answers(tmp_path: Path) -> None:
    """`make run` prints the panel's URL when a request to it is answered, not while the server imports."""
    import urllib.request

    port = _free_port()
    url = f"http://127.0.0.1:{port}/api/health"
    answered: list[bool] = []

    def ready() -> None:
        with urllib.request.urlopen(url, timeout=2.0) as r:  # at the moment the user reads the line
            answered.append(r.status == 200)
        sup.request_stop()

    sup = Supervisor("r3-ready", [_api_child(port, 1.0)], log_dir=tmp_path, env={"SOFTARM_TOKEN": "t" * 32},
                     settings=Settings(port=port, data_dir=tmp_path), ready_url=url, on_ready=ready)  # fmt: skip
    sup.run(poll_s=0.05)
    assert answered == [True]


def test_a_server_that_dies_while_starting_is_one_line_and_no_url(tmp_path: Path) -> None:
    told: list[str] = []
    port = _free_port()
    sup = Supervisor("r3-dies", [_api_child(port, 0.2, then="exit")], log_dir=tmp_path,
                     env={"SOFTARM_TOKEN": "t" * 32}, settings=Settings(port=port, data_dir=tmp_path),
                     ready_url=f"http://127.0.0.1:{port}/api/health", on_ready=lambda: told.append("url"))  # fmt: skip
    with pytest.raises(UsageError) as e:
        sup.run(poll_s=0.05)
    assert str(e.value) == "api ended while starting: SOFTARM_TOKEN: too short"
    assert told == []
