"""The hardware Protocol every driver implements (simulator, testbed, mock), and its capabilities.

After ros2_control's hardware_interface: a lifecycle (configure → activate → read/write →
deactivate), and read/write that return a status instead of raising inside the loop.
Sensor values travel in a preallocated float64 frame so the loop allocates nothing per tick.

What only some drivers can do (a link timeout, link counters, a load, a clamp...) is a small
optional Protocol each, found once by `capabilities(hw)` when the loop is built: the loop then
holds a typed reference or None per feature, so mypy sees every call and no tick looks a
feature up by name.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel


@enum.unique
class S(enum.IntEnum):
    """Sensor frame layout: one float64 array of N_SENSORS, filled by Hardware.read()."""

    ANGLE = 0  # encoder angle, rad (quantized to the encoder's steps)
    P1 = 1  # muscle 1 pressure, kg/cm² (muscle 1 is at p0 − Δp)
    P2 = 2  # muscle 2 pressure, kg/cm² (muscle 2 is at p0 + Δp)
    F1 = 3  # muscle 1 force, N
    F2 = 4  # muscle 2 force, N
    DEVICE_T = 5  # device timestamp, s
    ANGLE_TRUE = 6  # ground-truth angle, rad (simulator only; NaN on hardware)


N_SENSORS = len(S)

SENSOR_NAMES: dict[S, str] = {
    S.ANGLE: "angle_rad",
    S.P1: "p1_kgcm2",
    S.P2: "p2_kgcm2",
    S.F1: "f1_n",
    S.F2: "f2_n",
    S.DEVICE_T: "device_t_s",
    S.ANGLE_TRUE: "angle_true_rad",
}
"""Each frame entry's name with its unit."""

SensorFrame = npt.NDArray[np.float64]


def new_sensor_frame() -> SensorFrame:
    """A sensor frame filled with NaN: a driver that fails to read leaves it invalid."""
    return np.full(N_SENSORS, np.nan)


class Status(enum.IntEnum):
    """What read/write report to the loop; the loop decides what a failure means."""

    OK = 0
    NO_DATA = 1  # nothing new arrived this period (a missed packet)
    ERROR = 2  # the device reported an error or the link is down


@runtime_checkable
class Hardware(Protocol):
    """A joint's I/O: pressures out, encoder, pressures and forces in.

    Lifecycle: configure() once, activate() before the first tick, then per tick
    read(t, period) and write(t, period, dp), and deactivate() at the end, which must
    leave the joint in the safe state (Δp = 0, both muscles at p0).
    """

    name: str
    simulated: bool

    def configure(self) -> Status:
        """Open the device and check it answers; no motion."""
        ...

    def activate(self) -> Status:
        """Start exchanging data with the device at co-contraction (Δp = 0)."""
        ...

    def read(self, t_s: float, period_s: float, out: SensorFrame) -> Status:
        """Fill `out` with the latest sensor values (layout S)."""
        ...

    def write(self, t_s: float, period_s: float, dp_cmd_kgcm2: float) -> Status:
        """Send the Δp command that holds for the coming period."""
        ...

    def deactivate(self) -> Status:
        """Put the joint in the safe state and release the device."""
        ...


# -- optional capabilities ------------------------------------------------------------------


@enum.unique
class FaultKind(enum.IntEnum):
    """What a driver's last Status.ERROR was, in the terms the loop trips on."""

    NONE = 0  # no error yet
    DEVICE = 1  # the device, the socket or a bad command: a driver error
    LINK_TIMEOUT = 2  # no data, or no acknowledgement, for longer than the link's timeout


@runtime_checkable
class LinkTimeout(Protocol):
    """A link with its own timeout: the supervisor waits at least this long for missing data."""

    @property
    def timeout_s(self) -> float: ...


@runtime_checkable
class ReportsFaults(Protocol):
    """A driver that says why its last read() or write() returned Status.ERROR."""

    @property
    def fault_kind(self) -> FaultKind: ...


@runtime_checkable
class ExplainsFaults(Protocol):
    """A driver that says in words what its last failure was (a configure, activate, read or write
    that failed): what an operator reads, where `fault_kind` is what the loop trips on."""

    @property
    def fault_detail(self) -> str: ...

    def fault_text(self, code: int) -> str:
        """The words for this driver's fault `code` (a compiled link's record of the fault it
        tripped on: later errors of the tripped loop replace its last one)."""
        ...


class LinkCounters(Protocol):
    """The link counters the loop publishes (a snapshot; see the testbed's LinkStats)."""

    @property
    def lost(self) -> int: ...
    @property
    def late(self) -> int: ...
    @property
    def duplicate(self) -> int: ...
    @property
    def no_data_reads(self) -> int: ...


@runtime_checkable
class CountsLink(Protocol):
    """A networked driver's link counters (allocates: called at the statistics rate, not per tick)."""

    def stats(self) -> LinkCounters: ...


@runtime_checkable
class RecordsRoundTrips(Protocol):
    """A driver that times command → acknowledgement round trips."""

    def round_trips_s(self) -> npt.NDArray[np.float64]: ...


@runtime_checkable
class DescribesPlant(Protocol):
    """A driver whose plant has parameters worth recording with a run (the simulator's)."""

    @property
    def params(self) -> BaseModel: ...


@runtime_checkable
class ReportsInertia(Protocol):
    """A driver that knows the joint's current inertia, kg·m² (changes only on a load or params change)."""

    @property
    def inertia_kgm2(self) -> float: ...


@runtime_checkable
class AttachesLoad(Protocol):
    """A point mass can be attached at the load arm (the simulator's load experiments)."""

    def attach_load(self, load_kg: float) -> None: ...


@runtime_checkable
class UpdatesParams(Protocol):
    """Plant parameters change on the fly, validated first (ValueError names the field)."""

    def update_params(self, **changes: Any) -> BaseModel: ...


@runtime_checkable
class Clamps(Protocol):
    """The joint can be held fixed at an angle (the torque experiments), or released (None)."""

    def clamp(self, angle_rad: float | None) -> None: ...


@dataclass
class CompiledPlant:
    """A simulated joint's arrays, for the compiled loop to read and write itself (no interpreter
    per tick): plant state, parameters, the noise block with its cursor, and its generator."""

    x: npt.NDArray[np.float64]
    pp: npt.NDArray[np.float64]
    noise: npt.NDArray[np.float64]
    rng: np.random.Generator


@runtime_checkable
class RunsCompiled(Protocol):
    """The driver's read and write are compiled plant code (the simulator's): the compiled loop
    calls that code itself. `compiled_plant` gives its arrays as they are now (None: its I/O is
    Python after all, e.g. a subclass that overrides read or write); `noise_k` is the block's cursor."""

    noise_k: int

    def compiled_plant(self) -> CompiledPlant | None: ...


@runtime_checkable
class RunsCompiledLink(Protocol):
    """The driver's read and write are a compiled link (the testbed's datagram socket,
    drivers/testbed/link.py): the compiled loop calls it itself. `compiled_link` gives the
    link's state (None: its I/O is Python after all, e.g. a subclass that overrides read or write);
    `link_fault_kinds` reads each of the link's fault codes (as `fault_kind` reads the last)."""

    @property
    def link_fault_kinds(self) -> tuple[FaultKind, ...]: ...

    def compiled_link(self) -> tuple[Any, ...] | None: ...


@dataclass(frozen=True)
class Capabilities:
    """A driver's optional features, each the driver itself typed as that feature, or None."""

    link_timeout: LinkTimeout | None = None
    faults: ReportsFaults | None = None
    explains: ExplainsFaults | None = None
    link_counters: CountsLink | None = None
    round_trips: RecordsRoundTrips | None = None
    plant: DescribesPlant | None = None
    inertia: ReportsInertia | None = None
    load: AttachesLoad | None = None
    params: UpdatesParams | None = None
    clamp: Clamps | None = None
    compiled: RunsCompiled | None = None
    compiled_link: RunsCompiledLink | None = None

    def names(self) -> list[str]:
        """The features present (for logs and the published layout)."""
        return [k for k, v in vars(self).items() if v is not None]


def capabilities(hw: object) -> Capabilities:
    """Which optional Protocols `hw` implements, checked once (isinstance, not per tick)."""
    return Capabilities(
        link_timeout=hw if isinstance(hw, LinkTimeout) else None,
        faults=hw if isinstance(hw, ReportsFaults) else None,
        explains=hw if isinstance(hw, ExplainsFaults) else None,
        link_counters=hw if isinstance(hw, CountsLink) else None,
        round_trips=hw if isinstance(hw, RecordsRoundTrips) else None,
        plant=hw if isinstance(hw, DescribesPlant) else None,
        inertia=hw if isinstance(hw, ReportsInertia) else None,
        load=hw if isinstance(hw, AttachesLoad) else None,
        params=hw if isinstance(hw, UpdatesParams) else None,
        clamp=hw if isinstance(hw, Clamps) else None,
        compiled=hw if isinstance(hw, RunsCompiled) and hw.compiled_plant() is not None else None,
        compiled_link=hw if isinstance(hw, RunsCompiledLink) and hw.compiled_link() is not None else None,
    )
