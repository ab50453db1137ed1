"""The backend's domain errors: what a service refuses, and why, in one line or a structured detail.

The services (the gate, a command, a plan's start, the queue, the calibration job) raise these;
only the routers' layer turns them into HTTP answers (backend.main registers `http_answer`), so a
job or the queue that meets one reports its text instead of a status code.
"""

from __future__ import annotations

from typing import Any, ClassVar


class RefusedError(Exception):
    """A request refused; `detail` is its text, or a structured detail (the gate's analysis)."""

    status_code: ClassVar[int] = 409

    def __init__(self, detail: str | dict[str, Any]) -> None:
        super().__init__(detail if isinstance(detail, str) else str(detail.get("message", detail)))
        self.detail = detail

    def text(self) -> str:
        """The refusal as one line (a job or the queue reports it instead of answering it): its
        detail's text, or a structured detail's message."""
        text = str(self)
        return text.splitlines()[0] if text else type(self).__name__


class ConflictError(RefusedError):
    """Not now, as the rig or the service stands (tripped, a plan running, unstable gains): 409."""

    status_code = 409


class InvalidError(RefusedError):
    """A value the request carries is not allowed (named in the detail): 422."""

    status_code = 422


class UnavailableError(RefusedError):
    """The control loop did not answer in time, or is down: 503 (asking again may succeed)."""

    status_code = 503
