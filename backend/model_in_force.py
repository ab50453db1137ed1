"""Putting a controller-side model in force (a calibration profile's): the one path a model takes,
for PUT /api/calibration and a calibration sequence with `apply`."""

from __future__ import annotations

from app.control.gains import PRESETS
from app.control.layout import Law
from app.rt.client import ControlClient
from backend.commands import audited
from backend.context import Services
from backend.gate import stability_gate
from drivers.params import JointParams


async def put_in_force(services: Services, client: ControlClient, who: str, profile_id: str | None,
                       model: JointParams, force: bool) -> None:  # fmt: skip
    """The gate on the controllers (the active one and the model-based cascade), then the loop's MODEL
    command, audited: the one path a model goes in force by (PUT, and a sequence with apply)."""
    request = {"profile_id": profile_id, "force": force}
    active = client.presets[int(client.state()["controller"])]
    judged = (name for name, spec in PRESETS.items() if spec.judged_on_new_model)
    for name in dict.fromkeys((active, *judged)):  # each once, in order
        if PRESETS[name].law != Law.OFF:
            await stability_gate(services, client, who, "calibration", request, name, {}, force, model=model)
    await audited(services, who, "calibration", request, client, lambda: client.model_command(model, profile_id))
    services.events.publish("calibration", calibration=profile_id)
