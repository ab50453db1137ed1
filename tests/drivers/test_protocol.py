"""The hardware Protocol: its implementations, their lifecycle, and the mock's scheduled faults."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from drivers.mock import FaultSchedule, MockHardware
from drivers.protocol import N_SENSORS, SENSOR_NAMES, FaultKind, Hardware, S, Status, capabilities, new_sensor_frame
from drivers.sim.driver import SimHardware
from drivers.sim.params import PlantParams
from tests.drivers.sim_helpers import PERIOD_S, Vec, make_sim, plant_params, quiet_params, run_hw

SENSOR_CHANNELS = (S.ANGLE, S.P1, S.P2, S.F1, S.F2)
T_FAULT_S = 0.125  # faults start 250 ticks in, once the step response is under way (binary-exact)
N_TICKS = 600
DP_STEP = 1.0  # the joint moves throughout the run


def make_mock(faults: FaultSchedule | None = None, params: PlantParams | None = None) -> MockHardware:
    """A MockHardware configured and activated, at rest."""
    mock = MockHardware(faults, params)
    assert mock.configure() == Status.OK
    assert mock.activate() == Status.OK
    return mock


class Run:
    """What the loop saw over a run: per-tick read/write statuses and the frame after each read.

    One frame is reused across ticks, as the real-time loop does, so a read that fails shows
    as the previous tick's values.
    """

    def __init__(self, hw: Hardware, n_ticks: int = N_TICKS, dp_kgcm2: float = DP_STEP) -> None:
        self.t_s = np.arange(n_ticks) * PERIOD_S
        self.reads: list[Status] = []
        self.writes: list[Status] = []
        self.frames = np.empty((n_ticks, N_SENSORS))
        out = new_sensor_frame()
        for k, t in enumerate(self.t_s):
            self.reads.append(Status(hw.read(float(t), PERIOD_S, out)))
            self.frames[k] = out
            self.writes.append(Status(hw.write(float(t), PERIOD_S, dp_kgcm2)))

    def mask(self, start_s: float, stop_s: float = math.inf) -> npt.NDArray[np.bool_]:
        """Ticks with start_s ≤ t < stop_s (the loop's time, as the mock's schedule reads it)."""
        return (self.t_s >= start_s) & (self.t_s < stop_s)


def fault_free(params: PlantParams | None = None) -> Run:
    """The same run on the plain simulator (same seed): what the mock must equal before a fault."""
    return Run(make_sim(params))


# -- the Protocol -------------------------------------------------------------------------


@pytest.mark.parametrize("factory", [SimHardware, MockHardware])
def test_implementations_satisfy_the_protocol(factory: Callable[[], Hardware]) -> None:
    hw = factory()
    assert isinstance(hw, Hardware)
    assert isinstance(hw.name, str) and hw.name
    assert hw.simulated is True


def test_protocol_check_is_not_vacuous() -> None:
    class ReadOnly:
        name = "half"
        simulated = False

        def configure(self) -> Status:
            return Status.OK

        def activate(self) -> Status:
            return Status.OK

        def read(self, t_s: float, period_s: float, out: Vec) -> Status:
            return Status.OK

        def deactivate(self) -> Status:
            return Status.OK

    assert not isinstance(ReadOnly(), Hardware)  # no write()


SIM_CAPABILITIES = ["plant", "inertia", "load", "params", "clamp"]


@pytest.mark.parametrize(
    ("factory", "expected"),
    # The mock's read and write are Python (its faults): the compiled loop must not run the plant for it.
    [(SimHardware, [*SIM_CAPABILITIES, "compiled"]), (MockHardware, ["faults", *SIM_CAPABILITIES])],
)
def test_capabilities_are_found_once_and_typed(factory: Callable[[], SimHardware], expected: list[str]) -> None:
    hw = factory()
    caps = capabilities(hw)
    assert caps.names() == expected
    assert caps.link_timeout is None and caps.link_counters is None and caps.round_trips is None
    assert caps.load is hw and caps.inertia is hw  # the driver itself, typed as the feature
    assert caps.inertia is not None and caps.inertia.inertia_kgm2 == pytest.approx(hw.params.J)
    assert caps.load is not None
    caps.load.attach_load(0.8)
    assert caps.inertia.inertia_kgm2 == pytest.approx(0.036, rel=1e-3)


def test_a_bare_driver_has_no_capabilities() -> None:
    class Bare:
        name = "bare"
        simulated = False

        def configure(self) -> Status:
            return Status.OK

        activate = deactivate = configure

        def read(self, t_s: float, period_s: float, out: Vec) -> Status:
            return Status.NO_DATA

        def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
            return Status.OK

    assert isinstance(Bare(), Hardware)
    assert capabilities(Bare()).names() == []


def test_every_sensor_entry_has_a_name() -> None:
    assert list(SENSOR_NAMES) == list(S) and N_SENSORS == len(S) == len(set(SENSOR_NAMES.values()))


@pytest.mark.parametrize("factory", [SimHardware, MockHardware])
def test_lifecycle(factory: Callable[[], SimHardware]) -> None:
    hw = factory()
    out = new_sensor_frame()
    assert hw.read(0.0, PERIOD_S, out) == Status.ERROR
    assert hw.write(0.0, PERIOD_S, 1.0) == Status.ERROR
    assert np.all(np.isnan(out))  # nothing was read
    assert hw.time_s == 0.0  # nothing was written either: the plant did not move
    assert hw.configure() == Status.OK
    assert hw.read(0.0, PERIOD_S, out) == Status.ERROR  # configured is not yet active
    assert hw.activate() == Status.OK
    assert hw.read(0.0, PERIOD_S, out) == Status.OK
    assert np.all(np.isfinite(out))
    assert hw.write(0.0, PERIOD_S, 1.0) == Status.OK
    assert hw.time_s == pytest.approx(PERIOD_S)
    assert hw.deactivate() == Status.OK
    assert hw.last_dp_kgcm2 == 0.0
    stopped_at = hw.time_s  # deactivate lets the muscles relax to p0 (simulated time passes)
    assert hw.read(PERIOD_S, PERIOD_S, out) == Status.ERROR
    assert hw.write(PERIOD_S, PERIOD_S, 1.0) == Status.ERROR
    assert hw.time_s == stopped_at


def test_deactivate_leaves_the_muscles_at_co_contraction() -> None:
    p = quiet_params()
    sim = make_sim(p)
    run_hw(sim, DP_STEP, round(6.0 * p.T_C / PERIOD_S))
    assert sim.deactivate() == Status.OK
    assert sim.activate() == Status.OK
    out = new_sensor_frame()
    assert sim.read(sim.time_s, PERIOD_S, out) == Status.OK
    assert out[S.P1] == pytest.approx(p.p0, abs=1e-3)
    assert out[S.P2] == pytest.approx(p.p0, abs=1e-3)


# -- MockHardware faults ------------------------------------------------------------------


def test_no_faults_is_the_simulator() -> None:
    run = Run(make_mock())
    ref = fault_free()
    assert set(run.reads) == set(run.writes) == {Status.OK}
    np.testing.assert_array_equal(run.frames, ref.frames)


def test_nan_fault_blanks_every_sensor_from_then_on() -> None:
    mock = make_mock(FaultSchedule(nan_at_s=T_FAULT_S))
    run = Run(mock)
    ref = fault_free()
    before, after = run.mask(0.0, T_FAULT_S), run.mask(T_FAULT_S)
    np.testing.assert_array_equal(run.frames[before], ref.frames[before])
    assert np.all(np.isnan(run.frames[after][:, SENSOR_CHANNELS]))
    # The link itself is fine (the loop's supervisor must notice the NaN), and the joint moves on.
    assert set(run.reads) == set(run.writes) == {Status.OK}
    assert mock.time_s == pytest.approx(N_TICKS * PERIOD_S)


@pytest.mark.parametrize("channel", SENSOR_CHANNELS)
def test_nan_fault_on_one_channel(channel: int) -> None:
    run = Run(make_mock(FaultSchedule(nan_at_s=T_FAULT_S, nan_channel=channel)))
    ref = fault_free()
    after = run.mask(T_FAULT_S)
    assert np.all(np.isnan(run.frames[after, channel]))
    others = [ch for ch in range(N_SENSORS) if ch != channel]
    np.testing.assert_array_equal(run.frames[:, others], ref.frames[:, others])
    np.testing.assert_array_equal(run.frames[~after, channel], ref.frames[~after, channel])


def test_frozen_encoder_holds_while_the_joint_moves() -> None:
    run = Run(make_mock(FaultSchedule(freeze_encoder_at_s=T_FAULT_S)))
    ref = fault_free()
    before, after = run.mask(0.0, T_FAULT_S), run.mask(T_FAULT_S)
    np.testing.assert_array_equal(run.frames[before], ref.frames[before])
    first = int(np.argmax(after))
    held = ref.frames[first, S.ANGLE]  # the value the encoder showed when it froze
    np.testing.assert_array_equal(run.frames[after, S.ANGLE], held)
    true_after = run.frames[after, S.ANGLE_TRUE]
    np.testing.assert_array_equal(true_after, ref.frames[after, S.ANGLE_TRUE])
    res = 2.0 * math.pi / make_sim().params.encoder_steps
    assert np.max(np.abs(true_after - held)) > 20.0 * res  # the joint really moved away
    others = [ch for ch in range(N_SENSORS) if ch != S.ANGLE]
    np.testing.assert_array_equal(run.frames[:, others], ref.frames[:, others])


def test_missing_reads_leave_the_frame_and_recover() -> None:
    for_s = 0.0625  # 125 ticks; binary-exact, so no doubt which tick ends the window
    # Noise-free sensors: a missed read draws no noise, so afterwards a noisy run's noise would
    # be shifted against the fault-free twin's.
    p = plant_params(pressure_noise=0.0, force_noise=0.0)
    mock = make_mock(FaultSchedule(missing_reads_at_s=T_FAULT_S, missing_reads_for_s=for_s), p)
    run = Run(mock)
    ref = fault_free(p)
    missing = run.mask(T_FAULT_S, T_FAULT_S + for_s)
    k_missing = np.nonzero(missing)[0]
    assert k_missing.size == round(for_s / PERIOD_S)
    assert [run.reads[k] for k in k_missing] == [Status.NO_DATA] * k_missing.size
    assert {run.reads[k] for k in np.nonzero(~missing)[0]} == {Status.OK}
    assert set(run.writes) == {Status.OK}  # commands still get through
    assert mock.reads_missed == k_missing.size
    # The frame keeps the last good read throughout the gap…
    last_good = ref.frames[k_missing[0] - 1]
    np.testing.assert_array_equal(run.frames[missing], np.broadcast_to(last_good, (k_missing.size, N_SENSORS)))
    # …the joint moved on meanwhile, and before and after the gap the reads are the plant's.
    np.testing.assert_array_equal(run.frames[~missing], ref.frames[~missing])
    assert abs(ref.frames[k_missing[-1] + 1, S.ANGLE_TRUE] - last_good[S.ANGLE_TRUE]) > 0.01


def test_missing_reads_by_default_never_end() -> None:
    run = Run(make_mock(FaultSchedule(missing_reads_at_s=T_FAULT_S)))
    after = run.mask(T_FAULT_S)
    assert {run.reads[k] for k in np.nonzero(after)[0]} == {Status.NO_DATA}


def test_error_fault_fails_read_and_write() -> None:
    run = Run(make_mock(FaultSchedule(error_at_s=T_FAULT_S)))
    ref = fault_free()
    before, after = run.mask(0.0, T_FAULT_S), run.mask(T_FAULT_S)
    assert {run.reads[k] for k in np.nonzero(before)[0]} == {Status.OK}
    assert {run.writes[k] for k in np.nonzero(before)[0]} == {Status.OK}
    assert {run.reads[k] for k in np.nonzero(after)[0]} == {Status.ERROR}
    assert {run.writes[k] for k in np.nonzero(after)[0]} == {Status.ERROR}
    np.testing.assert_array_equal(run.frames[before], ref.frames[before])


@pytest.mark.parametrize("kind", [FaultKind.DEVICE, FaultKind.LINK_TIMEOUT])
def test_error_fault_reports_its_kind(kind: FaultKind) -> None:
    mock = make_mock(FaultSchedule(error_at_s=T_FAULT_S, error_kind=kind))
    assert mock.fault_kind == FaultKind.NONE
    assert mock.read(T_FAULT_S, PERIOD_S, new_sensor_frame()) == Status.ERROR
    assert mock.fault_kind == kind
    sim_error = make_mock()
    assert sim_error.write(0.0, PERIOD_S, math.nan) == Status.ERROR  # the simulator's own error
    assert sim_error.fault_kind == FaultKind.DEVICE
