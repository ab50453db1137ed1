"""The control lease: exactly one client may command at a time.

A lease is taken with a holder name and kept alive by taking it again before it expires;
taking it from another holder needs `force` (and is audited by the caller).
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass

QUEUE_HOLDER = "queue"
"""The queue runner's name as a lease holder (its own lease is nobody's: it never stands in an
operator's way)."""


@dataclass(frozen=True)
class Lease:
    lease_id: str
    holder: str
    expires_at: float  # time.monotonic()

    @property
    def expires_s(self) -> float:
        return max(0.0, self.expires_at - time.monotonic())


class LeaseHeldError(RuntimeError):
    """Another holder has the lease (and force was not given)."""

    def __init__(self, lease: Lease) -> None:
        super().__init__(f"lease: held by {lease.holder!r} for {lease.expires_s:.0f} s more; force to take it")
        self.lease = lease


class LeaseManager:
    """One lease at a time, in the API server's memory (it does not outlive the server)."""

    def __init__(self, duration_s: float) -> None:
        self.duration_s = duration_s
        self._lease: Lease | None = None
        self._lock = threading.Lock()

    def current(self) -> Lease | None:
        with self._lock:
            if self._lease is not None and self._lease.expires_s <= 0.0:
                self._lease = None
            return self._lease

    def acquire(self, holder: str, force: bool = False, lease_id: str | None = None) -> tuple[Lease, Lease | None]:
        """Take or renew the lease; returns (the lease, the one taken over if forced)."""
        with self._lock:
            cur = self._lease if self._lease is not None and self._lease.expires_s > 0.0 else None
            taken: Lease | None = None
            if cur is not None and cur.holder != holder and cur.lease_id != lease_id:
                if not force:
                    raise LeaseHeldError(cur)
                taken = cur
            keep_id = cur.lease_id if cur is not None and taken is None else secrets.token_urlsafe(16)
            self._lease = Lease(keep_id, holder, time.monotonic() + self.duration_s)
            return self._lease, taken

    def check(self, lease_id: str | None) -> Lease | None:
        """The lease if lease_id is the current one, else None."""
        cur = self.current()
        if cur is None or lease_id is None or not secrets.compare_digest(cur.lease_id, lease_id):
            return None
        return cur

    def release(self, lease_id: str) -> bool:
        with self._lock:
            if self._lease is not None and secrets.compare_digest(self._lease.lease_id, lease_id):
                self._lease = None
                return True
            return False
