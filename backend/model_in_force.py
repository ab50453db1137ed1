"""Putting a controller-side model in force (a calibration profile's): the one path a model takes,
for PUT /api/calibration and a calibration sequence with `apply`."""

from __future__ import annotations

from app.control.gains import PRESETS
from app.control.layout import Law
from app.rt.client import ControlClient
from backend.commands import audited
from backend.context import Services
from backend.control import active_preset
from backend.gate import stability_gate
from drivers.params import JointParams


async def put_in_force(services: Services, client: ControlClient, who: str, profile_id: str | None,
                       model: JointParams, force: bool, joint: int = 0) -> None:  # fmt: skip
    """The gate on a joint's controllers (its active one and the model-based cascade, its gains), then
    the loop's MODEL command to that joint, audited: the one path a model goes in force by (PUT, and a
    sequence with apply)."""
    request: dict[str, object] = {"profile_id": profile_id, "force": force}
    if joint:
        request["joint"] = client.seg.joints[joint]
    active = client.presets[active_preset(client, joint)]
    judged = (name for name, spec in PRESETS.items() if spec.judged_on_new_model)
    for name in dict.fromkeys((active, *judged)):  # each once, in order
        if PRESETS[name].law != Law.OFF:
            await stability_gate(services, client, who, "calibration", request, name, {}, force, model=model,
                                 joint=joint)  # fmt: skip
    await audited(services, who, "calibration", request, client,
                  lambda: client.model_command(model, profile_id)._replace(joint=joint))  # fmt: skip
    services.events.publish("calibration", calibration=profile_id, **({"joint": request["joint"]} if joint else {}))


def rig_model(client: ControlClient, joint: int = 0) -> JointParams:
    """A joint's controller-side model as its rig describes it (the paper's for the testbed of no rig):
    what "no profile" puts back in force."""
    rig = client.seg.info.get("rig")
    if not isinstance(rig, dict):
        return JointParams()
    from app.rigs.model import Rig

    return Rig.model_validate(rig).joints[joint].controller_model()
