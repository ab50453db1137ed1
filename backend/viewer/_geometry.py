"""The testbed's drawing as pure functions: a telemetry sample and the loop's state to poses and colours.

No viser here, so every number the 3D view shows is unit-testable. The world frame is in
metres with z up. The joint axis is vertical, at (0, 0, axis_height_m): the paper's joint
model has no gravity term (J φ̈ = τ, eq. 5), so the bar is drawn swinging in a horizontal
plane, and φ > 0 turns it counter-clockwise seen from above.

The two muscles lie side by side along −x behind the chain wheel, anchored to an upright at
x = anchor_x_m; a chain from each muscle's free end wraps round the wheel's far side. A
counter-clockwise turn pays chain out on the +y side and takes it in on the −y side, so
muscle 1 (at −y) lengthens, l₁ = l₀ + rφ, and muscle 2 (at +y) shortens, l₂ = l₀ − rφ, as
in drivers/sim/plant.py; its pull then gives τ = (F₂ − F₁) r about +z (section 3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from drivers.params import JointParams
from drivers.sim.params import PlantParams, fit_bridgestone

RGB = tuple[int, int, int]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (w, x, y, z), viser's order

# Pressure colour scale: blue at 0, red at P_COLOR_MAX_KGCM2 (the simulator's per-muscle ceiling).
P_COLOR_MAX_KGCM2 = 6.0
COLOR_P_LOW: RGB = (30, 80, 255)
COLOR_P_HIGH: RGB = (255, 30, 30)
COLOR_UNKNOWN: RGB = (128, 128, 128)  # a pressure that is NaN (no sample)

# Mid-tones that read on viser's light and dark backgrounds alike (the bar, the thing that moves,
# in a saturated orange no pressure colour takes; the frame a slate that is neither).
COLOR_FRAME: RGB = (96, 108, 128)
COLOR_WHEEL: RGB = (52, 56, 66)
COLOR_BAR: RGB = (240, 140, 20)
COLOR_GHOST: RGB = (40, 200, 90)
COLOR_LOAD: RGB = (60, 60, 66)
COLOR_CHAIN: RGB = (25, 25, 25)
COLOR_TRIP: RGB = (230, 25, 25)
TRIP_TINT = 0.6  # share of COLOR_TRIP mixed into the structure's colours while a trip is latched
GHOST_OPACITY = 0.45

STEEL_DENSITY_KG_M3 = 7850.0  # the load is drawn as a steel cube of its mass

# Rotation taking a cylinder's axis (viser: local z) onto +x: +90° about y.
MUSCLE_WXYZ: Quat = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)


@dataclass(frozen=True)
class TestbedGeometry:
    """The joint's dimensions (from the parameters) plus drawing-only sizes (the paper gives none).

    Attributes:
        r_m: chain wheel radius.
        l_max_m: muscle length at zero contraction.
        pretension: contraction at rest (l₀ = (1 − pretension) l_max).
        max_contraction: the muscle's contraction limit.
        angle_limit_rad: joint limit, where one muscle reaches zero and the other its limit.
        load_arm_m: distance of an attached load from the axis (PlantParams.load_arm_m).
        d0_m: muscle diameter at zero contraction (eq. 1's D0, fitted by fit_bridgestone).
        braid_angle_rad: braid angle at zero contraction (the same fit).
    """

    __test__ = False  # not a pytest test class, despite the name

    r_m: float = 0.019
    l_max_m: float = 0.210
    pretension: float = 0.15
    max_contraction: float = 0.30
    angle_limit_rad: float = 0.15 * 0.210 / 0.019
    load_arm_m: float = math.sqrt((0.036 - 0.0085) / 0.8)
    d0_m: float = 0.036
    braid_angle_rad: float = math.radians(38.4)
    # Drawing only.
    axis_height_m: float = 0.20
    bar_length_m: float = 0.30
    bar_width_m: float = 0.025
    bar_thickness_m: float = 0.010
    bar_dz_m: float = 0.035  # bar above the wheel, clear of the muscles when it swings over them
    wheel_thickness_m: float = 0.012
    muscle_spacing_m: float = 0.064  # between the muscles' axes (wider than 2r: the muscles are fat)
    chain_rest_m: float = 0.060  # straight chain between a muscle's end and the wheel at φ = 0
    plate_thickness_m: float = 0.012

    @classmethod
    def from_params(cls, p: JointParams | None = None) -> TestbedGeometry:
        """Geometry of a joint; a plain JointParams takes the simulator's default load arm."""
        p = p if p is not None else PlantParams()
        load_arm = p.load_arm_m if isinstance(p, PlantParams) else PlantParams().load_arm_m
        fit = fit_bridgestone(p)
        return cls(
            r_m=p.r,
            l_max_m=p.l_max,
            pretension=p.pretension,
            max_contraction=p.max_contraction,
            angle_limit_rad=p.angle_limit_rad,
            load_arm_m=load_arm,
            d0_m=fit.D0_m,
            braid_angle_rad=math.radians(fit.braid_angle_deg),
        )

    @classmethod
    def from_plant_doc(cls, params: Mapping[str, object]) -> TestbedGeometry:
        """Geometry from the segment's plant document ("params"); unknown keys are ignored."""
        known = {k: v for k, v in params.items() if k in PlantParams.model_fields}
        try:
            return cls.from_params(PlantParams.model_validate(known))
        except ValueError:
            return cls.from_params()

    @property
    def l0_m(self) -> float:
        """Muscle length at rest (pre-tension), both muscles."""
        return (1.0 - self.pretension) * self.l_max_m

    @property
    def anchor_x_m(self) -> float:
        """x of the muscles' fixed ends (the anchor upright's face)."""
        return -(self.l0_m + self.chain_rest_m)

    @property
    def bar_z_m(self) -> float:
        """Height of the bar's mid-plane."""
        return self.axis_height_m + self.bar_dz_m


@dataclass(frozen=True)
class Box:
    """A static box of the frame: centre, size (x, y, z), colour."""

    name: str
    center_m: Vec3
    size_m: Vec3
    color: RGB


@dataclass(frozen=True)
class MusclePose:
    """One muscle as a cylinder along x: centre, length, diameter, colour from its pressure."""

    center_m: Vec3
    length_m: float
    diameter_m: float
    contraction: float
    pressure_kgcm2: float
    color: RGB
    wxyz: Quat = MUSCLE_WXYZ


@dataclass(frozen=True)
class ScenePose:
    """Everything that moves or changes colour, for one frame of the view."""

    angle_rad: float
    reference_rad: float
    joint_wxyz: Quat  # the bar (and load) frame at the axis, rotated by φ about +z
    ghost_wxyz: Quat  # the translucent bar at the reference
    muscles: tuple[MusclePose, MusclePose]
    chains_m: tuple[tuple[Vec3, Vec3], tuple[Vec3, Vec3]]  # straight chain: muscle end → wheel
    load_visible: bool
    load_kg: float
    load_center_m: Vec3  # in the bar's frame (x along the bar)
    load_size_m: float
    tripped: bool
    frame_color: RGB
    wheel_color: RGB
    bar_color: RGB
    load_color: RGB
    chain_color: RGB
    ghost_color: RGB


def _lerp_rgb(a: RGB, b: RGB, s: float) -> RGB:
    return (
        round(a[0] + (b[0] - a[0]) * s),
        round(a[1] + (b[1] - a[1]) * s),
        round(a[2] + (b[2] - a[2]) * s),
    )


def pressure_color(p_kgcm2: float, p_max_kgcm2: float = P_COLOR_MAX_KGCM2) -> RGB:
    """Blue at 0 to red at p_max (linear in RGB, so red grows and blue falls with pressure)."""
    if not math.isfinite(p_kgcm2):
        return COLOR_UNKNOWN
    s = min(max(p_kgcm2 / p_max_kgcm2, 0.0), 1.0)
    return _lerp_rgb(COLOR_P_LOW, COLOR_P_HIGH, s)


def pressure_legend_html(p_max_kgcm2: float = P_COLOR_MAX_KGCM2, steps: int = 4) -> str:
    """The muscles' colour scale as HTML: a swatch per pressure, kg/cm² (the view's legend)."""
    cells = []
    for k in range(steps + 1):
        p = p_max_kgcm2 * k / steps
        r, g, b = pressure_color(p, p_max_kgcm2)
        cells.append(f'<span style="color:rgb({r},{g},{b});font-size:1.3em">■</span>&nbsp;{p:.1f}')
    return '<div style="font-size:0.85em"><b>Muscle pressure (kg/cm²)</b><br>' + " ".join(cells) + "</div>"


def scene_caption(sample: Mapping[str, float]) -> str:
    """The in-scene label: the angle and the reference in degrees, the Δp command in kg/cm²."""
    angle = math.degrees(sample.get("angle_rad", math.nan))
    reference = math.degrees(sample.get("reference_rad", math.nan))
    dp = sample.get("dp_cmd_kgcm2", math.nan)
    return f"φ {angle:+.1f}° (ref {reference:+.1f}°) · Δp {dp:+.2f} kg/cm²"


def trip_tint(color: RGB, tripped: bool = True) -> RGB:
    """The colour mixed towards red while a trip is latched."""
    return _lerp_rgb(color, COLOR_TRIP, TRIP_TINT) if tripped else color


def yaw_wxyz(angle_rad: float) -> Quat:
    """Quaternion (w, x, y, z) of a turn by angle_rad about +z (the joint axis)."""
    return (math.cos(angle_rad / 2.0), 0.0, 0.0, math.sin(angle_rad / 2.0))


def yaw_of(wxyz: Quat) -> float:
    """The angle about +z of a pure yaw quaternion (inverse of yaw_wxyz)."""
    return 2.0 * math.atan2(wxyz[3], wxyz[0])


def muscle_lengths_m(angle_rad: float, g: TestbedGeometry) -> tuple[float, float]:
    """(l₁, l₂) = l₀ ± rφ, with φ held within the joint limit (the plant's hard stop)."""
    phi = min(max(angle_rad, -g.angle_limit_rad), g.angle_limit_rad) if math.isfinite(angle_rad) else 0.0
    return g.l0_m + g.r_m * phi, g.l0_m - g.r_m * phi


def contraction(length_m: float, g: TestbedGeometry) -> float:
    """ε = (l_max − l) / l_max (eq. 1)."""
    return (g.l_max_m - length_m) / g.l_max_m


def muscle_diameter_m(length_m: float, g: TestbedGeometry) -> float:
    """Diameter of a McKibben muscle of this length: the braid's fibres do not stretch.

    A fibre of length b wound n times gives l = b cos θ and D = b sin θ / (n π) (Chou &
    Hannaford, the relation eq. 1's a and b come from), so with l/l_max = (1 − ε) and the
    fitted D0, θ0 at zero contraction: D = (D0 / sin θ0) √(1 − (1 − ε)² cos² θ0). The
    muscle fattens as it shortens; at its 30 % limit it is about 35 % wider than at l_max.
    """
    one_m_eps = min(max(length_m / g.l_max_m, 0.0), 1.0)
    cos0 = math.cos(g.braid_angle_rad)
    return g.d0_m / math.sin(g.braid_angle_rad) * math.sqrt(1.0 - (one_m_eps * cos0) ** 2)


def load_size_m(load_kg: float) -> float:
    """Side of a steel cube of this mass (how the load is drawn)."""
    return (max(load_kg, 0.0) / STEEL_DENSITY_KG_M3) ** (1.0 / 3.0)


def frame_boxes(g: TestbedGeometry) -> list[Box]:
    """The fixed frame: base plate, the anchor upright the muscles pull from, the axle post."""
    t = g.plate_thickness_m
    x0 = g.anchor_x_m - 0.05
    x1 = g.bar_length_m * 0.35
    wheel_bottom = g.axis_height_m - g.wheel_thickness_m / 2.0
    return [
        Box("plate", ((x0 + x1) / 2.0, 0.0, t / 2.0), (x1 - x0, 0.16, t), COLOR_FRAME),
        Box(
            "upright",
            (g.anchor_x_m - 0.01, 0.0, (t + g.axis_height_m + 0.04) / 2.0),
            (0.02, g.muscle_spacing_m + 0.06, g.axis_height_m + 0.04 - t),
            COLOR_FRAME,
        ),
        Box("post", (0.0, 0.0, (t + wheel_bottom) / 2.0), (0.03, 0.03, wheel_bottom - t), COLOR_FRAME),
    ]


def _muscle_y_m(g: TestbedGeometry) -> tuple[float, float]:
    return -g.muscle_spacing_m / 2.0, g.muscle_spacing_m / 2.0


def muscle_poses(sample: Mapping[str, float], g: TestbedGeometry) -> tuple[MusclePose, MusclePose]:
    """Both muscles from the angle (lengths, diameters) and the pressures p1, p2 (colours)."""
    lengths = muscle_lengths_m(sample.get("angle_rad", 0.0), g)
    pressures = (sample.get("p1_kgcm2", math.nan), sample.get("p2_kgcm2", math.nan))
    out = []
    for length, y, p in zip(lengths, _muscle_y_m(g), pressures, strict=True):
        out.append(
            MusclePose(
                center_m=(g.anchor_x_m + length / 2.0, y, g.axis_height_m),
                length_m=length,
                diameter_m=muscle_diameter_m(length, g),
                contraction=contraction(length, g),
                pressure_kgcm2=p,
                color=pressure_color(p),
            )
        )
    return out[0], out[1]


def scene_pose(sample: Mapping[str, float], state: Mapping[str, float], g: TestbedGeometry) -> ScenePose:
    """One frame of the view from the newest sample (channel → value) and the loop's state.

    The bar follows angle_rad, the ghost bar reference_rad; the load is drawn when the
    state's load_kg > 0; the structure turns red while the state's fault is latched (the
    muscles keep their pressure colours: they are a reading, not decoration).
    """
    angle = float(sample.get("angle_rad", 0.0))
    reference = float(sample.get("reference_rad", state.get("reference_rad", 0.0)))
    angle = angle if math.isfinite(angle) else 0.0
    reference = reference if math.isfinite(reference) else angle
    muscles = muscle_poses(sample, g)
    chains = tuple(
        ((g.anchor_x_m + m.length_m, m.center_m[1], g.axis_height_m), (0.0, side * g.r_m, g.axis_height_m))
        for m, side in zip(muscles, (-1.0, 1.0), strict=True)
    )
    load_kg = float(state.get("load_kg", 0.0))
    load_visible = math.isfinite(load_kg) and load_kg > 0.0
    size = load_size_m(load_kg) if load_visible else 0.0
    tripped = float(state.get("fault", 0.0)) != 0.0
    return ScenePose(
        angle_rad=angle,
        reference_rad=reference,
        joint_wxyz=yaw_wxyz(angle),
        ghost_wxyz=yaw_wxyz(reference),
        muscles=muscles,
        chains_m=(chains[0], chains[1]),
        load_visible=load_visible,
        load_kg=load_kg if load_visible else 0.0,
        load_center_m=(g.load_arm_m, 0.0, (g.bar_thickness_m + size) / 2.0),
        load_size_m=size,
        tripped=tripped,
        frame_color=trip_tint(COLOR_FRAME, tripped),
        wheel_color=trip_tint(COLOR_WHEEL, tripped),
        bar_color=trip_tint(COLOR_BAR, tripped),
        load_color=trip_tint(COLOR_LOAD, tripped),
        chain_color=trip_tint(COLOR_CHAIN, tripped),
        ghost_color=COLOR_GHOST,
    )


@dataclass(frozen=True)
class Readout:
    """The GUI's read-only text for one frame."""

    controller: str
    law: str
    angle_deg: str
    reference_deg: str
    trip: str
    pressures: str
    load: str


def readout(sample: Mapping[str, float], state: Mapping[str, float], info: Mapping[str, object]) -> Readout:
    """Controller (preset and law), angle/reference in degrees and the trip cause, as text.

    `info` is the segment's published layout extras: "presets" (list), "laws" and
    "faults" (code → name; JSON keys are strings).
    """
    presets = info.get("presets", [])
    laws = info.get("laws", {})
    faults = info.get("faults", {})
    idx = int(state.get("controller", -1))
    preset = presets[idx] if isinstance(presets, list) and 0 <= idx < len(presets) else f"#{idx}"
    law_code = int(state.get("law", 0))
    law = laws.get(str(law_code), f"law {law_code}") if isinstance(laws, Mapping) else f"law {law_code}"
    fault = int(state.get("fault", 0))
    if fault:
        name = faults.get(str(fault), f"fault {fault}") if isinstance(faults, Mapping) else f"fault {fault}"
        trip = f"{name} (at t = {state.get('fault_t_s', math.nan):.2f} s)"
    else:
        trip = "none"
    load_kg = float(state.get("load_kg", 0.0))
    return Readout(
        controller=str(preset),
        law=str(law),
        angle_deg=f"{math.degrees(sample.get('angle_rad', math.nan)):+.2f}",
        reference_deg=f"{math.degrees(sample.get('reference_rad', math.nan)):+.2f}",
        trip=trip,
        pressures=f"{sample.get('p1_kgcm2', math.nan):.2f} / {sample.get('p2_kgcm2', math.nan):.2f}",
        load=f"{load_kg:.2f}" if load_kg > 0 else "none",
    )
