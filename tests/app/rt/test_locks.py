"""Claims on segments, rigs and ports: one holder each, named in the refusal, gone with its holder."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest

from app.errors import UsageError
from app.rt import locks

HOLD = """
import subprocess, sys, time
from app.rt import locks
lock = locks.claim_control(sys.argv[1])
# Outlives its parent, and is given every fd (close_fds=False): close-on-exec alone keeps the lock from it.
child = subprocess.Popen(["sleep", "60"], close_fds=False)
print("held", child.pid, flush=True)
time.sleep(60)
"""


def _name() -> str:
    return f"h1-unit-{uuid.uuid4().hex[:8]}"


def test_one_control_process_per_segment_and_the_refusal_names_it() -> None:
    name = _name()
    held = locks.claim_control(name)
    try:
        with pytest.raises(UsageError) as exc:
            locks.claim_control(name)
        msg = str(exc.value)
        assert msg.startswith(f"--name {name}: segment in use by") and f"kill {os.getpid()}" in msg
        assert "\n" not in msg
        with pytest.raises(UsageError, match="segment in use"):  # nor a supervisor while it runs
            locks.claim_supervisor(name, {})
    finally:
        locks.release_all(held)
    assert not locks.segment_lock_path(name, locks.CONTROL).exists()  # released: its file is gone
    locks.release_all(locks.claim_control(name))  # and the segment is free again


def test_a_supervised_segment_refuses_any_control_process_but_its_child() -> None:
    name = _name()
    sup = locks.claim_supervisor(name, {})
    try:
        # This process holds the supervisor lock; a control process is allowed only as its child.
        with pytest.raises(UsageError, match=f"pid {os.getpid()}"):
            locks.claim_control(name)
        code = f"from app.rt import locks; locks.release_all(locks.claim_control({name!r})); print('ok')"
        child = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert child.stdout.strip() == "ok", child.stderr
    finally:
        locks.release_all(sup)


def test_a_control_claim_holds_its_own_lock_before_it_looks_at_the_supervisors(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Of a control process and a supervisor claiming at the same moment, one sees the other."""
    name = _name()
    seen: list[bool] = []
    looked_up = locks.holder_of

    def holder_of(path: Path) -> locks.Holder | None:
        if path == locks.segment_lock_path(name, locks.SUPERVISOR):
            fd = locks.open_locked(locks.segment_lock_path(name, locks.CONTROL))  # a new open file: refused if held
            seen.append(fd is None)
            if fd is not None:
                os.close(fd)
        return looked_up(path)

    monkeypatch.setattr(locks, "holder_of", holder_of)
    locks.release_all(locks.claim_control(name))
    assert seen == [True]


def test_a_dead_holder_never_blocks_and_its_children_do_not_inherit_the_lock() -> None:
    """The holder's child program is given every inheritable fd (close_fds=False); the lock's is not one."""
    name = _name()
    holder = subprocess.Popen([sys.executable, "-c", HOLD, name], stdout=subprocess.PIPE, text=True)
    assert holder.stdout is not None
    word, child = holder.stdout.readline().split()
    holder.stdout.close()
    try:
        assert word == "held"
        with pytest.raises(UsageError, match=f"pid {holder.pid}"):
            locks.claim_control(name)
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(10)
        assert locks.segment_lock_path(name, locks.CONTROL).exists()  # it could not remove its file
        locks.release_all(locks.claim_control(_name()))  # any claim removes the files of dead holders
        assert not locks.segment_lock_path(name, locks.CONTROL).exists()
        locks.release_all(locks.claim_control(name))  # the kernel released it with its holder
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(10)
        os.kill(int(child), signal.SIGKILL)


def test_a_dead_holders_file_being_probed_does_not_refuse_a_claim() -> None:
    """A probe (another claim's prune or holder_of) holds the file for a moment; its record names the dead."""
    name = _name()
    gone = subprocess.Popen(["true"])
    gone.wait()
    path = locks.segment_lock_path(name, locks.CONTROL)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"pid": gone.pid, "role": locks.CONTROL}))
    fd = locks.open_locked(path)
    assert fd is not None
    probe = threading.Timer(0.1, locks.Lock(path, fd, locks.Holder(pid=os.getpid(), role="probe")).release)
    probe.start()
    try:
        locks.release_all(locks.claim_control(name))  # not "in use by ... pid <the dead one>"
    finally:
        probe.join()


def test_one_control_process_per_rig_however_its_address_is_spelt() -> None:
    assert locks.rig_of("testbed", "localhost:40123") == locks.rig_of("testbed", "127.0.0.1:40123")
    assert locks.rig_of("sim", None) is None and locks.rig_of("sim", "127.0.0.1:1") is None
    rig = locks.rig_of("testbed", "localhost:40123")
    a, b = _name(), _name()
    held = locks.claim_control(a, rig)
    try:
        with pytest.raises(UsageError, match=rf"--testbed-addr: the testbed .* segment '{a}'"):
            locks.claim_control(b, rig)
        assert not locks.segment_lock_path(b, locks.CONTROL).exists()  # a refused claim takes nothing
        with pytest.raises(UsageError, match="--testbed-addr"):
            locks.claim_supervisor(b, {}, rig)
    finally:
        locks.release_all(held)


def test_a_port_in_use_is_refused_naming_who_listens() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert not locks.port_free("127.0.0.1", port)
        with pytest.raises(UsageError, match=rf"SOFTARM_PORT {port}: .* in use by .*pid {os.getpid()}"):
            locks.claim_supervisor(_name(), {"SOFTARM_PORT": ("127.0.0.1", port)})
    assert locks.port_free("127.0.0.1", port)
    # A port another live supervisor has claimed is refused before its server even listens.
    first = locks.claim_supervisor(_name(), {"SOFTARM_PORT": ("127.0.0.1", port)})
    try:
        child = subprocess.run(
            [sys.executable, "-c", f"from app.rt import locks; locks.claim_supervisor('{_name()}', "
             f"{{'SOFTARM_PORT': ('127.0.0.1', {port})}})"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert child.returncode != 0 and f"SOFTARM_PORT {port}" in child.stderr and f"pid {os.getpid()}" in child.stderr
    finally:
        locks.release_all(first)


def test_one_server_per_data_directory_however_it_is_spelt(tmp_path: Path) -> None:
    """A second `softarm serve` on the data directory another serves (another segment, another
    port) is refused in one line naming the first; a lone `softarm api` too, but not the API server
    its own supervisor started; the directory is free again once the first lets go."""
    data = tmp_path / "data"
    data.mkdir()
    (tmp_path / "alias").symlink_to(data)
    a_port, b_port = _free_port(), _free_port()
    first = locks.claim_supervisor(_name(), {"SOFTARM_PORT": ("127.0.0.1", a_port)}, data_dir=str(data))
    try:
        for spelt in (str(data), str(tmp_path / "alias"), f"{data}/../data"):
            with pytest.raises(UsageError) as exc:
                locks.claim_supervisor(_name(), {"SOFTARM_PORT": ("127.0.0.1", b_port)}, data_dir=spelt)
            msg = str(exc.value)
            assert msg.startswith(f"--data-dir {spelt}: served by") and f"kill {os.getpid()}" in msg, msg
            assert f"SOFTARM_PORT {a_port}" in msg and "\n" not in msg
        locks.release_all(locks.claim_supervisor(_name(), {}, data_dir=str(data)))  # no API server: no claim
        claim = f"from app.rt import locks; print(locks.claim_data_dir({str(data)!r}, {b_port}))"
        child = subprocess.run([sys.executable, "-c", claim], capture_output=True, text=True, timeout=60)
        assert child.returncode == 0 and child.stdout.strip() == "None"  # its supervisor's API server
        lone = subprocess.run([sys.executable, "-c", f"import subprocess, sys; sys.exit(subprocess.run("
                               f"[sys.executable, '-c', {claim!r}]).returncode)"],
                              capture_output=True, text=True, timeout=60)  # fmt: skip
        assert lone.returncode != 0 and f"SOFTARM_DATA_DIR {data}: served by" in lone.stderr  # a grandchild
    finally:
        locks.release_all(first)
    locks.release_all(locks.claim_supervisor(_name(), {"SOFTARM_PORT": ("127.0.0.1", b_port)}, data_dir=str(data)))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
