"""The `softarm` command: app's commands plus the server's (run, serve, api, viewer, bench api).

The entry point lives in the top layer so that the whole CLI may start everything while
app/ never imports backend/; the server's groups register through app.cli's seam.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from app import cli as app_cli
from app.cli import common
from app.cli.bench import probe_words
from app.cli.rigs import RIG
from app.cli.rt import CONTROL_PROCESS, SEGMENT, check_control, plant_of, segment_name
from app.rt.naming import check_segment_name
from backend.viewer import add_viewer_arguments

if TYPE_CHECKING:
    from app.settings import Settings

CLIENTS = common.Number(1, 1000, integer=True)
SECONDS = common.Number(1.0, 3600.0, unit="s")
VIEWER_PORT = common.Number(0, 65535, integer=True, note="0: any free one")
VIEWER_RATE_HZ = common.Number(1.0, 120.0, unit="Hz")


def cmd_run(args: argparse.Namespace) -> int:
    """The main job (`softarm run`) or the headless test stack (`softarm serve --headless`)."""
    check_control(args)  # a bad --driver/--speed/--testbed-addr: one line, before anything starts
    from app.settings import load_settings

    settings = load_settings()  # a bad SOFTARM_* setting: one line, before anything starts
    args.name = segment_name(args.name)
    root = common.data_root(args.data_dir)
    settings = settings.model_copy(update={"data_dir": root})  # --data-dir wins, for every child
    from app.rt.locks import rig_of
    from app.rt.procman import VIEWER_HOST, Supervisor, default_children

    control_args = ["--driver", args.driver, "--speed", args.speed, "--data-dir", str(root)]
    if args.testbed_addr:
        control_args += ["--testbed-addr", args.testbed_addr, "--testbed-timeout-ms", repr(args.testbed_timeout_ms)]
    if args.no_rt:
        control_args.append("--no-rt")
    if args.spin_us is not None:
        control_args += ["--spin-us", repr(args.spin_us)]
    if args.calibration:  # checked above (check_control); the child reads the same profile
        control_args += ["--calibration", args.calibration]
    if args.rig is not None:  # checked above too
        from app.rigs.store import is_rig_file

        rig = str(Path(args.rig).expanduser().resolve()) if is_rig_file(args.rig) else args.rig
        control_args += ["--rig", rig]
    control_args += plant_args(args)
    env = server_env(args.name, root, settings)
    viewer = not getattr(args, "headless", False)
    base = f"http://{env['SOFTARM_HOST']}:{env['SOFTARM_PORT']}"
    viewer_args = ("--host", VIEWER_HOST, "--port", env["SOFTARM_VISER_PORT"], "--api-url", base)
    children = default_children(args.name, root, control_args, api=True, viewer=viewer, viewer_args=viewer_args)

    def served() -> None:  # said once the server answers: the URL works when it is shown
        print(f"softarm: operator panel at {base}/?token={env['SOFTARM_TOKEN']}", flush=True)
        print(f"softarm: API docs at {base}/docs?token={env['SOFTARM_TOKEN']}; data in {root}; Ctrl-C stops",
              flush=True)  # fmt: skip

    sup = Supervisor(args.name, children, events_path=root / "supervisor.jsonl", log_dir=root / "logs", env=env,
                     settings=settings, isolate_rt_cpu=not args.no_rt, ready_url=f"{base}/api/health",
                     on_ready=served)  # fmt: skip
    sup.claim(rig_of(args.driver, args.testbed_addr))  # refuses (exit 2) before anything starts or prints
    sup.run()
    return 0


def plant_args(args: argparse.Namespace) -> list[str]:
    """--plant / --plant-file for the control child (the simulator's rig: a drift, a hidden rig),
    checked here first: a bad one is one line before anything starts."""
    if not (args.plant or args.plant_file):
        return []
    plant_of(args)  # UsageError naming the field
    out = ["--plant-file", str(Path(args.plant_file).resolve())] if args.plant_file else []
    return out + [item for value in args.plant or [] for item in ("--plant", value)]


def server_env(segment: str, root: Path, s: Settings | None = None) -> dict[str, str]:
    """The settings every child shares (environment), with one token fixed for all of them."""
    from app.settings import load_settings

    s = s or load_settings()
    return {
        **os.environ,
        "SOFTARM_HOST": s.host,
        "SOFTARM_PORT": str(s.port),
        "SOFTARM_VISER_PORT": str(s.viser_port),
        "SOFTARM_TOKEN": s.token,
        "SOFTARM_DATA_DIR": str(root),
        "SOFTARM_SEGMENT": segment,
    }


def cmd_api(args: argparse.Namespace) -> int:
    """`softarm api`: the API server alone (settings from the environment and .env, checked first)."""
    from app.settings import load_settings

    settings = load_settings()
    from app.rt.locks import check_host, claim_data_dir
    from backend.main import serve

    check_host("SOFTARM_HOST", settings.host)  # one line (exit 2), not uvicorn's error
    root = common.data_root(None)  # SOFTARM_DATA_DIR usable, or one line
    claim = claim_data_dir(str(root), settings.port)  # none: its supervisor holds it
    try:
        serve(settings)
    finally:
        if claim is not None:
            claim.release()
    return 0


def cmd_viewer(args: argparse.Namespace) -> int:
    """`softarm viewer`: the 3D view process alone, as `python -m backend.viewer`."""
    from backend.viewer import run_args

    for option, value, kind in (("--port", args.port, VIEWER_PORT), ("--rate-hz", args.rate_hz, VIEWER_RATE_HZ)):
        if not (math.isfinite(value) and kind.contains(value)):
            raise common.UsageError(f"{option}: {kind.describe()} (got {value})")
    check_segment_name(args.segment, "--segment")
    return run_args(args)


def register(commands: common.Commands) -> None:
    """The server's commands: run, serve, api, viewer."""
    for cmd, help_text in (
        ("run", "the main job: control process, recorder, API server and 3D view, supervised"),
        ("serve", "control process, recorder and API server (--headless: no 3D view)"),
    ):
        run = commands.add(cmd, help_text, parents=[CONTROL_PROCESS, RIG, SEGMENT, common.DATA_DIR, common.PLANT])
        if cmd == "serve":
            run.add_argument("--headless", action="store_true", help="without the 3D view (the test mode)")
        run.set_defaults(func=cmd_run)
    api = commands.add("api", "the API server alone (SOFTARM_* settings)")
    api.set_defaults(func=cmd_api)
    viewer = commands.add("viewer", "the 3D view alone (as python -m backend.viewer)")
    add_viewer_arguments(viewer, verbose=False)  # `softarm -v viewer`: the top level's -v
    viewer.set_defaults(func=cmd_viewer)


def register_bench(commands: common.Commands) -> None:
    """`softarm bench api`, in app's bench group."""
    ba = commands.add("bench api", "the server under load: gain-change latency, N WebSocket clients",
                      parents=[common.JSON])  # fmt: skip
    common.add_number(ba, "--clients", CLIENTS, 50, "WebSocket clients")
    common.add_number(ba, "--seconds", SECONDS, 20.0, "how long they listen")
    ba.add_argument(
        "--driver",
        default="sim",
        choices=["sim", "testbed"],
        help="sim, or testbed: the emulated testbed over UDP, which the bench starts (default: sim)",
    )
    ba.add_argument("--viewer", action="store_true", help="the 3D view runs too (softarm serve without --headless)")
    ba.add_argument(
        "--burner",
        action="store_true",
        help="a CPU burner on the CPUs other than the loop's throughout, the baseline included",
    )
    ba.set_defaults(func=cmd_bench_api)


def cmd_bench_api(args: argparse.Namespace) -> int:
    from backend.bench import bench_api

    result = bench_api(clients=args.clients, seconds=args.seconds, driver=args.driver, viewer=args.viewer,
                       burner=args.burner)  # fmt: skip
    if args.json:
        common.emit_json(result)
        return 0
    g, lat = result["gain_change_ms"], result["latency_ms"]
    common.echo(f"gain change by REST visible in telemetry: p50 {g['p50']:.1f} ms, p99 {g['p99']:.1f} ms "
                "(target ≤ 10)")  # fmt: skip
    common.echo(f"{result['clients']} clients at {result['rate_hz']:.0f} Hz: frames received ≥ "
                f"{100 * result['frames_fraction_min']:.1f} % (target ≥ 95 %), sample-to-client latency "
                f"p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms (target ≤ 30)")  # fmt: skip
    loop = result["loop"]
    bare = result["bare_loop_lateness_us"]
    common.echo(f"loop meanwhile: lateness p99 {loop['lateness_p99_us']:.0f} µs, "
                f"p99.9 {loop['lateness_p999_us']:.0f} µs (bare loop {bare['p999']:.0f} µs: target ≤ bare + 50), "
                f"max {loop['lateness_max_us']:.0f} µs, "
                f"compute p99.9 {loop['compute_p999_us']:.1f} µs (target ≤ 50), publish p99 "
                f"{loop['publish_p99_us']:.2f} µs (target ≤ 5), {loop['overruns_during']:.0f} overruns and "
                f"{loop['missed_outer_during']:.0f} missed outer ticks in {loop['ticks_during']:.0f} ticks (bare loop: "
                f"{bare['late_over_period']:.0f} of {bare['ticks']:.0f} ticks over a period late), "
                f"trip: {result['trip'] or 'none'}")  # fmt: skip
    beside = result.get("loop_probe_us")
    if beside:
        common.echo(probe_words("the loop's CPU", beside, outer=True))
    if loop["link_rtt_count"]:
        common.echo(f"link round trip p50 {loop['link_rtt_p50_us']:.0f} µs, p99 {loop['link_rtt_p99_us']:.0f} µs "
                    f"(target ≤ 250), max {loop['link_rtt_max_us']:.0f} µs (target ≤ 5000)")  # fmt: skip
    device = result.get("device")
    if device is not None and device["emulated"]:
        common.echo(
            f"device: longest gap between commands {device['cmd_gap_max_ms']:.2f} ms, "
            f"{device['cmd_gaps_20ms']} of 20 ms or more (target 0), {device['cmd_timeouts']} command "
            f"timeouts, a command waited {device['service_late_max_ms']:.2f} ms at most for the device"
        )
        if "probe_us" in device:
            common.echo(probe_words("the device's CPUs", device["probe_us"]))
    return 0


GROUPS: tuple[common.Register, ...] = (*app_cli.GROUPS, register, register_bench)


def build_commands() -> common.Commands:
    """Every `softarm` command, app's and the server's."""
    return app_cli.build_commands(GROUPS)


def build_parser() -> argparse.ArgumentParser:
    return build_commands().parser


def main(argv: Sequence[str] | None = None) -> int:
    return app_cli.main(argv, GROUPS)


if __name__ == "__main__":
    sys.exit(main())
