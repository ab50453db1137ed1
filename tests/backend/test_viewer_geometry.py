"""The 3D view's geometry: muscle lengths, diameters and colours, bars, load, trip (no viser)."""

from __future__ import annotations

import itertools
import math

import pytest

from backend.viewer._geometry import (
    COLOR_GHOST,
    COLOR_TRIP,
    P_COLOR_MAX_KGCM2,
    TestbedGeometry,
    contraction,
    frame_boxes,
    load_size_m,
    muscle_diameter_m,
    muscle_lengths_m,
    pressure_color,
    pressure_legend_html,
    readout,
    scene_caption,
    scene_pose,
    yaw_of,
    yaw_wxyz,
)
from drivers.params import JointParams
from drivers.sim.params import PlantParams

G = TestbedGeometry.from_params(PlantParams())
LIMIT_RAD = 0.15 * 0.210 / 0.019  # 1.658 rad: muscle 1 at zero contraction, muscle 2 at 30 %


def sample(angle_rad: float = 0.0, reference_rad: float = 0.0, p1: float = 3.0, p2: float = 3.0) -> dict[str, float]:
    return {"angle_rad": angle_rad, "reference_rad": reference_rad, "p1_kgcm2": p1, "p2_kgcm2": p2}


def state(fault: float = 0.0, load_kg: float = 0.0) -> dict[str, float]:
    return {"fault": fault, "load_kg": load_kg, "controller": 0.0, "law": 0.0, "fault_t_s": 1.25}


def test_geometry_comes_from_the_parameters() -> None:
    assert G.r_m == 0.019 and G.l_max_m == 0.210
    assert G.l0_m == pytest.approx(0.85 * 0.210)
    assert G.angle_limit_rad == pytest.approx(LIMIT_RAD) == pytest.approx(1.658, abs=1e-3)
    assert G.load_arm_m == pytest.approx(PlantParams().load_arm_m)
    # A plain JointParams (the controller's model) takes the simulator's load arm.
    assert TestbedGeometry.from_params(JointParams()).load_arm_m == pytest.approx(G.load_arm_m)
    # The segment's plant document may carry keys of other drivers: ignored.
    doc = {**PlantParams(r=0.02).model_dump(), "link_timeout_s": 0.02}
    assert TestbedGeometry.from_plant_doc(doc).r_m == 0.02


def test_muscles_are_at_rest_length_at_zero_angle() -> None:
    l1, l2 = muscle_lengths_m(0.0, G)
    assert l1 == pytest.approx(G.l0_m) and l2 == pytest.approx(G.l0_m)
    m1, m2 = scene_pose(sample(0.0), state(), G).muscles
    assert m1.length_m == pytest.approx(G.l0_m) and m2.length_m == pytest.approx(G.l0_m)
    assert m1.contraction == pytest.approx(0.15) and m2.contraction == pytest.approx(0.15)


def test_muscle_1_lengthens_and_muscle_2_shortens_with_the_angle() -> None:
    l1, l2 = muscle_lengths_m(0.5, G)
    assert l1 == pytest.approx(G.l0_m + G.r_m * 0.5)
    assert l2 == pytest.approx(G.l0_m - G.r_m * 0.5)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_at_the_joint_limit_one_muscle_is_slack_and_the_other_fully_contracted(sign: float) -> None:
    l1, l2 = muscle_lengths_m(sign * LIMIT_RAD, G)
    longer, shorter = (l1, l2) if sign > 0 else (l2, l1)
    assert contraction(longer, G) == pytest.approx(0.0, abs=1e-12)
    assert contraction(shorter, G) == pytest.approx(0.30)
    assert longer == pytest.approx(0.210) and shorter == pytest.approx(0.7 * 0.210)


def test_beyond_the_limit_the_muscles_stay_at_the_hard_stop() -> None:
    assert muscle_lengths_m(5.0, G) == pytest.approx(muscle_lengths_m(LIMIT_RAD, G))
    assert muscle_lengths_m(math.nan, G) == pytest.approx((G.l0_m, G.l0_m))


def test_a_muscle_fattens_as_it_contracts() -> None:
    lengths = [0.210 * (1.0 - eps) for eps in (0.0, 0.1, 0.15, 0.2, 0.3)]
    diameters = [muscle_diameter_m(length, G) for length in lengths]
    assert all(a < b for a, b in itertools.pairwise(diameters))
    assert diameters[0] == pytest.approx(G.d0_m)  # eq. 1's D0 is the diameter at zero contraction
    assert 1.2 < diameters[-1] / diameters[0] < 1.5
    m1, m2 = scene_pose(sample(1.0), state(), G).muscles
    assert m2.diameter_m > m1.diameter_m  # the shorter one is the fatter one


def test_pressure_colour_goes_from_blue_to_red_monotonically() -> None:
    pressures = [0.0, 0.5, 1.0, 2.0, 3.0, 4.5, 6.0]
    colors = [pressure_color(p) for p in pressures]
    reds, blues = [c[0] for c in colors], [c[2] for c in colors]
    assert all(a < b for a, b in itertools.pairwise(reds))
    assert all(a > b for a, b in itertools.pairwise(blues))
    r0, _, b0 = colors[0]
    r6, _, b6 = colors[-1]
    assert b0 > 200 > r0 and r6 > 200 > b6  # blue at 0, red at 6 kg/cm²
    assert pressure_color(-1.0) == colors[0] and pressure_color(9.0) == colors[-1]  # clamped
    assert pressure_color(math.nan) not in colors
    m1, m2 = scene_pose(sample(p1=1.0, p2=5.0), state(), G).muscles
    assert m1.color == pressure_color(1.0) and m2.color == pressure_color(5.0)


@pytest.mark.parametrize("reference_rad", [-1.2, 0.0, 0.15, 0.7])
def test_the_ghost_bar_is_at_the_reference_and_the_bar_at_the_angle(reference_rad: float) -> None:
    pose = scene_pose(sample(angle_rad=0.3, reference_rad=reference_rad), state(), G)
    assert yaw_of(pose.ghost_wxyz) == pytest.approx(reference_rad)
    assert yaw_of(pose.joint_wxyz) == pytest.approx(0.3)
    assert pose.ghost_color == COLOR_GHOST


def test_yaw_quaternions_are_unit_turns_about_z() -> None:
    w, x, y, z = yaw_wxyz(math.pi / 2)
    assert (x, y) == (0.0, 0.0)
    assert w * w + z * z == pytest.approx(1.0)
    assert yaw_of((w, x, y, z)) == pytest.approx(math.pi / 2)


def test_the_load_is_drawn_only_with_a_load_attached() -> None:
    assert not scene_pose(sample(), state(load_kg=0.0), G).load_visible
    pose = scene_pose(sample(), state(load_kg=0.8), G)
    assert pose.load_visible and pose.load_kg == 0.8
    assert pose.load_center_m[0] == pytest.approx(PlantParams().load_arm_m)  # at the load arm, on the bar
    assert pose.load_size_m == pytest.approx(load_size_m(0.8)) and 0.03 < pose.load_size_m < 0.06


def test_a_latched_trip_turns_the_structure_red() -> None:
    ok = scene_pose(sample(), state(fault=0.0), G)
    tripped = scene_pose(sample(), state(fault=3.0), G)
    assert not ok.tripped and tripped.tripped
    for before, after in ((ok.frame_color, tripped.frame_color), (ok.bar_color, tripped.bar_color),
                          (ok.wheel_color, tripped.wheel_color)):  # fmt: skip
        assert after != before
        assert after[0] > after[1] and after[0] > after[2]  # red dominates
        assert after[0] - after[1] > before[0] - before[1]  # redder than before
    # The muscles keep their pressure colours: they are a reading.
    assert [m.color for m in tripped.muscles] == [m.color for m in ok.muscles]
    assert COLOR_TRIP[0] > 200


def test_the_frame_stands_on_the_plate_and_the_muscles_clear_the_wheel() -> None:
    boxes = {b.name: b for b in frame_boxes(G)}
    assert boxes["plate"].center_m[2] == pytest.approx(G.plate_thickness_m / 2)
    for angle in (-LIMIT_RAD, 0.0, LIMIT_RAD):
        for m in scene_pose(sample(angle), state(), G).muscles:
            end_x = G.anchor_x_m + m.length_m
            assert end_x < -G.r_m  # the muscle's free end stays behind the wheel
            assert abs(m.center_m[1]) - m.diameter_m / 2 > 0.0  # the two muscles do not overlap


def test_readout_names_the_controller_law_and_trip_cause() -> None:
    info = {"presets": ["off", "pid-zn", "pi-mbpi"], "laws": {"0": "off", "3": "pi-mbpi"}, "faults": {"3": "estop"}}
    st = {**state(fault=3.0), "controller": 2.0, "law": 3.0}
    r = readout(sample(angle_rad=math.radians(10.0), reference_rad=math.radians(-5.0)), st, info)
    assert (r.controller, r.law) == ("pi-mbpi", "pi-mbpi")
    assert r.angle_deg == "+10.00" and r.reference_deg == "-5.00"
    assert r.trip.startswith("estop")
    assert readout(sample(), state(), info).trip == "none"


def test_the_scene_caption_and_the_legend_carry_their_units() -> None:
    """What the operator reads in the view: angle and reference in degrees, Δp in kg/cm², and the
    muscles' colour scale from 0 to its top in kg/cm² with the colours the muscles take."""
    text = scene_caption(
        {"angle_rad": math.radians(12.34), "reference_rad": math.radians(15.0), "dp_cmd_kgcm2": -0.456}
    )
    assert text == "φ +12.3° (ref +15.0°) · Δp -0.46 kg/cm²"
    assert "nan" in scene_caption({}).lower()  # no sample: said, not invented
    legend = pressure_legend_html()
    assert "kg/cm²" in legend and f"{P_COLOR_MAX_KGCM2:.1f}" in legend and "0.0" in legend
    r, g, b = pressure_color(P_COLOR_MAX_KGCM2)
    assert f"rgb({r},{g},{b})" in legend
