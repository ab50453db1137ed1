"""A rig description: a named list of joints, each with its muscles, PCU and joint (eq. 1–5),
its sensors, the controller's model of it and where the driver finds it.

A rig is a file (YAML or JSON, app.docfile's strict reading) that a lab copies and edits; every
field is validated by pydantic and a bad one is refused in one line naming it
(`joints.1.plant.J: …`). The paper's testbed is the rig `testbed` (one joint, today's defaults),
and stays the default everywhere.
"""

from __future__ import annotations

from typing import Annotated, Any, Self

from pydantic import BaseModel, ConfigDict, Field, Strict, StringConstraints, ValidationError, model_validator

from app.errors import validation_message
from drivers.params import Count, JointParams, Real
from drivers.sim.params import PlantParams

MAX_JOINTS = 12
"""The most joints a rig may have: the ISAC Soft Arm's two arms of six."""

NAME_RULE = "1–32 lower-case letters, digits, '-' or '_', starting with a letter"
Name = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_-]{0,31}$")]
Flag = Annotated[bool, Strict()]
"""true or false, never "yes" or 1."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Sensors(_Strict):
    """What the joint measures besides the muscle pressures' command (the paper's rig has all three)."""

    encoder: Flag = Field(True, description="An encoder on the joint axis (the angle φ).")
    pressure: Flag = Field(True, description="A pressure sensor on each muscle.")
    force: Flag = Field(True, description="A force sensor on each muscle (the torque PI-PI feeds back).")


class RigJoint(_Strict):
    """One joint: the physical joint as the simulator runs it, the controller's model of it, its
    sensors, an optional tighter angle limit, and its channel in the testbed's datagram."""

    name: Name = Field(description=f"The joint's name ({NAME_RULE}): how plans, plots and the API address it.")
    plant: PlantParams = Field(default_factory=PlantParams,
                               description="The joint, its muscles and PCU as the simulator runs them (eq. 1–5, "
                                           "friction, sensor noise).")  # fmt: skip
    model: dict[str, Real] = Field(default_factory=dict,
                                   description="The controller's model (eq. 3–5): JointParams fields over the "
                                               "plant's (empty: the controller knows the plant).")  # fmt: skip
    calibration: str | None = Field(None, max_length=128,
                                    description="A calibration profile: its model in force at the start.")  # fmt: skip
    sensors: Sensors = Field(default_factory=Sensors)
    angle_limit_rad: Real | None = Field(None, ge=0.1, le=3.2,
                                         description="A limit tighter than the muscles' geometric one, rad, "
                                                     "at least 0.1 (the loop keeps 0.05 rad inside it) "
                                                     "(null: the muscles', ±(l_max/r)·min(pretension, "
                                                     "max_contraction − pretension)).")  # fmt: skip
    noise_stream: Count | None = Field(None, ge=0, le=2**31 - 1,
                                       description="Its sensors' noise in a run with seed s: default_rng(s) for 0, "
                                                   "default_rng([s, k]) for k (null: its index, so a rig's joints "
                                                   "draw independent noise; set it to run a joint alone as in its "
                                                   "rig).")  # fmt: skip
    channel: Count | None = Field(None, ge=0, le=MAX_JOINTS - 1,
                                  description="Its place in the testbed's datagram (null: its index).")  # fmt: skip

    @model_validator(mode="after")
    def _model_and_limit(self) -> Self:
        unknown = sorted(set(self.model) - set(JointParams.model_fields))
        if unknown:
            raise ValueError(f"model: {unknown[0]} is no parameter of the joint's model; allowed: "
                             f"{', '.join(JointParams.model_fields)}")  # fmt: skip
        try:
            self.controller_model()  # the merged model validates (a field out of its range is named)
        except ValidationError as exc:
            raise ValueError(f"model.{validation_message(exc)}") from None
        geometric = self.plant.angle_limit_rad
        if self.angle_limit_rad is not None and self.angle_limit_rad > geometric:
            raise ValueError(f"angle_limit_rad: beyond the muscles' own limit ±{geometric:.4g} rad "
                             f"(got {self.angle_limit_rad:g})")  # fmt: skip
        return self

    def controller_model(self) -> JointParams:
        """The controller's model: the plant's joint parameters with `model`'s over them."""
        base = {k: v for k, v in self.plant.model_dump().items() if k in JointParams.model_fields}
        return JointParams.model_validate({**base, **self.model})

    def limit_rad(self) -> float:
        """The angle the joint may reach either way, rad."""
        return self.angle_limit_rad if self.angle_limit_rad is not None else self.plant.angle_limit_rad


class TestbedLink(_Strict):
    """Where the testbed driver finds the rig's controller board (the UDP link)."""

    host: str = Field("127.0.0.1", min_length=1, max_length=253, description="The board's address.")
    port: Count = Field(47999, ge=1, le=65535, description="The board's UDP port.")


class Rig(_Strict):
    """A rig: its name and joints in order (the first is every command's default joint)."""

    name: Name = Field(description=f"The rig's name ({NAME_RULE}).")
    description: str = Field("", max_length=2000)
    joints: list[RigJoint] = Field(min_length=1, max_length=MAX_JOINTS)
    testbed: TestbedLink = Field(default_factory=TestbedLink)

    @model_validator(mode="after")
    def _unique(self) -> Self:
        names = [j.name for j in self.joints]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f"joints.{i}.name: {name!r} is the name of joint {names.index(name)} too; "
                                 "each joint has its own")  # fmt: skip
        channels = self.channels()
        for i, ch in enumerate(channels):
            if ch in channels[:i]:
                raise ValueError(f"joints.{i}.channel: {ch} is joint {channels.index(ch)}'s channel too")
        streams = self.noise_streams()
        for i, k in enumerate(streams):
            if k in streams[:i]:  # two joints drawing one noise: their sensors' errors would be the same
                raise ValueError(f"joints.{i}.noise_stream: {k} is joint {streams.index(k)}'s noise stream too")
        return self

    def channels(self) -> list[int]:
        """Each joint's channel in the testbed's datagram, in joint order."""
        return [j.channel if j.channel is not None else i for i, j in enumerate(self.joints)]

    def noise_streams(self) -> list[int]:
        """Each joint's noise stream (app.experiments.runner.joint_rng), in joint order."""
        return [j.noise_stream if j.noise_stream is not None else i for i, j in enumerate(self.joints)]

    def joint(self, name: str | None, field: str = "joint") -> RigJoint:
        """The joint `name` (None: the first); ValueError naming `field` and the rig's joints."""
        if name is None:
            return self.joints[0]
        for j in self.joints:
            if j.name == name:
                return j
        raise ValueError(f"{field}: {self.name} has no joint {name!r}; its joints: "
                         f"{', '.join(j.name for j in self.joints)}")  # fmt: skip

    def document(self) -> dict[str, Any]:
        """The rig as the file a lab copies: every field, defaults written out."""
        return self.model_dump(mode="json")


def parse_rig(doc: dict[str, Any], source: str = "rig") -> Rig:
    """A rig from a parsed document; ValueError as one line naming the field (`joints.0.plant.J`)."""
    try:
        return Rig.model_validate(doc)
    except ValidationError as exc:
        raise ValueError(f"{source}: {validation_message(exc)}") from None
