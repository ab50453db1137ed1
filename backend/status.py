"""What the panel shows of the server and its control process, as one function each, pushed as events.

`health_of` and `state_of` answer GET /api/health and GET /api/state, and `watch_status`
publishes the same models on `/ws/events` (`health` every second; `state` when what the panel
shows of it changes, checked every STATE_PERIOD_S, and with each health, so a client that lost
an event is right again within a second; `lease` when a lease lapses), so a panel needs no
timers: it takes one snapshot when its events socket opens and then follows events.
"""

from __future__ import annotations

import asyncio
import logging
import math
from importlib import metadata
from typing import Any

import numpy as np

from app.channels import CH
from app.control.laws import LAW_NAMES
from app.control.layout import Law
from app.errors import json_safe
from app.rt import shm
from app.rt.client import ControlClient
from backend.control import ControlLink
from backend.events import EventBus
from backend.lease import LeaseManager
from backend.schemas import EstimatePublic, HealthPublic, JointStatePublic, StatePublic, Trip

log = logging.getLogger(__name__)

STATE_PERIOD_S = 0.25
HEALTH_PERIOD_S = 1.0


def _version() -> str:
    """The installed softarm's version ("unknown" from a source tree that was never installed)."""
    try:
        return metadata.version("softarm")
    except metadata.PackageNotFoundError:
        return "unknown"


def health_of(link: ControlLink) -> HealthPublic:
    """Whether the control process is alive, its heartbeat's age and the loop's timing."""
    client = link.peek()
    if client is None:
        return HealthPublic(status="down", version=_version(), control_alive=False, control_pid=None,
                            heartbeat_age_s=None, driver=None, simulated=None)  # fmt: skip
    alive = client.seg.writer_alive(1.0)
    stats = client.stats()
    timing = {k: v for k, v in stats.items() if k != "seq"}
    return HealthPublic(
        status="ok" if alive else "degraded",
        version=_version(),
        control_alive=alive,
        control_pid=client.seg.writer_pid,
        heartbeat_age_s=round(client.seg.heartbeat_age_s(), 4),
        driver=client.seg.info.get("driver"),
        simulated=client.seg.info.get("simulated"),
        angle_limit_rad=client.seg.info.get("angle_limit_rad"),
        timing=timing,
    )


def _estimate(client: ControlClient, row: np.ndarray, updates: float, joint: int = 0) -> EstimatePublic | None:
    """The adaptive law's estimate from the latest sample (None under another law: NaN there)."""
    ratio = float(row[CH["adapt_A_ratio"]])
    if not math.isfinite(ratio):
        return None
    model, _ = client.model_in_force(joint)
    return EstimatePublic(A_ratio=ratio, A_r2_nm_per_rad=ratio * model.stiffness_nm_per_rad,
                          model_A_r2_nm_per_rad=model.stiffness_nm_per_rad,
                          friction_nm=float(row[CH["adapt_friction_nm"]]),
                          updates=int(updates) if math.isfinite(updates) else 0)  # fmt: skip


def _trip(client: ControlClient) -> Trip | None:
    trip = client.trip()
    return None if trip is None else Trip(cause=trip.cause, t_s=trip.t_s, detail=trip.detail)


def state_of(client: ControlClient, joint: int = 0) -> StatePublic | None:
    """A joint's latest sample and its controller's status (None before the first sample)."""
    st = client.state()
    rig_row = client.seg.latest()
    if rig_row is None:
        return None
    row = client.seg.joint_row(rig_row, joint)
    states = client.joint_states()
    js = states[joint]
    presets = client.presets
    joints = [
        JointStatePublic(name=name, mode=presets[int(s["controller"])], reference_rad=s["reference_rad"],
                         law=LAW_NAMES.get(Law(int(s["law"])), "unknown"), load_kg=s["load_kg"])
        for name, s in zip(client.seg.joints, states, strict=True)
    ]  # fmt: skip
    fault = int(st["fault"])  # a trip on any joint is the rig's
    return StatePublic(
        t_s=float(row[CH["t_s"]]),
        joint=client.seg.joints[joint],
        mode=presets[int(js["controller"])],
        law=LAW_NAMES.get(Law(int(js["law"])), "unknown"),
        angle_rad=float(row[CH["angle_rad"]]),
        velocity_rad_s=float(row[CH["velocity_rad_s"]]),
        reference_rad=float(row[CH["reference_rad"]]),
        dp_cmd_kgcm2=float(row[CH["dp_cmd_kgcm2"]]),
        p1_kgcm2=float(row[CH["p1_kgcm2"]]),
        p2_kgcm2=float(row[CH["p2_kgcm2"]]),
        torque_est_nm=float(row[CH["torque_est_nm"]]),
        torque_meas_nm=float(row[CH["torque_meas_nm"]]),
        torque_ref_nm=float(row[CH["torque_ref_nm"]]),
        inertia_kgm2=float(row[CH["inertia_kgm2"]]),
        load_kg=js["load_kg"],
        trip=_trip(client) if fault else None,
        plan_active=bool(st["plan_active"]),
        estimate=_estimate(client, row, js["adapt_updates"], joint),
        joints=joints,
    )


def shown(state: StatePublic) -> Any:
    """What the panel shows of the state (the rest it draws from telemetry): a change is an event.

    JSON-safe, so a NaN (which equals nothing, itself included) is not a change every time.
    """
    est = state.estimate
    estimate = None if est is None else [round(est.A_ratio, 4), round(est.friction_nm, 4), est.updates]
    trip = state.trip.model_dump() if state.trip else None
    joints = [[j.mode, j.law, round(j.reference_rad, 6), j.load_kg] for j in state.joints]
    return json_safe([state.mode, state.law, round(state.reference_rad, 6), trip, state.plan_active, state.load_kg,
                      estimate, joints])  # fmt: skip


async def watch_status(bus: EventBus, link: ControlLink, leases: LeaseManager) -> None:
    """Publish `state` on a change of what the panel shows, `health` every second and `lease` when
    one lapses (a take, renewal or release is announced by its route)."""
    last_shown: Any = None
    holder: str | None = None
    ticks_per_health = max(1, round(HEALTH_PERIOD_S / STATE_PERIOD_S))
    n = 0
    while True:
        try:
            health_tick = n % ticks_per_health == 0
            n += 1
            if health_tick:
                bus.publish("health", **json_safe(health_of(link).model_dump(mode="json")))
            client = link.peek()
            state = state_of(client) if client is not None and client.seg.writer_alive(1.0) else None
            if state is not None and (health_tick or shown(state) != last_shown):
                last_shown = shown(state)
                bus.publish("state", **json_safe(state.model_dump(mode="json")))
            lease = leases.current()
            now_holder = lease.holder if lease is not None else None
            if holder is not None and now_holder is None:
                bus.publish("lease", holder=None, lapsed=holder)
            holder = now_holder
        except (shm.SegmentError, OSError, ValueError):
            log.debug("status watcher: control process unavailable", exc_info=True)
        except Exception:  # the watcher must outlive a bad read
            log.exception("status watcher")
        await asyncio.sleep(STATE_PERIOD_S)
