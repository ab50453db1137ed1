"""What the server's routes, its queue and its jobs share (`Services`, held on app.state.services).

A module of its own that imports none of its users: the routers' dependencies (backend.deps), the
service functions (backend.commands, backend.gate, backend.plans), the queue and the calibration
job all import it, and it imports them only for their types.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from app.experiments.audit import AuditLog
from app.settings import Settings
from backend.control import ControlLink
from backend.events import EventBus
from backend.lease import LeaseManager
from backend.replay import Replay
from backend.sweeps import SweepJobs

if TYPE_CHECKING:
    from backend.calibration_job import CalibrationJobs
    from backend.queue import QueueRunner


@dataclass
class Services:
    """The server's shared state: its settings, the control link, the lease, the audit, the events,
    the sweeps, the replay, and the two that act on the rig on their own: the calibration job and the
    queue's runner."""

    settings: Settings
    link: ControlLink
    leases: LeaseManager
    audit: AuditLog
    events: EventBus
    sweeps: SweepJobs
    calibration: CalibrationJobs
    replay: Replay = field(default_factory=Replay)
    queue: QueueRunner | None = None  # set by create_app (the runner needs the rest)
