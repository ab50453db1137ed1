"""The testbed emulator: the simulated plant behind the testbed's UDP protocol, in real time.

A device stand-in for developing and testing the real I/O path without the arm: it owns a
SimHardware and runs its own fixed 2 kHz clock (absolute deadlines, sleep then spin). Each
tick it applies the newest command, advances the plant by exactly one period, samples the
sensors and sends one SENSOR datagram to the client, as docs/testbed-protocol.md describes.
Faults (loss, delay, duplication, reordering, a frozen encoder, sudden death) are injected
on the device side, so the driver meets them the way it would on the wire.

Run as `python -m drivers.testbed.emulator --port 0` (the project's CLI: `softarm
emulate-testbed`); it reports `listening on HOST:PORT` on stdout once it is ready.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import gc
import json
import logging
import math
import os
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.native import SCM_TIMESTAMPNS, SO_TIMESTAMPNS
from drivers.protocol import S, new_sensor_frame
from drivers.realtime import DEVICE_PRIORITY, flush_logs, housekeeping_cpus, logs_off_the_clock, setup_realtime
from drivers.sim.driver import SimHardware
from drivers.sim.params import PlantParams
from drivers.testbed.protocol import (
    CM_DP,
    CM_FLAGS,
    CM_MAGIC,
    CM_SEQ,
    CM_SESSION,
    CM_VERSION,
    COMMAND,
    COMMAND_SIZE,
    DEFAULT_PORT,
    DEVICE_CLIENT_TIMEOUT_S,
    DEVICE_CMD_TIMEOUT_S,
    DEVICE_PERIOD_S,
    MAGIC_COMMAND,
    MAGIC_SENSOR,
    SENSOR,
    SENSOR_SIZE,
    VERSION,
    CommandFlag,
    DeviceFlag,
    wait_readable,
)

log = logging.getLogger("drivers.testbed.emulator")  # the same name when run as __main__

DIE_EXIT_CODE = 3
"""The exit status of an emulator that died on schedule (die_at_s)."""

_TIMESPEC = struct.Struct("qq")  # struct timespec on 64-bit Linux
_MAX_LAG_TICKS = 20  # further behind than this (10 ms), the clock is re-based instead of caught up
_SAFE_REQ = int(CommandFlag.SAFE_STATE)
_SAFE = int(DeviceFlag.SAFE_STATE)
_CMD_TIMEOUT = int(DeviceFlag.CMD_TIMEOUT)
_CLIPPED = int(DeviceFlag.DP_CLIPPED)


class EmulatorStartError(Exception):
    """The emulator cannot serve what it was given (a bad option value, an address it cannot bind):
    one line naming the option."""


@dataclass(frozen=True)
class EmulatorFaults:
    """Device-side faults. Times are on the device clock (s since the first command)."""

    drop_rate: float = 0.0  # probability that a SENSOR datagram is not sent (its seq is still used)
    delay_ms: float = 0.0  # every SENSOR datagram leaves this much later (queued, in order)
    duplicate_rate: float = 0.0  # probability that a SENSOR datagram is sent twice
    reorder_rate: float = 0.0  # probability that a SENSOR datagram is held back and sent after the next
    freeze_encoder_at_s: float | None = None  # from then on the encoder count stops changing
    die_at_s: float | None = None  # then the process exits at once (os._exit), as a dead device

    def __post_init__(self) -> None:
        for name in ("drop_rate", "duplicate_rate", "reorder_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: must lie within 0–1 (got {v})")
        if not 0.0 <= self.delay_ms < 10_000.0:
            raise ValueError(f"delay_ms: must lie within 0–10000 ms (got {self.delay_ms})")
        for name in ("freeze_encoder_at_s", "die_at_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: must be a time ≥ 0 s (got {v})")


@dataclass
class EmulatorCounters:
    """What the emulator did, for its log and for tests running it in-process."""

    ticks: int = 0  # plant periods advanced
    overruns: int = 0  # times the clock fell more than _MAX_LAG_TICKS behind and was re-based
    commands: int = 0  # COMMAND datagrams accepted
    stale_commands: int = 0  # COMMANDs not newer than the one applied (duplicates, reordered)
    bad_commands: int = 0  # wrong size, magic, version or session 0
    sessions: int = 0  # client sessions started
    sent: int = 0  # SENSOR datagrams sent (duplicates included)
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    send_errors: int = 0
    cmd_timeouts: int = 0  # times the device fell back to its safe state for lack of commands while commanded
    idle_timeouts: int = 0  # ...after the host had asked for the safe state (a host that stopped, or paused)
    cmd_gaps_5ms: int = 0  # gaps between two commands of a session, by their arrival: ≥ 5 ms
    cmd_gaps_20ms: int = 0  # ≥ 20 ms (the host's default link timeout)
    cmd_gaps_50ms: int = 0  # ≥ 50 ms (the device's command timeout)
    cmd_gap_max_ms: float = 0.0  # the longest (the end of a session is no gap: no command follows it)
    service_late_max_ms: float = 0.0  # the longest from a command's kernel stamp until the device took it
    service_late_5ms: int = 0  # commands taken ≥ 5 ms after their stamp (the device, or a sender stalled mid-send)


class TestbedEmulator:
    """A UDP device at `host:port` (0: any free port) that streams the simulated joint.

    bind() opens the socket (address then known), serve() runs the device clock until
    duration_s has passed or stop() is called. Without a client the clock idles (the plant
    waits); a command starts it, and it idles again DEVICE_CLIENT_TIMEOUT_S after the last one.
    """

    __test__ = False  # not a pytest test class, despite the name

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        faults: EmulatorFaults | None = None,
        seed: int = 0,
        plant: SimHardware | PlantParams | None = None,
        period_s: float = DEVICE_PERIOD_S,
        spin_s: float = 0.0002,
        clock: str = "command",
        cmd_timeout_s: float = DEVICE_CMD_TIMEOUT_S,
    ) -> None:
        if clock not in ("command", "free"):
            raise ValueError(f"clock: 'command' or 'free' (got {clock!r})")
        if not 0.001 <= cmd_timeout_s <= 10.0:  # NaN fails too
            raise ValueError(f"--cmd-timeout-ms: within 1 and 10000 ms (got {cmd_timeout_s * 1e3:g})")
        self.clock = clock
        self.host = host
        self.port = port
        self.faults = faults or EmulatorFaults()
        self.period_s = period_s
        self.counters = EmulatorCounters()
        if isinstance(plant, SimHardware):
            self.plant = plant
        else:
            self.plant = SimHardware(plant, seed=seed)
        self._period_ns = round(period_s * 1e9)
        self._spin_ns = round(spin_s * 1e9)
        self._cmd_timeout_ns = round(cmd_timeout_s * 1e9)
        self._client_timeout_ns = round(DEVICE_CLIENT_TIMEOUT_S * 1e9)
        self._delay_ns = round(self.faults.delay_ms * 1e6)
        self._rng = np.random.default_rng([seed, 1])  # faults: independent of the plant's noise
        self._res_rad = 2.0 * math.pi / self.plant.params.encoder_steps
        self._dp_max = self.plant.params.dp_max
        self._sock: socket.socket | None = None
        self._rx_buf = bytearray(2048)
        self._rx_view = [memoryview(self._rx_buf)]
        self._cmsg_bytes = socket.CMSG_SPACE(16)  # one struct timespec
        self._tx_buf = bytearray(SENSOR_SIZE)
        self._frame = new_sensor_frame()
        self._queue: collections.deque[tuple[int, bytes]] = collections.deque()  # (due ns, datagram)
        self._held: bytes | None = None  # a datagram held back to be sent after the next one
        self._stop = False
        # The client and its newest command.
        self._client: tuple[str, int] | None = None
        self._session = 0
        self._cmd_seq = 0
        self._cmd_dp = 0.0
        self._cmd_flags = _SAFE_REQ
        self._last_cmd_ns = 0
        self._last_arrival_ns = 0  # the newest command's arrival (the kernel's stamp, CLOCK_REALTIME)
        self._in_timeout = False
        self._seq = 0
        self._frozen_counts: int | None = None
        self._device_t_ns = 0
        never = 2**63
        f = self.faults
        self._die_at_ns = never if f.die_at_s is None else round(f.die_at_s * 1e9)
        self._freeze_at_ns = never if f.freeze_encoder_at_s is None else round(f.freeze_encoder_at_s * 1e9)

    # -- lifecycle ---------------------------------------------------------------------------

    def bind(self) -> tuple[str, int]:
        """Open the UDP socket; the bound (host, port), which tells the port when 0 was asked."""
        if self._sock is None:
            warm_up_plant(self.plant.params)
            if not self.plant.active:
                self.plant.configure()
                self.plant.activate()
            family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
            sock = socket.socket(family, socket.SOCK_DGRAM)
            try:
                sock.bind((self.host, self.port))
            except (OSError, OverflowError) as e:  # in use, not this machine's address, a name unknown
                sock.close()
                why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
                raise EmulatorStartError(f"--host, --port: cannot listen on UDP {self.host}:{self.port} ({why})") from e
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)  # each command's arrival, stamped by the kernel
            sock.setblocking(False)
            self._sock = sock
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def stop(self) -> None:
        """Ask serve() to return after the current tick (from another thread or a signal handler)."""
        self._stop = True

    def freeze_encoder_now(self) -> None:
        """The encoder freezes from the next tick on (SIGUSR1: a fault injected when it is wanted,
        where --freeze-encoder-at must guess how long a start-up takes)."""
        self._freeze_at_ns = 0

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def serve(self, duration_s: float | None = None) -> None:
        """Run the device clock: idle until a command, then one plant period per tick at 2 kHz."""
        self.bind()
        sock = self._sock
        assert sock is not None
        start_ns = time.perf_counter_ns()
        end_ns = None if duration_s is None else start_ns + round(duration_s * 1e9)
        next_ns: int | None = None  # None: idle, no client
        try:
            while not self._stop:
                now_ns = time.perf_counter_ns()
                if end_ns is not None and now_ns >= end_ns:
                    break
                if next_ns is None:
                    wait_s = 0.1 if end_ns is None else min(0.1, (end_ns - now_ns) * 1e-9)
                    if wait_readable(sock, wait_s):
                        self._drain_commands(time.perf_counter_ns())
                        if self._client is not None:
                            log.info("client %s:%d: streaming", *self._client[:2])
                            next_ns = time.perf_counter_ns()
                    continue
                if self.clock == "command":
                    next_ns = self._serve_command_tick(sock, next_ns)
                    if now_ns - self._last_cmd_ns > self._client_timeout_ns and not self._queue:
                        log.info("no command for %.1f s: idle", DEVICE_CLIENT_TIMEOUT_S)
                        self._client = None
                        next_ns = None
                    continue
                self._wait_until(next_ns)
                now_ns = time.perf_counter_ns()
                if now_ns - next_ns > _MAX_LAG_TICKS * self._period_ns:
                    self.counters.overruns += 1
                    log.warning("device clock %.1f ms behind: re-based", (now_ns - next_ns) * 1e-6)
                    next_ns = now_ns
                self._tick(now_ns)
                next_ns += self._period_ns
                if now_ns - self._last_cmd_ns > self._client_timeout_ns and not self._queue:
                    log.info("no command for %.1f s: idle", DEVICE_CLIENT_TIMEOUT_S)
                    self._client = None
                    next_ns = None
        finally:
            self.close()
            log.info("emulator stopped: %s", self.counters)

    def _serve_command_tick(self, sock: socket.socket, next_ns: int) -> int:
        """Command-synchronous clock: a command triggers the tick at once (sample on command).

        The device answers each command within one wake-up instead of at its next free
        clock edge (up to a period later), like a DAQ sampled by the controller's writes.
        Without commands the 2 kHz clock goes on one period late, so the safe-state timeout
        and the delayed datagrams still run. Returns the next fallback tick time.
        """
        deadline = next_ns + self._period_ns
        if self._queue:
            deadline = min(deadline, self._queue[0][0])
        timeout_s = max(deadline - time.perf_counter_ns(), 0) * 1e-9
        readable = wait_readable(sock, timeout_s)
        now_ns = time.perf_counter_ns()
        if readable:
            # One plant period per command, in order: commands that queued up while the device
            # was not scheduled are each a tick of the controller's clock, not one tick for all
            # (coalescing them ran the plant slower than the controller's time base).
            ticks = 0
            while self._drain_commands(now_ns, limit=1):
                self._tick(now_ns, drain=False)
                ticks += 1
            if ticks:
                return now_ns + self._period_ns
        if now_ns >= next_ns + self._period_ns:
            self._tick(now_ns)
            return now_ns + self._period_ns
        if self._queue:
            self._flush_due(now_ns)
        return next_ns

    # -- one device tick ---------------------------------------------------------------------

    def _tick(self, now_ns: int, drain: bool = True) -> None:
        """Apply the newest command, advance the plant one period, sample, send (faults applied)."""
        if drain:
            self._drain_commands(now_ns)
        flags = 0
        dp = self._cmd_dp
        if now_ns - self._last_cmd_ns > self._cmd_timeout_ns:
            if not self._in_timeout:
                self._in_timeout = True
                if self._cmd_flags & _SAFE_REQ:  # the host parked it there: nothing changes on the valves
                    self.counters.idle_timeouts += 1
                    log.info(
                        "no command for %.0f ms after a safe-state request: holding it", self._cmd_timeout_ns * 1e-6
                    )
                else:
                    self.counters.cmd_timeouts += 1
                    log.warning("no command for %.0f ms: safe state (Δp = 0)", self._cmd_timeout_ns * 1e-6)
            flags |= _SAFE | _CMD_TIMEOUT
            dp = 0.0
        elif self._cmd_flags & _SAFE_REQ:
            flags |= _SAFE
            dp = 0.0
        elif not math.isfinite(dp):
            flags |= _SAFE | _CLIPPED
            dp = 0.0
        elif abs(dp) > self._dp_max:
            flags |= _CLIPPED
            dp = math.copysign(self._dp_max, dp)
        plant, frame = self.plant, self._frame
        plant.write(plant.time_s, self.period_s, dp)
        plant.read(plant.time_s, self.period_s, frame)
        self.counters.ticks += 1
        # The device clock counts whole periods (exact in ns; the plant's float time drifts by ulps).
        self._device_t_ns += self._period_ns
        device_t_ns = self._device_t_ns
        if device_t_ns >= self._die_at_ns:
            _die(device_t_ns * 1e-9)
        counts = math.floor(frame[S.ANGLE_TRUE] / self._res_rad + 0.5)  # the encoder counts steps
        if device_t_ns >= self._freeze_at_ns:
            if self._frozen_counts is None:
                self._frozen_counts = counts
                log.warning("encoder frozen at %d counts (t = %.3f s)", counts, device_t_ns * 1e-9)
            counts = self._frozen_counts
        if self._client is None:
            return
        self._seq += 1
        SENSOR.pack_into(
            self._tx_buf,
            0,
            MAGIC_SENSOR,
            VERSION,
            flags,
            0,
            self._session,
            self._seq,
            self._cmd_seq,
            device_t_ns,
            counts,
            0,
            frame[S.P1],
            frame[S.P2],
            frame[S.F1],
            frame[S.F2],
            dp,
        )
        self._emit(now_ns)
        if self._queue:
            self._flush_due(now_ns)

    def _drain_commands(self, now_ns: int, limit: int = 10_000) -> int:
        """Take pending COMMANDs (at most `limit` new ones); the newest of the newest session wins.

        Returns how many were taken (stale and malformed ones are counted, not taken).
        """
        sock = self._sock
        assert sock is not None
        buf = self._rx_buf
        c = self.counters
        taken = 0
        for _ in range(10_000):  # bounded: a flood cannot stall the clock forever
            if taken >= limit:
                return taken
            try:
                nbytes, ancdata, _, addr = sock.recvmsg_into(self._rx_view, self._cmsg_bytes)
            except BlockingIOError:
                return taken
            except OSError:  # e.g. an ICMP error for an earlier send, reported once
                c.send_errors += 1
                continue
            if nbytes != COMMAND_SIZE:
                c.bad_commands += 1
                continue
            t = COMMAND.unpack_from(buf)
            session = t[CM_SESSION]
            if t[CM_MAGIC] != MAGIC_COMMAND or t[CM_VERSION] != VERSION or session == 0:
                c.bad_commands += 1
                continue
            arrival_ns = _stamp_ns(ancdata)
            if session != self._session:
                # A new session takes over: a restarted controller starts its seq at 1 again.
                c.sessions += 1
                log.info("session %016x from %s:%d", session, *addr[:2])
                self._session = session
                self._cmd_seq = 0
                self._last_arrival_ns = 0
            elif t[CM_SEQ] <= self._cmd_seq:
                c.stale_commands += 1
                continue
            self._count_gap(arrival_ns)
            c.commands += 1
            taken += 1
            self._client = addr
            self._cmd_seq = t[CM_SEQ]
            self._cmd_dp = t[CM_DP]
            self._cmd_flags = t[CM_FLAGS]
            self._last_cmd_ns = now_ns
            if self._in_timeout:
                self._in_timeout = False
                log.info("commands again: leaving the safe state")
        return taken

    def _count_gap(self, arrival_ns: int) -> None:
        """A command's gap since the session's previous one (by the kernel's stamps: what the host and
        the wire did), and how long after its stamp the device took it (the device's own scheduling,
        or over loopback a sender stalled between stamping and delivering it: the stamp is taken in
        its send path): the two causes of a command timeout, told apart as far as a stamp can."""
        c = self.counters
        if arrival_ns == 0:  # no stamp: cannot tell (the kernel always gives one on Linux)
            return
        if self._last_arrival_ns:
            gap_ms = (arrival_ns - self._last_arrival_ns) * 1e-6
            c.cmd_gap_max_ms = max(c.cmd_gap_max_ms, gap_ms)
            c.cmd_gaps_5ms += gap_ms >= 5.0
            c.cmd_gaps_20ms += gap_ms >= 20.0
            c.cmd_gaps_50ms += gap_ms >= 50.0
            if gap_ms >= 20.0:  # the host's default link timeout: an anomaly a lab wants to see when it happened
                log.warning("%.1f ms between two commands, at device time %.3f s", gap_ms, self._device_t_ns * 1e-9)
        self._last_arrival_ns = arrival_ns
        late_ms = (time.time_ns() - arrival_ns) * 1e-6
        c.service_late_max_ms = max(c.service_late_max_ms, late_ms)
        c.service_late_5ms += late_ms >= 5.0
        if late_ms >= 5.0:  # the device's own scheduling held a command: when, for whoever looks into it
            log.warning("a command waited %.1f ms for the device, at device time %.3f s", late_ms,
                        self._device_t_ns * 1e-9)  # fmt: skip

    def _emit(self, now_ns: int) -> None:
        """Send the packed SENSOR datagram through the injected faults."""
        f, rng, c = self.faults, self._rng, self.counters
        if f.drop_rate > 0.0 and rng.random() < f.drop_rate:
            c.dropped += 1
            return
        copies = 1
        if f.duplicate_rate > 0.0 and rng.random() < f.duplicate_rate:
            copies = 2
            c.duplicated += 1
        if self._delay_ns == 0 and self._held is None and copies == 1 and f.reorder_rate == 0.0:
            self._send(self._tx_buf)  # the fault-free path: no copy
            return
        data = bytes(self._tx_buf)
        if f.reorder_rate > 0.0 and self._held is None and rng.random() < f.reorder_rate:
            self._held = data  # goes out after the next datagram
            c.reordered += 1
            return
        out = [data] * copies
        if self._held is not None:
            out.append(self._held)
            self._held = None
        if self._delay_ns == 0:
            for d in out:
                self._send(d)
            return
        due_ns = now_ns + self._delay_ns
        self._queue.extend((due_ns, d) for d in out)

    def _flush_due(self, now_ns: int) -> None:
        """Send the delayed datagrams that are due (in order: the delay is the same for all)."""
        queue = self._queue
        while queue and queue[0][0] <= now_ns:
            self._send(queue.popleft()[1])

    def _send(self, data: bytes | bytearray) -> None:
        if self._client is None or self._sock is None:
            return
        try:
            self._sock.sendto(data, self._client)
            self.counters.sent += 1
        except OSError as e:
            self.counters.send_errors += 1
            log.debug("send to %s failed: %s", self._client, e)

    def _wait_until(self, deadline_ns: int) -> None:
        """Sleep until just before the deadline, then spin to it (sleep alone overshoots ~0.1 ms)."""
        while True:
            remaining_ns = deadline_ns - time.perf_counter_ns()
            if remaining_ns <= 0:
                return
            if remaining_ns > self._spin_ns:
                time.sleep((remaining_ns - self._spin_ns) * 1e-9)


def _stamp_ns(ancdata: list[tuple[int, int, bytes]]) -> int:
    """The kernel's receive stamp of a datagram (SCM_TIMESTAMPNS, CLOCK_REALTIME ns), 0 without one."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SCM_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return int(sec * 1_000_000_000 + nsec)
    return 0


def warm_up_plant(params: PlantParams) -> None:
    """Compile (or load) the plant's machine code before the clock starts, on a throwaway plant."""
    sim = SimHardware(params)
    sim.configure()
    sim.activate()
    sim.write(0.0, DEVICE_PERIOD_S, 0.0)
    sim.read(0.0, DEVICE_PERIOD_S, new_sensor_frame())


def _write_atomically(path: Path, text: str) -> None:
    """Write a small file whole: a reader never sees half of it."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _die(device_t_s: float) -> None:
    """Exit the process at once, no cleanup: what a device losing power looks like on the wire."""
    log.error("dying on schedule at t = %.3f s", device_t_s)
    flush_logs()
    os._exit(DIE_EXIT_CODE)


def run_emulator(
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    drop_rate: float = 0.0,
    delay_ms: float = 0.0,
    freeze_encoder_at_s: float | None = None,
    die_at_s: float | None = None,
    seed: int = 0,
    plant: SimHardware | PlantParams | None = None,
    duration_s: float | None = None,
    *,
    duplicate_rate: float = 0.0,
    reorder_rate: float = 0.0,
    ready: Callable[[str, int], None] | None = None,
    clock: str = "command",
    cmd_timeout_s: float = DEVICE_CMD_TIMEOUT_S,
    realtime: bool = False,
    stats_file: Path | None = None,
) -> None:
    """Serve the emulated testbed until duration_s (None: until interrupted).

    `ready(host, port)` is called once the socket is bound (port 0 picks a free one); the
    emulator also logs `listening on HOST:PORT`. die_at_s ends the whole process.
    `realtime`: the device keeps its 2 kHz as a device does, at SCHED_FIFO below the loop, off
    the loop's CPU, memory locked and the collector frozen (a whole process's settings: the CLI's
    emulator, not one in a thread of a test). `stats_file`: the counters as JSON when it stops.
    """
    faults = EmulatorFaults(
        drop_rate=drop_rate,
        delay_ms=delay_ms,
        duplicate_rate=duplicate_rate,
        reorder_rate=reorder_rate,
        freeze_encoder_at_s=freeze_encoder_at_s,
        die_at_s=die_at_s,
    )
    emu = TestbedEmulator(host, port, faults, seed=seed, plant=plant, clock=clock, cmd_timeout_s=cmd_timeout_s)
    on_main = threading.current_thread() is threading.main_thread()
    old_usr1 = signal.signal(signal.SIGUSR1, lambda signum, frame: emu.freeze_encoder_now()) if on_main else None
    logs = contextlib.ExitStack()
    try:
        bound_host, bound_port = emu.bind()  # the plant compiled (or loaded) first
        if realtime:
            logs.enter_context(logs_off_the_clock())  # a log line never holds a command
            setup_realtime(DEVICE_PRIORITY, housekeeping_cpus(), who="emulator")
            gc.collect()
            gc.freeze()  # what start-up made is never scanned again; the device's tick allocates no cycles
            gc.disable()
        log.info("listening on %s:%d (faults: %s)", bound_host, bound_port, faults)
        if ready is not None:
            ready(bound_host, bound_port)
        emu.serve(duration_s)
    finally:
        try:
            emu.close()
            if realtime:
                gc.enable()
            if stats_file is not None:
                _write_atomically(stats_file, json.dumps(dataclasses.asdict(emu.counters)) + "\n")
        finally:
            logs.close()  # the counters' line (logged by serve) written with the rest, whatever failed
            if on_main:
                signal.signal(signal.SIGUSR1, old_usr1)  # an in-process emulator leaves the process as it was


def _number(low: float, high: float, integer: bool = False, unit: str = "") -> Callable[[str], float]:
    """An argparse `type`: a finite number (or an integer) from `low` to `high`, refused in one line
    naming what is allowed (the softarm CLI's rule, for the emulator's own options)."""
    kind = "an integer" if integer else "a number"
    lo, hi = (f"{int(low)}", f"{int(high)}") if integer else (f"{low:g}", f"{high:g}")
    allowed = f"{kind} from {lo} to {hi}" + (f" {unit}" if unit else "")

    def parse(text: str) -> float:
        try:
            value: float = int(text, 10) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{allowed} (got {text!r})") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"{allowed} (got {text!r})")
        return value

    return parse


PORT = _number(0, 65535, integer=True)
RATE = _number(0.0, 1.0)
DELAY_MS = _number(0.0, 9999.0, unit="ms")
DEVICE_TIME_S = _number(0.0, 1e9, unit="s")
DURATION_S = _number(0.001, 1e9, unit="s")
SEED = _number(0, 2**32 - 1, integer=True)
CMD_TIMEOUT_MS = _number(1.0, 10_000.0, unit="ms")


def build_parser(parents: Sequence[argparse.ArgumentParser] = ()) -> argparse.ArgumentParser:
    """The emulator's options (also what `softarm emulate-testbed` offers, with its --plant options
    as a parent parser: the CLI reads those into PlantParams and passes them to `serve`).
    Every number says its range in its help, and a value outside it is one line (exit 2)."""
    p = argparse.ArgumentParser(
        prog="softarm emulate-testbed",
        description="Emulate the testbed: the simulated joint behind the UDP protocol, at 2 kHz in real time.",
        parents=list(parents),
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: %(default)s)")
    p.add_argument("--port", type=PORT, default=DEFAULT_PORT,
                   help="UDP port, 0 to 65535; 0 picks a free one (default: %(default)s)")  # fmt: skip
    p.add_argument("--port-file", type=Path, help="also write the bound port to this file once listening")
    p.add_argument("--drop-rate", type=RATE, default=0.0, help="probability a sensor datagram is lost, 0 to 1")
    p.add_argument("--delay-ms", type=DELAY_MS, default=0.0, help="delay of every sensor datagram, 0 to 9999 ms")
    p.add_argument("--duplicate-rate", type=RATE, default=0.0,
                   help="probability a sensor datagram is sent twice, 0 to 1")  # fmt: skip
    p.add_argument("--reorder-rate", type=RATE, default=0.0,
                   help="probability a sensor datagram is overtaken, 0 to 1")  # fmt: skip
    p.add_argument("--freeze-encoder-at", type=DEVICE_TIME_S, metavar="S",
                   help="device time (≥ 0 s) at which the encoder freezes (SIGUSR1 freezes it at once)")  # fmt: skip
    p.add_argument("--die-at", type=DEVICE_TIME_S, metavar="S",
                   help="device time (≥ 0 s) at which the emulator exits abruptly")  # fmt: skip
    p.add_argument("--seed", type=SEED, default=0,
                   help="seed of the sensor noise and the injected faults, 0 to 4294967295")  # fmt: skip
    p.add_argument("--duration", type=DURATION_S, metavar="S", help="stop after this many seconds (default: never)")
    p.add_argument(
        "--clock",
        default="command",
        choices=["command", "free"],
        help="command: tick on each command (sample on command); free: the device's own 2 kHz clock",
    )
    p.add_argument("--cmd-timeout-ms", type=CMD_TIMEOUT_MS, default=DEVICE_CMD_TIMEOUT_S * 1e3, metavar="MS",
                   help="no command this long: the safe state, 1 to 10000 ms (default: %(default)g, "
                        "the device's)")  # fmt: skip
    p.add_argument("--no-rt", action="store_true",
                   help="do not ask for SCHED_FIFO, the CPUs off the loop's, mlock (a device keeps its 2 kHz: "
                        "without them the machine's other processes delay its answers)")  # fmt: skip
    p.add_argument(
        "--stats-file",
        type=Path,
        metavar="PATH",
        help="on stopping, write the counters here as JSON (commands, the gaps between them, timeouts)",
    )
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: parse, serve, return the exit status (prints `listening on HOST:PORT`)."""
    try:
        return serve(build_parser().parse_args(argv))
    except EmulatorStartError as e:
        sys.stderr.write(f"softarm emulate-testbed: error: {e}\n")
        return 2


def serve(args: argparse.Namespace, plant: PlantParams | None = None) -> int:
    """Serve the parsed options with `plant` (default: the paper's joint); the exit status.
    EmulatorStartError if it cannot start (nothing is listening then)."""
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")

    def ready(host: str, port: int) -> None:
        sys.stdout.write(f"listening on {host}:{port}\n")
        sys.stdout.flush()
        if args.port_file is not None:
            _write_atomically(args.port_file, f"{port}\n")

    def terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # SIGTERM stops as Ctrl-C does: the socket closes, the counters are logged

    if args.port_file is not None and not Path(args.port_file).expanduser().resolve().parent.is_dir():
        raise EmulatorStartError(f"--port-file: no directory {Path(args.port_file).expanduser().resolve().parent}")
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, terminate)
    try:
        run_emulator(
            host=args.host,
            port=args.port,
            drop_rate=args.drop_rate,
            delay_ms=args.delay_ms,
            freeze_encoder_at_s=args.freeze_encoder_at,
            die_at_s=args.die_at,
            seed=args.seed,
            duration_s=args.duration,
            duplicate_rate=args.duplicate_rate,
            reorder_rate=args.reorder_rate,
            ready=ready,
            clock=args.clock,
            plant=plant,
            cmd_timeout_s=args.cmd_timeout_ms * 1e-3,
            realtime=not args.no_rt,
            stats_file=args.stats_file,
        )
    except ValueError as e:  # a fault or timeout the constructors refuse, naming the option
        raise EmulatorStartError(str(e)) from None
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
