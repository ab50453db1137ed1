"""The index vectors and status codes: one IntEnum each, dense where a length is taken from it."""

from __future__ import annotations

import enum

import numpy as np
import pytest

from app.control import layout
from app.experiments import program
from app.rt import core, safety, shm
from drivers import protocol
from drivers.sim import params as plant_params
from drivers.sim import plant as _plant

# Each compiled vector's enum and the length its module allocates from it.
DENSE: list[tuple[type[enum.IntEnum], int]] = [
    (layout.G, layout.N_GAINS),
    (layout.M, layout.N_MODEL),
    (layout.Y, layout.N_MEAS),
    (layout.R, layout.N_REF),
    (layout.C, layout.N_CSTATE),
    (core.PL, core.N_PLAN),
    (safety.U, safety.N_SUP),
    (safety.Q, safety.N_SUPCFG),
    (protocol.S, protocol.N_SENSORS),
    (plant_params.P, plant_params.N_PLANT_PARAMS),
    (_plant.X, _plant.N_STATE),
]


@pytest.mark.parametrize(("vector", "length"), DENSE, ids=[e.__name__ for e, _ in DENSE])
def test_a_vector_is_dense_and_its_length_is_its_enum(vector: type[enum.IntEnum], length: int) -> None:
    """Adding an entry is one line: the next value, and every length follows."""
    assert [int(m) for m in vector] == list(range(len(vector))) and length == len(vector)


ALL = [
    *(e for e, _ in DENSE),
    program.Prog,
    program.ProgKind,
    shm.HeaderWord,
    shm.MailWord,
    shm.AckWord,
    shm.RunWord,
    shm.PlanStatus,
    shm.RunKind,
    shm.RunStatus,
    shm.AckStatus,
    protocol.FaultKind,
]


@pytest.mark.parametrize("codes", ALL, ids=[e.__name__ for e in ALL])
def test_no_index_or_code_has_two_names(codes: type[enum.IntEnum]) -> None:
    assert len(codes.__members__) == len(codes)  # @enum.unique: an alias would be refused at import


def test_the_program_keeps_its_steps_last() -> None:
    scalars = [m for m in program.Prog if m != program.Prog.STEPS]
    assert max(scalars) < program.Prog.STEPS
    assert program.PROGRAM_LEN == program.Prog.STEPS + 2 * program.MAX_STEPS
    assert program.OUT_DP == layout.N_REF and program.N_PROGRAM_OUT == layout.N_REF + 1


def test_gain_names_reach_only_gain_entries() -> None:
    assert set(layout.GAIN_INDEX.values()) <= set(layout.G)
    assert len(set(layout.GAIN_INDEX.values())) == len(layout.GAIN_INDEX)


def test_compiled_code_reads_the_same_entries_as_python() -> None:
    """The enum members are numba constants: a program evaluated compiled reads the entries Python wrote."""
    from app.experiments.plans import SinePlan

    plan = SinePlan(amplitude_rad=0.2, omega_rad_s=3.0, offset_rad=0.05)
    prog = plan.program()
    assert prog[program.Prog.KIND] == program.ProgKind.SINE
    out = np.zeros(program.N_PROGRAM_OUT)
    program.reference_at(prog, 0.5, out)
    assert out[layout.R.ANGLE] == pytest.approx(0.05 + 0.2 * np.sin(1.5))
    assert out[layout.R.VEL] == pytest.approx(0.2 * 3.0 * np.cos(1.5))
    assert out[program.OUT_DP] == 0.0
