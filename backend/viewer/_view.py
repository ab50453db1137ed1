"""The viser wiring: scene nodes and GUI for the testbed, updated from a Snapshot.

All numbers come from _geometry (pure); this module only creates the nodes once and
assigns their props each frame (viser skips props that did not change).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable

import numpy as np
import viser

from backend.viewer._estop import EstopResult
from backend.viewer._geometry import (
    COLOR_CHAIN,
    COLOR_FRAME,
    COLOR_GHOST,
    COLOR_UNKNOWN,
    COLOR_WHEEL,
    GHOST_OPACITY,
    MUSCLE_WXYZ,
    Readout,
    ScenePose,
    TestbedGeometry,
    frame_boxes,
    pressure_legend_html,
    readout,
    scene_caption,
    scene_pose,
    trip_tint,
)
from backend.viewer._source import Snapshot

log = logging.getLogger(__name__)

ROOT = "/testbed"
RIG_ROOT = "/rig"  # a rig's other joints, each under its name
JOINT_SPACING_M = 0.40  # a rig's joints side by side along y, clear of each other
# The default view: the whole rig from the front right and above, the joint at the centre.
CAMERA_POSITION = (0.20, -0.46, 0.36)
CAMERA_LOOK_AT = (-0.04, 0.0, 0.17)


class JointScene:
    """One joint's nodes (its frame, wheel, muscles, chains, bar, ghost, load, labels) under its own
    root frame, placed at `offset_m`: the view draws a rig as one of these per joint, side by side."""

    def __init__(self, server: viser.ViserServer, root: str, name: str, offset_m: tuple[float, float, float],
                 g: TestbedGeometry) -> None:  # fmt: skip
        self.server = server
        self.root = root
        self.name = name  # drawn over the joint (none for the one-joint testbed)
        self.offset_m = offset_m
        self._tripped: bool | None = None
        self.build(g)

    def build(self, g: TestbedGeometry) -> None:
        """(Re)create every node for geometry g; same names replace the old nodes."""
        scene = self.server.scene
        self.geometry = g
        root = self.root  # every node under this joint's frame
        scene.add_frame(root, show_axes=False, position=self.offset_m)
        self.frame_nodes = [
            scene.add_box(f"{root}/frame/{b.name}", color=b.color, dimensions=b.size_m, position=b.center_m)
            for b in frame_boxes(g)
        ]
        self.wheel = scene.add_cylinder(
            f"{root}/wheel", radius=g.r_m, height=g.wheel_thickness_m, color=COLOR_WHEEL,
            position=(0.0, 0.0, g.axis_height_m),
        )  # fmt: skip
        shaft_z0 = g.axis_height_m + g.wheel_thickness_m / 2.0
        self.shaft = scene.add_cylinder(
            f"{root}/shaft", radius=0.006, height=g.bar_z_m - shaft_z0, color=COLOR_WHEEL,
            position=(0.0, 0.0, (shaft_z0 + g.bar_z_m) / 2.0),
        )  # fmt: skip
        self.muscles = [
            scene.add_cylinder(f"{root}/muscle{i}", radius=0.02, height=g.l0_m, color=(128, 128, 128), wxyz=MUSCLE_WXYZ)
            for i in (1, 2)
        ]
        self.chains = scene.add_line_segments(
            f"{root}/chains", points=np.zeros((2, 2, 3)), colors=COLOR_CHAIN, thickness=0.005
        )
        self.joint = scene.add_frame(f"{root}/joint", show_axes=False, position=(0.0, 0.0, g.bar_z_m))
        self.bar = scene.add_box(
            f"{root}/joint/bar", color=COLOR_FRAME,
            dimensions=(g.bar_length_m, g.bar_width_m, g.bar_thickness_m), position=(g.bar_length_m / 2.0, 0.0, 0.0),
        )  # fmt: skip
        self.hub = scene.add_cylinder(
            f"{root}/joint/hub", radius=g.bar_width_m * 0.8, height=g.bar_thickness_m * 1.2, color=COLOR_WHEEL
        )
        self.load = scene.add_box(f"{root}/joint/load", color=(60, 60, 66), dimensions=(1.0, 1.0, 1.0), visible=False)
        self.ghost = scene.add_frame(f"{root}/ghost", show_axes=False, position=(0.0, 0.0, g.bar_z_m))
        self.ghost_bar = scene.add_box(
            f"{root}/ghost/bar", color=COLOR_GHOST, opacity=GHOST_OPACITY, cast_shadow=False,
            # a slimmer bar just above the real one: at the reference both colours stay visible
            dimensions=(g.bar_length_m, g.bar_width_m * 0.6, g.bar_thickness_m * 0.8),
            position=(g.bar_length_m / 2.0, 0.0, g.bar_thickness_m * 1.1),
        )  # fmt: skip
        self.label = scene.add_label(
            f"{root}/status", "", position=(g.anchor_x_m / 2.0, 0.0, g.bar_z_m + 0.12), anchor="bottom-center",
            font_screen_scale=1.4, visible=False,
        )  # fmt: skip
        # The numbers in the scene: the angle, its reference and the Δp command, over the axis.
        self.caption = scene.add_label(
            f"{root}/caption", "", position=(0.0, 0.0, g.bar_z_m + 0.06), anchor="bottom-center", font_screen_scale=1.1,
        )  # fmt: skip
        self.name_label = scene.add_label(
            f"{root}/name", self.name, position=(g.anchor_x_m / 2.0, 0.0, g.bar_z_m + 0.09), anchor="bottom-center",
            font_screen_scale=1.0, visible=bool(self.name),
        )  # fmt: skip
        self._tripped = None

    def apply_pose(self, pose: ScenePose) -> None:
        g = self.geometry
        self.joint.wxyz = pose.joint_wxyz
        self.ghost.wxyz = pose.ghost_wxyz
        for node, m in zip(self.muscles, pose.muscles, strict=True):
            node.position = m.center_m
            node.height = m.length_m
            node.radius = m.diameter_m / 2.0
            node.color = m.color
        self.chains.points = np.asarray(pose.chains_m, dtype=np.float32)
        self.load.visible = pose.load_visible
        if pose.load_visible:
            self.load.position = pose.load_center_m
            self.load.dimensions = (pose.load_size_m,) * 3
            self.load.color = pose.load_color
        if pose.tripped != self._tripped:  # the structure's colours change only with the trip
            self._tripped = pose.tripped
            for box_node, box in zip(self.frame_nodes, frame_boxes(g), strict=True):
                box_node.color = trip_tint(box.color, pose.tripped)
            self.wheel.color = pose.wheel_color
            self.shaft.color = pose.wheel_color
            self.hub.color = pose.wheel_color
            self.bar.color = pose.bar_color
            self.chains.colors = np.broadcast_to(np.array(pose.chain_color, dtype=np.uint8), (2, 2, 3)).copy()

    def set_unknown(self) -> None:
        """No pressure reading: the muscles grey, not their last colour."""
        for node in self.muscles:
            node.color = COLOR_UNKNOWN

    def remove(self) -> None:
        self.server.scene.remove_by_name(self.root)


class TestbedView:
    """The 3D testbed and a read-only panel (controller, angles, trip) with an E-STOP button."""

    __test__ = False

    def __init__(self, server: viser.ViserServer, on_estop: Callable[[], EstopResult]) -> None:
        self.server = server
        self._on_estop = on_estop
        self._tripped: bool | None = None
        server.scene.set_up_direction("+z")
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        # Lights for shading (the faces of a box differ), a floor for depth; no environment map
        # (its images come from the network, which a lab's rig may not have).
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        server.scene.add_light_ambient("/light/ambient", intensity=0.6)
        server.scene.add_light_directional("/light/key", intensity=1.6, position=(0.5, -0.8, 1.0))
        self._build_gui()
        self.extra: list[JointScene] = []  # a rig's joints after the first
        self._build_scene(TestbedGeometry.from_params())

    # -- building ------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        # The panel embeds this view in a small frame: keep viser's own controls out of the
        # way (one click opens them: mode, angles, E-STOP).
        gui.configure_theme(control_width="small", show_logo=False, show_share_button=False)
        gui.main_panel.minimize()
        self.banner = gui.add_markdown("**Waiting for the control process…**")
        self.estop_button = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP,
                                           hint="Trip the loop: Δp ramps to the safe state.")  # fmt: skip
        self.estop_button.on_click(self._estop_clicked)
        self.reset_camera = gui.add_button("Reset view", icon=viser.Icon.FOCUS_CENTERED,
                                           hint="Back to the default camera.")  # fmt: skip
        self.reset_camera.on_click(self._reset_camera)
        self.legend = gui.add_html(pressure_legend_html())
        with gui.add_folder("Joint (read-only)"):
            self.t_controller = gui.add_text("Controller", "", disabled=True)
            self.t_law = gui.add_text("Law", "", disabled=True)
            self.t_angle = gui.add_text("Angle (°)", "", disabled=True)
            self.t_reference = gui.add_text("Reference (°)", "", disabled=True)
            self.t_trip = gui.add_text("Trip", "", disabled=True)
            self.t_pressures = gui.add_text("p1 / p2 (kg/cm²)", "", disabled=True)
            self.t_load = gui.add_text("Load (kg)", "", disabled=True)
            self.t_rate = gui.add_text("View rate (Hz)", "", disabled=True)

    def _build_scene(self, g: TestbedGeometry) -> None:
        """The first joint's scene (the one-joint testbed's, at the centre) and the floor."""
        self.main = JointScene(self.server, ROOT, "", (0.0, 0.0, 0.0), g)
        self.geometry = g
        self._drawn_joints: tuple[tuple[str, TestbedGeometry], ...] = ()
        self.server.scene.add_grid(
            "/floor", width=0.8, height=0.4, plane="xy", cell_size=0.05, section_size=0.25,
            cell_color=(175, 180, 190), section_color=(115, 120, 130), position=(-0.05, 0.0, 0.0),
        )  # fmt: skip

    # -- updating ------------------------------------------------------------------------

    def update(self, snap: Snapshot, rate_hz: float | None = None) -> None:
        """Apply one frame: the pose when live, else the 'down' state (the last pose stays)."""
        if snap.geometry != self.geometry:  # a new control process's plant, or a replayed run's
            self._build_scene(snap.geometry)
        self._sync_joints(snap)
        with self.server.atomic():
            if snap.status in ("live", "replay") and snap.sample is not None and snap.state is not None:
                pose = scene_pose(snap.sample, snap.state, self.geometry)
                self.main.apply_pose(pose)
                for scene, other in zip(self.extra, snap.others, strict=True):
                    if other.sample is not None and other.state is not None:
                        scene.apply_pose(scene_pose(other.sample, other.state, scene.geometry))
                r = readout(snap.sample, snap.state, snap.info)
                caption = scene_caption(snap.sample)
                if snap.recorded is not None:  # a replay never passes for the live joint
                    r = dataclasses.replace(r, controller=snap.recorded[1], law="(recorded)")
                    caption = f"REPLAY t {snap.sample.get('t_s', math.nan):.2f} s · {caption}"
                self._apply_readout(r)
                if self.main.caption.text != caption:
                    self.main.caption.text = caption
                self._set_banner(pose, snap)
            else:
                self._set_down(snap.message)
            if rate_hz is not None:
                self._set_text(self.t_rate, f"{rate_hz:.1f}")

    def _sync_joints(self, snap: Snapshot) -> None:
        """A rig's other joints drawn beside the first, each from its own description (rebuilt when
        the rig changes: another control process, a replayed run of another rig)."""
        wanted = tuple((o.name, o.geometry) for o in snap.others)
        if wanted == self._drawn_joints:
            return
        for scene in self.extra:
            scene.remove()
        self.extra = [JointScene(self.server, f"{RIG_ROOT}/{name}", name, (0.0, (k + 1) * JOINT_SPACING_M, 0.0), g)
                      for k, (name, g) in enumerate(wanted)]  # fmt: skip
        self._drawn_joints = wanted
        label = self.main.name_label
        label.text = snap.name if wanted else ""
        label.visible = bool(wanted)

    def _apply_readout(self, r: Readout) -> None:
        self._set_text(self.t_controller, r.controller)
        self._set_text(self.t_law, r.law)
        self._set_text(self.t_angle, r.angle_deg)
        self._set_text(self.t_reference, r.reference_deg)
        self._set_text(self.t_trip, r.trip)
        self._set_text(self.t_pressures, r.pressures)
        self._set_text(self.t_load, r.load)

    def _set_banner(self, pose: ScenePose, snap: Snapshot) -> None:
        if snap.recorded is not None:
            trip = f" · tripped: {self.t_trip.value}" if pose.tripped else ""
            self._set_markdown(f"**REPLAY of run {snap.recorded[0]}** — not the live joint  \n{snap.message}{trip}")
            self._set_label(f"REPLAY {snap.recorded[0]}{trip}")
        elif pose.tripped:
            cause = self.t_trip.value
            self._set_markdown(f"**TRIPPED: {cause}**  \nReset from the operator panel.")
            self._set_label(f"TRIPPED: {cause}")
        else:
            self._set_markdown(f"**Control process {snap.message}**")
            self._set_label(None)

    def _set_down(self, message: str) -> None:
        text = message if message.startswith("control process") else f"control process down: {message}"
        self._set_markdown(f"**{text.upper()}**  \nThe view reattaches when it restarts.")
        self._set_label(text.upper())
        if self.main.caption.text:
            self.main.caption.text = ""
        for t in (self.t_angle, self.t_reference, self.t_pressures):
            self._set_text(t, "—")
        for scene in (self.main, *self.extra):  # no pressure reading: grey, not the last colour
            scene.set_unknown()

    def _set_text(self, handle: viser.GuiTextHandle, value: str) -> None:
        if handle.value != value:
            handle.value = value  # type: ignore[misc]  # viser's setter; mypy misses asymmetric properties

    def _set_markdown(self, content: str) -> None:
        if self.banner.content != content:
            self.banner.content = content

    def _set_label(self, text: str | None) -> None:
        if text is None:
            self.main.label.visible = False
            return
        self.main.label.text = text
        self.main.label.visible = True

    # -- the buttons ---------------------------------------------------------------------

    def _reset_camera(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        """The clicking client's camera back to the default view."""
        if event.client is not None:
            event.client.camera.position = CAMERA_POSITION
            event.client.camera.look_at = CAMERA_LOOK_AT

    def _estop_clicked(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        """Runs on viser's thread pool: send the e-stop, tell whoever clicked how it went."""
        result = self._on_estop()
        if event.client is not None:
            event.client.add_notification(
                "E-STOP" if result.ok else "E-STOP FAILED", result.message, auto_close_seconds=8.0,
                color="red" if result.ok else "orange",
            )  # fmt: skip
