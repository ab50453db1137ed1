"""The 3D view of the testbed (viser), in its own process, reading the control process's segment.

Public surface: run it with `python -m backend.viewer` (main) or run_viewer(); the pure
geometry (sample and state → poses and colours) is re-exported for tests and reuse.
Importing the package imports nothing else (not viser, not numpy: the CLI takes the viewer's
options from `_args` while it parses): every name loads on first use.
"""

from ._args import add_viewer_arguments
from ._estop import EstopResult, send_estop
from ._geometry import (
    MusclePose,
    Readout,
    ScenePose,
    TestbedGeometry,
    contraction,
    muscle_diameter_m,
    muscle_lengths_m,
    pressure_color,
    readout,
    scene_pose,
    trip_tint,
    yaw_of,
    yaw_wxyz,
)
from ._main import PortBusyError, build_parser, main, run_args, run_viewer
from ._source import SegmentSource, Snapshot

__all__ = [
    "EstopResult",
    "MusclePose",
    "PortBusyError",
    "Readout",
    "ScenePose",
    "SegmentSource",
    "Snapshot",
    "TestbedGeometry",
    "add_viewer_arguments",
    "build_parser",
    "contraction",
    "main",
    "muscle_diameter_m",
    "muscle_lengths_m",
    "pressure_color",
    "readout",
    "run_args",
    "run_viewer",
    "scene_pose",
    "send_estop",
    "trip_tint",
    "yaw_of",
    "yaw_wxyz",
]
