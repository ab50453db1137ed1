"""The `softarm` command: app's commands plus the server's (run, serve, api).

The entry point lives in the top layer so that the whole CLI may start everything while
app/ never imports backend/.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from app import cli as app_cli
from backend.viewer._args import add_viewer_arguments


def cmd_run(args: argparse.Namespace) -> int:
    """The main job (`softarm run`) or the headless test stack (`softarm serve --headless`)."""
    from app.experiments.catalog import data_dir
    from app.rt.procman import Supervisor, default_children

    root = Path(args.data_dir).resolve() if args.data_dir else data_dir()
    control_args = ["--driver", args.driver, "--speed", args.speed]
    if args.testbed_addr:
        control_args += ["--testbed-addr", args.testbed_addr]
    if args.no_rt:
        control_args.append("--no-rt")
    env = server_env(args.name, root)
    viewer = not getattr(args, "headless", False)
    base = f"http://{env['SOFTARM_HOST']}:{env['SOFTARM_PORT']}"
    viewer_args = ("--host", "127.0.0.1", "--port", env["SOFTARM_VISER_PORT"], "--api-url", base)
    children = default_children(args.name, root, control_args, api=True, viewer=viewer, viewer_args=viewer_args)
    sup = Supervisor(args.name, children, events_path=root / "supervisor.jsonl", log_dir=root / "logs", env=env,
                     isolate_rt_cpu=not args.no_rt)  # fmt: skip
    print(f"softarm: operator panel at {base}/?token={env['SOFTARM_TOKEN']}", flush=True)
    print(f"softarm: API docs at {base}/docs?token={env['SOFTARM_TOKEN']}; data in {root}; Ctrl-C stops", flush=True)
    sup.run()
    return 0


def server_env(segment: str, root: Path) -> dict[str, str]:
    """The settings every child shares (environment), with one token fixed for all of them."""
    from backend.settings import Settings

    s = Settings()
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
    """`softarm api`: the API server alone (settings from the environment)."""
    from backend.main import serve

    serve()
    return 0


def cmd_viewer(args: argparse.Namespace) -> int:
    """`softarm viewer`: the 3D view process alone, as `python -m backend.viewer`."""
    from backend.viewer._main import run_args

    return run_args(args)


def build_parser() -> argparse.ArgumentParser:
    p = app_cli.build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    for cmd, help_text in (
        ("run", "the main job: control process, recorder, API server and 3D view, supervised"),
        ("serve", "control process, recorder and API server (--headless: no 3D view)"),
    ):
        run = sub.add_parser(cmd, help=help_text)
        run.add_argument("--driver", default="sim", help="sim (default) or testbed")
        run.add_argument("--testbed-addr", default=None, metavar="HOST:PORT")
        run.add_argument("--name", default="softarm", help="shared-memory segment name")
        run.add_argument("--speed", default="1", help="simulator only: X times real time, or 'max'")
        run.add_argument("--no-rt", action="store_true", help="do not ask for SCHED_FIFO, affinity, mlock")
        run.add_argument("--data-dir", default=None, help="default: $SOFTARM_DATA_DIR or ./data")
        if cmd == "serve":
            run.add_argument("--headless", action="store_true", help="without the 3D view (the test mode)")
        run.set_defaults(func=cmd_run)
    api = sub.add_parser("api", help="the API server alone (SOFTARM_* settings)")
    api.set_defaults(func=cmd_api)
    viewer = sub.add_parser("viewer", help="the 3D view alone (as python -m backend.viewer)")
    add_viewer_arguments(viewer, verbose=False)  # `softarm -v viewer`: the top level's -v
    viewer.set_defaults(func=cmd_viewer)
    bench = next(a for a in sub.choices["bench"]._actions if isinstance(a, argparse._SubParsersAction))
    ba = bench.add_parser("api", help="the server under load: gain-change latency, N WebSocket clients")
    ba.add_argument("--clients", type=int, default=50)
    ba.add_argument("--seconds", type=float, default=20.0)
    ba.add_argument("--json", action="store_true")
    ba.set_defaults(func=cmd_bench_api)
    return p


def cmd_bench_api(args: argparse.Namespace) -> int:
    import json

    from backend.bench import bench_api

    result = bench_api(clients=args.clients, seconds=args.seconds)
    if args.json:
        print(json.dumps(result))
    else:
        g, lat = result["gain_change_ms"], result["latency_ms"]
        print(f"gain change by REST visible in telemetry: p50 {g['p50']:.1f} ms, p99 {g['p99']:.1f} ms (target ≤ 10)")
        print(f"{result['clients']} clients at {result['rate_hz']:.0f} Hz: frames received ≥ "
              f"{100 * result['frames_fraction_min']:.1f} % (target ≥ 95 %), sample-to-client latency "
              f"p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms (target ≤ 30)")  # fmt: skip
        loop = result["loop"]
        print(
            f"loop meanwhile: lateness p99 {loop['lateness_p99_us']:.0f} µs, "
            f"p99.9 {loop['lateness_p999_us']:.0f} µs, {loop['overruns_during']:.0f} overruns in "
            f"{loop['ticks_during']:.0f} ticks"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    return app_cli.main(argv, parser=build_parser())


if __name__ == "__main__":
    sys.exit(main())
