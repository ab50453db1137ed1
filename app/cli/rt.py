"""`softarm control`, `softarm record`, `softarm emulate-testbed`: the real-time side's processes.

`CONTROL_PROCESS` holds the options `control`, `run` and `serve` share (the latter two pass
them on to their control child, after `check_control` has refused any bad one in one line).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from app.cli import common
from app.rt.control_main import DRIVERS, SPIN_US, TESTBED_TIMEOUT_MS
from app.rt.naming import check_segment_name
from drivers.realtime import NO_RT_SPIN_US, RT_SPIN_US

if TYPE_CHECKING:
    from drivers.sim.params import PlantParams

CONTROL_PROCESS = argparse.ArgumentParser(add_help=False)
CONTROL_PROCESS.add_argument("--driver", default="sim", help=f"one of: {', '.join(DRIVERS)} (default: sim)")
CONTROL_PROCESS.add_argument("--testbed-addr", default=None, metavar="HOST:PORT", help="the testbed's UDP address")
CONTROL_PROCESS.add_argument("--speed", default="1", help="simulator only: X times real time (> 0), or 'max'")
CONTROL_PROCESS.add_argument("--no-rt", action="store_true", help="do not ask for SCHED_FIFO, affinity, mlock")
CONTROL_PROCESS.add_argument("--calibration", default=None, metavar="ID",
                             help="the model of this calibration profile in force from the start")  # fmt: skip

SEGMENT_HELP = "shared-memory segment name, in /dev/shm (default: $SOFTARM_SEGMENT or softarm)"
SEGMENT = argparse.ArgumentParser(add_help=False)
SEGMENT.add_argument("--name", default=None, help=SEGMENT_HELP)

TIMEOUT_MS = common.Number(*TESTBED_TIMEOUT_MS, unit="ms")
common.add_number(CONTROL_PROCESS, "--testbed-timeout-ms", TIMEOUT_MS, 20.0, "sensor/acknowledge timeout of the link")
common.add_number(CONTROL_PROCESS, "--spin-us", common.Number(*SPIN_US, unit="µs"), None,
                  f"how long before each tick the loop stops sleeping and spins (default: {RT_SPIN_US:g} at "
                  f"SCHED_FIFO, {NO_RT_SPIN_US:g} at a normal priority: --no-rt, or SCHED_FIFO refused)")  # fmt: skip
LOOP_DURATION = common.Number(0.0, 1e7, low_open=True, unit="s")


def segment_name(given: str | None) -> str:
    """--name, else the settings' segment; a plain file name (UsageError naming --name otherwise)."""
    from app.settings import load_settings

    return check_segment_name(given, "--name") if given is not None else load_settings().segment


def check_control(args: argparse.Namespace) -> None:
    """The control process's options, refused in one line before anything starts."""
    from app.rt.control_main import check_options

    check_options(args.driver, args.testbed_addr, args.speed, getattr(args, "testbed_timeout_ms", 20.0),
                  getattr(args, "controller", "off"))  # fmt: skip
    from app.cli.rigs import live_joints

    # Every joint of the rig: its plant for the simulator, the controller's model (or its calibration's).
    args.rig_named, args.rig_joints = live_joints(args)  # the loop holds each joint's limit
    if len(args.rig_joints) > 1 and args.driver == "testbed":
        raise common.UsageError(f"--rig: the testbed's link carries one joint (its protocol's version 1); "
                                f"{args.rig_named.name} has {len(args.rig_joints)}: run it on the simulator "
                                "(--driver sim)")  # fmt: skip


def register(commands: common.Commands) -> None:
    from app.cli.rigs import RIG

    c = commands.add("control", "the real-time control process (2 kHz) publishing on shared memory",
                     parents=[CONTROL_PROCESS, RIG, SEGMENT, common.SEED_PARENT, common.PLANT,
                              common.DATA_DIR])  # fmt: skip
    common.add_number(c, "--duration", LOOP_DURATION, None, "stop after this much loop time (default: never)")
    c.add_argument("--controller", default="off", help="controller to start with (default: off)")
    c.set_defaults(func=cmd_control)

    rec = commands.add("record", "write every live run of a control process to run files",
                       parents=[SEGMENT, common.DATA_DIR])  # fmt: skip
    rec.set_defaults(func=cmd_record)

    em = commands.add("emulate-testbed", "the simulated plant behind the testbed's UDP protocol, with fault injection",
                      add_help=False)  # fmt: skip
    em.add_argument("emulator_args", nargs=argparse.REMAINDER, help="see softarm emulate-testbed --help")
    em.set_defaults(func=cmd_emulate_testbed)


def plant_of(args: argparse.Namespace) -> PlantParams:
    """The simulator's plant of the rig's first joint from --plant-file and --plant over the rig's
    (the paper's without either); UsageError naming
    the field, or the driver when it is not the simulator."""
    from app.cli.experiment import plant_from

    if (args.plant or args.plant_file) and args.driver != "sim":
        raise common.UsageError(f"--plant: only the simulator takes plant parameters (--driver sim; got {args.driver})")
    joints = getattr(args, "rig_joints", None)  # check_control's: the rig's joints (--plant: the first's)
    return plant_from(args.plant, args.plant_file, joints[0][0].plant if joints else None)


def cmd_control(args: argparse.Namespace) -> int:
    from app.rt import control_main

    check_control(args)
    args.name = segment_name(args.name)
    args.plant_params = plant_of(args)
    try:
        return control_main.run(args)
    except ValueError as exc:  # the driver's or the segment's refusal, naming the option
        raise common.UsageError(str(exc)) from None


def cmd_record(args: argparse.Namespace) -> int:
    from app.rt.recorder import main as record_main

    name = segment_name(args.name)
    return record_main(name, common.data_root(args.data_dir))


def cmd_emulate_testbed(args: argparse.Namespace) -> int:
    from drivers.testbed.emulator import main as emulator_main

    return emulator_main(args.emulator_args)
