"""`softarm control`: the control process on the simulator, the mock or the testbed.

Its options are checked (`check_options`) apart from building anything, so that `softarm run`
and `softarm serve` refuse a bad --driver, --speed or --testbed-addr in one line before they
start a process, instead of the control child failing later in its log.
"""

from __future__ import annotations

import argparse
import logging
import math
from typing import TYPE_CHECKING

from app.errors import UsageError
from app.names import DRIVERS, PRESET_NAMES

if TYPE_CHECKING:
    from drivers.protocol import Hardware
    from drivers.sim.params import PlantParams

log = logging.getLogger(__name__)

TESTBED_TIMEOUT_MS = (1.0, 1000.0)


def testbed_address(text: str | None) -> tuple[str, int]:
    """--testbed-addr HOST:PORT as (host, port)."""
    if not text:
        raise UsageError("--testbed-addr: required with --driver testbed (HOST:PORT)")
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UsageError(f"--testbed-addr: expected HOST:PORT with a port 1–65535 (got {text!r})")
    return host, int(port)


def check_driver(kind: str, testbed_addr: str | None = None, testbed_timeout_ms: float = 20.0) -> None:
    """UsageError naming the option when --driver, --testbed-addr or --testbed-timeout-ms is bad."""
    if kind not in DRIVERS:
        raise UsageError(f"--driver: unknown {kind!r}; allowed: {', '.join(DRIVERS)}")
    if kind != "testbed" and testbed_addr is not None:  # it would be ignored: say so instead
        raise UsageError(f"--testbed-addr: only the testbed driver takes an address (--driver testbed; got {kind})")
    if kind == "testbed":
        testbed_address(testbed_addr)
        low, high = TESTBED_TIMEOUT_MS
        if not low <= testbed_timeout_ms <= high:  # NaN fails too
            raise UsageError(f"--testbed-timeout-ms: within {low:g}–{high:g} ms (got {testbed_timeout_ms})")


def make_driver(
    kind: str,
    testbed_addr: str | None = None,
    seed: int = 0,
    testbed_timeout_ms: float = 20.0,
    plant: PlantParams | None = None,
    stream: int = 0,
) -> Hardware:
    """The Hardware for --driver, configured from the command line (checked first); `plant` is the
    simulator's (a rig the controller-side model is not told about), `stream` its noise's."""
    check_driver(kind, testbed_addr, testbed_timeout_ms)
    if kind == "sim":
        from drivers.sim.driver import SimHardware

        return SimHardware(plant, seed=seed, stream=stream)
    if kind == "mock":
        from drivers.mock import MockHardware

        return MockHardware(seed=seed)
    from drivers.testbed.driver import TestbedHardware

    # 20 ms by default: a device on a real-time link answers in well under 1 ms, but the
    # emulator shares this machine's two cores with the loop and its round trip has
    # multi-ms tails; within 20 ms the PCU (T_C = 0.17 s) moves the pressures by < 12 %.
    return TestbedHardware(testbed_address(testbed_addr), timeout_s=testbed_timeout_ms / 1000.0)


SPIN_US = (0.0, 450.0)


def parse_speed(text: str) -> float:
    """--speed: a factor > 0, or 'max' (as fast as possible, reported as 0)."""
    if text == "max":
        return 0.0
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"--speed: a number > 0 or 'max' (got {text!r})") from None
    if not (v > 0 and math.isfinite(v)):
        raise UsageError(f"--speed: a number > 0 or 'max' (got {text!r})")
    return v


def check_options(
    driver: str,
    testbed_addr: str | None,
    speed: str,
    testbed_timeout_ms: float = 20.0,
    controller: str = "off",
) -> None:
    """Every control-process option at once, before anything starts (control, run and serve)."""
    check_driver(driver, testbed_addr, testbed_timeout_ms)
    parse_speed(speed)
    if controller not in PRESET_NAMES:
        raise UsageError(f"--controller: unknown {controller!r}; allowed: {', '.join(PRESET_NAMES)}")


def run(args: argparse.Namespace) -> int:
    """The control process: refuses a segment or a rig another process holds, and a driver that
    does not come up (a device that does not answer), in one line (UsageError)."""
    from app.rt import lifeline
    from app.rt.joints import JointSpec
    from app.rt.locks import rig_of
    from app.rt.loop import ControlLoop, DriverError

    joints = getattr(args, "rig_joints", None) or []  # the rig's (app.cli.rt.check_control)
    rig = getattr(args, "rig_named", None)
    first = getattr(args, "plant_params", None)  # the first joint's plant as --plant/--plant-file leave it
    specs = []
    for i, (joint, calibration, model) in enumerate(joints):
        plant = first if i == 0 else joint.plant
        stream = rig.noise_streams()[i] if rig is not None else 0
        hw = make_driver(args.driver, args.testbed_addr, args.seed, args.testbed_timeout_ms, plant, stream)
        sensors = frozenset(k for k, v in joint.sensors.model_dump().items() if v)
        specs.append(JointSpec(joint.name if rig is not None else "", hw, model, calibration, joint.angle_limit_rad,
                               sensors))  # fmt: skip
    if not specs:  # no rig read (a caller that skipped check_control): the paper's joint
        specs.append(JointSpec("", make_driver(args.driver, args.testbed_addr, args.seed, args.testbed_timeout_ms,
                                               first)))  # fmt: skip
    hw = specs[0].hw
    speed = parse_speed(args.speed)
    loop = ControlLoop(specs, name=args.name, speed=speed, controller=args.controller, margin_us=args.spin_us,
                       rig=rig_of(args.driver, args.testbed_addr),
                       rig_doc=rig.document() if rig is not None else None)  # fmt: skip
    loop.parent_pid = lifeline.supervisor_pid()  # stop (safely) when the supervisor dies
    loop.open(realtime=not args.no_rt)
    log.info("control loop on %s publishing /dev/shm/%s (spin %g µs)", hw.name, args.name, loop.margin_ns / 1e3)
    try:
        loop.run(duration_s=args.duration)
    except DriverError as exc:
        raise UsageError(str(exc)) from None
    finally:
        loop.close()
    return 0
