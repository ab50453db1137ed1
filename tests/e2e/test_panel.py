"""The operator panel in a real browser (Debian's Chromium, driven by Playwright) against
`softarm run` on the simulator: everything an operator does, end to end.

Screenshots go to test-artifacts/panel/ (or $SOFTARM_ARTIFACTS).
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import signal
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import ConsoleMessage, Page, expect, sync_playwright

from app.ident.profiles import new_profile, save_profile
from app.rt import shm
from drivers.params import JointParams
from tests.system.procs import free_port, start_stack, stop, wait_for

pytestmark = [pytest.mark.system, pytest.mark.browser]

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "panel-e2e-token-0123"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = Path(os.environ.get("SOFTARM_ARTIFACTS", ROOT / "test-artifacts")) / "panel"
# As root, in a machine without network: no sandbox, no background connections.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-sync",
                 "--disable-background-networking", "--disable-component-update"]  # fmt: skip


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    if not (ROOT / "frontend" / "dist" / "index.html").exists():
        pytest.fail("frontend/dist missing: `make test` builds the panel (npm ci, npm run build)")
    data = tmp_path_factory.mktemp("panel-data")
    PROFILES["near"] = _save_profile(data, "bench-a", A=-24000.0, B=180.0, C=0.003, D=0.15, J=0.009, T_C=0.2, K_C=0.98)
    PROFILES["slow"] = _save_profile(data, "bench-slow", A=-23450.0, B=174.2, D=0.14, J=0.0085, T_C=3.0, K_C=1.0)
    PROFILES["fitted"] = _fitted_profile(data)

    def viewer_up(url: str) -> bool:
        try:
            return httpx.get(f"{url}/viewer/", cookies={"softarm_token": TOKEN}).is_success
        except httpx.HTTPError:
            return False

    proc, url, name = start_stack("run", data, TOKEN, ports={"SOFTARM_VISER_PORT": free_port()}, ready=viewer_up,
                                  log=data / "run.log")  # fmt: skip
    os.environ["SOFTARM_E2E_DATA"] = str(data)  # for the reconnect test (kills the API server)
    yield url
    stop(proc, timeout_s=30.0)
    shm.segment_path(name).unlink(missing_ok=True)


def _save_profile(data: Path, rig: str, **model: float) -> str:
    """A calibration profile on disk, as `softarm identify --save` writes one: its id."""
    params = {k: {"value": v, "stderr": abs(v) * 0.02, "ci95": [v - abs(v) * 0.04, v + abs(v) * 0.04]}
              for k, v in model.items()}  # fmt: skip
    identified = {"params": params, "runs": ["20250101T000000Z-00000001"],
                  "fit_pct": {"angle_rad": 96.5, "dp_kgcm2": 99.1},
                  "validation_fit_pct": {"angle_rad": 93.2, "dp_kgcm2": None},
                  "warnings": ["D: uncertain"]}  # fmt: skip
    profile = new_profile(identified, JointParams(**model), rig)
    save_profile(data, profile)
    return profile.id


def _fitted_profile(data: Path) -> str:
    """A profile identified from two short headless runs recorded in `data` (so its fit can be drawn)."""
    from app.experiments.plans import MultisinePlan, PcuStepsPlan
    from app.experiments.service import run_experiment
    from app.ident.calibrate import fit_and_save

    runs = [run_experiment(PcuStepsPlan(), "off", seed=1, data_dir=data).run_id,
            run_experiment(MultisinePlan(duration_s=6.0), "off", seed=2, data_dir=data).run_id]  # fmt: skip
    return fit_and_save(data, runs, [], JointParams(), "bench-fitted")[1].id


PROFILES: dict[str, str] = {}  # the server's profiles: "near" the paper's, "slow" PCU (no runs), "fitted"


ERRORS: list[str] = []  # the browser console's errors and the page's uncaught exceptions
# What a browser logs of a server killed mid-request (reset) and down (refused).
OUTAGE = re.compile(r"ERR_CONNECTION_(REFUSED|RESET)|ERR_EMPTY_RESPONSE|WebSocket connection to .* failed")


@pytest.fixture(scope="module")
def page(server: str) -> Iterator[Page]:
    if not Path(CHROMIUM).exists():
        pytest.fail("Chromium missing: `make test` installs Debian's chromium")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    errors = ERRORS
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        pg = browser.new_page(viewport={"width": 1280, "height": 800})

        def on_console(msg: ConsoleMessage) -> None:
            if msg.type == "error":
                errors.append(msg.text)

        pg.on("console", on_console)
        pg.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
        pg.on("dialog", lambda d: d.dismiss())  # the tests that confirm install their own handler
        pg.goto(f"{server}/?token={TOKEN}")
        yield pg
        pg.screenshot(path=ARTIFACTS / "99-last.png")
        browser.close()
    assert errors == [], f"errors in the browser console: {errors}"


def api(server: str, path: str) -> dict:
    r = httpx.get(f"{server}{path}", headers={"Authorization": f"Bearer {TOKEN}"})
    r.raise_for_status()
    return r.json()


def shot(page: Page, name: str) -> None:
    page.screenshot(path=ARTIFACTS / f"{name}.png")


def newest_t(page: Page) -> float:
    return float(page.evaluate("window.softarm.store.latest.t_s ?? -1"))


def test_the_page_loads_and_the_plots_move(page: Page) -> None:
    expect(page.locator("#conn")).to_have_text("live", timeout=20_000)
    assert "token" not in page.url  # the token went into a cookie
    t0 = wait_for(lambda: newest_t(page) > 0 and newest_t(page), timeout_s=10)
    wait_for(lambda: newest_t(page) > t0 + 0.5, timeout_s=10)  # samples keep arriving
    points = page.evaluate("window.softarm.plots.points()")
    assert set(points) == {"angle", "pressure", "torque", "error", "estimate"}
    assert min(points[p] for p in ("angle", "pressure", "torque", "error")) > 100
    expect(page.locator("[data-plot='estimate']")).to_be_hidden()  # only under the adaptive law
    expect(page.locator("#health")).to_contain_text("Hz")
    expect(page.locator("#trip")).to_be_hidden()
    expect(page.locator("#joint-box")).to_be_hidden()  # one joint: no joint selector, the panel as before
    expect(page.frame_locator("#viewer").locator("canvas").first).to_be_attached(timeout=20_000)  # the 3D view
    # Time exact on the wire: every sample's time a whole number of 0.5 ms periods (float32 times
    # were off by up to a µs, 0.2 % of a period, seconds after start-up, and repeated after 2 h).
    n, worst = page.evaluate("""(() => { const [t] = window.softarm.store.window(["t_s"], 2); let worst = 0;
        for (const v of t) worst = Math.max(worst, Math.abs(v / 0.0005 - Math.round(v / 0.0005)));
        return [t.length, worst]; })()""")
    assert n > 100 and worst < 1e-4, (n, worst)
    shot(page, "01-loaded")
    # Behind another tab the charts are not redrawn (five at 60 Hz cost the browser most of a core),
    # and they catch up when shown again.
    drawn = "window.softarm.plots.drawnUpTo()"
    page.click("[data-tab='runs']")
    hidden_at, t_hidden = page.evaluate(drawn), newest_t(page)
    wait_for(lambda: newest_t(page) > t_hidden + 1.0, timeout_s=10)
    assert page.evaluate(drawn) == hidden_at
    page.click("[data-tab='live']")
    wait_for(lambda: page.evaluate(drawn) > t_hidden + 1.0, timeout_s=10)


def test_take_the_lease_switch_controller_and_set_point(page: Page, server: str) -> None:
    page.click("#lease-take")
    expect(page.locator("#lease-holder")).to_have_attribute("data-mine", "true")
    page.click("[data-mode='pi-mbpi']")
    expect(page.locator("#mode-applied")).to_contain_text("pi-mbpi applied at t =")
    expect(page.locator("[data-mode='pi-mbpi']")).to_have_attribute("aria-pressed", "true")
    assert api(server, "/api/state")["mode"] == "pi-mbpi"
    page.fill("#sp-deg", "10")
    page.press("#sp-deg", "Enter")
    wait_for(lambda: abs(api(server, "/api/state")["reference_rad"] - math.radians(10)) < 1e-6, timeout_s=5)
    wait_for(lambda: abs(api(server, "/api/state")["angle_rad"] - math.radians(10)) < 0.02, timeout_s=10)
    shot(page, "02-pi-mbpi-at-10deg")
    # The adaptive law: its estimate against the model in force, shown only while it runs; a set-point
    # step moves the joint, and the estimator counts its updates.
    expect(page.locator("#adapt-estimate")).to_be_hidden()
    page.click("[data-mode='pi-mbpi-adaptive']")
    estimate = page.locator("#adapt-estimate")
    expect(estimate).to_contain_text("estimate: A r² -8.47 N·m/rad (model -8.47, ×1.000)")
    expect(page.locator("#verdict")).to_contain_text("judged with the A r² estimate across ×0.50–1.50")
    page.fill("#sp-deg", "0")
    page.press("#sp-deg", "Enter")
    wait_for(lambda: (api(server, "/api/state")["estimate"] or {}).get("updates", 0) > 50, timeout_s=10)
    expect(estimate).not_to_contain_text(" 0 updates")
    expect(page.locator("[data-plot='estimate']")).to_be_visible()  # its convergence, from the samples
    wait_for(lambda: page.evaluate("window.softarm.plots.points()")["estimate"] > 100, timeout_s=5)
    drawn = """() => {  // the estimate's own colour (#9a6700) on its canvas: a curve, not an empty frame
      const c = document.querySelector("[data-plot='estimate'] canvas");
      const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
      let n = 0;
      for (let i = 0; i < d.length; i += 4)
        if (Math.abs(d[i] - 154) < 30 && Math.abs(d[i + 1] - 103) < 30 && d[i + 2] < 60) n++;
      return n;
    }"""
    wait_for(lambda: page.evaluate(drawn) > 100, timeout_s=5)
    shot(page, "02b-adaptive-estimate")
    page.click("[data-mode='pi-mbpi']")
    expect(estimate).to_be_hidden()
    expect(page.locator("[data-plot='estimate']")).to_be_hidden()


def _view_pixels(page: Page) -> np.ndarray:
    """The 3D view as the operator sees it: an RGB array of the iframe's pixels."""
    return np.asarray(Image.open(io.BytesIO(page.locator("#viewer").screenshot())).convert("RGB"), dtype=np.int16)


def _bar_mask(rgb: np.ndarray) -> np.ndarray:
    """The pixels of the bar's orange (COLOR_BAR, lit or shaded): red high, green between a third
    and three quarters of it, little blue. Nothing else in the scene is orange."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r > 110) & (g > 0.35 * r) & (g < 0.75 * r) & (b < 0.3 * r)


def _saturated_share(rgb: np.ndarray) -> float:
    """Share of pixels in strong colour: the bar (orange), the muscles (blue to red), the ghost
    (green); the background, the floor and the grey frame are not."""
    return float(np.mean(rgb.max(axis=2) - rgb.min(axis=2) > 80))


def test_the_3d_view_takes_the_tab_and_its_pixels_follow_the_joint(page: Page, server: str) -> None:
    """Looked at in pixels, not the DOM: the view fills most of the tab, the joint's coloured parts
    take a fair share of it, and its pixels change when the joint moves (a set-point step live)."""
    if page.locator("#lease-take").is_visible():
        page.click("#lease-take")
    page.click("[data-mode='pi-mbpi']")
    page.click("[data-tab='view3d']")
    box = page.locator("#viewer").bounding_box()
    assert box is not None and box["width"] >= 700 and box["height"] >= 550, box  # most of 1280×800
    expect(page.frame_locator("#viewer").locator("canvas").first).to_be_visible(timeout=20_000)
    wait_for(lambda: _saturated_share(_view_pixels(page)) > 0.01, timeout_s=20)  # the scene drawn
    before = _view_pixels(page)
    assert _saturated_share(before) > 0.01 and _bar_mask(before).mean() > 0.002  # the bar drawn, orange
    page.fill("#sp-deg", "-25")
    page.press("#sp-deg", "Enter")
    wait_for(lambda: abs(api(server, "/api/state")["angle_rad"] - math.radians(-25)) < 0.03, timeout_s=10)
    page.wait_for_timeout(500)  # the view's next frames (it draws at its own rate)
    after = _view_pixels(page)
    moved = float(np.mean(np.abs(after - before).max(axis=2) > 40))
    assert moved > 0.005, moved  # the bar, the muscles and the caption moved
    swept = float(np.mean(_bar_mask(after) != _bar_mask(before)))
    assert swept > 0.002, swept  # the bar itself turned: its orange left some pixels and took others
    shot(page, "02b-view3d")
    page.fill("#sp-deg", "10")
    page.press("#sp-deg", "Enter")
    page.click("[data-tab='live']")


def test_a_gain_change_takes_effect_and_unstable_gains_need_confirmation(page: Page, server: str) -> None:
    page.select_option("#edit-select", "pi-mbpi")
    page.fill("[data-gain='Kp_pos']", "10")
    expect(page.locator("#gains-title")).to_have_text("edited, not applied")
    expect(page.locator("#verdict")).to_contain_text("stable by Hurwitz")
    page.click("#gains-apply")
    expect(page.locator("#toast")).to_contain_text("gains of pi-mbpi applied")
    assert api(server, "/api/controller")["all_gains"]["pi-mbpi"]["Kp_pos"] == 10.0
    # Unstable: the verdict says so while typing, Apply asks, and dismissing changes nothing. A change
    # made elsewhere (a script on this lease) lands mid-typing: the field keeps its cursor and what
    # was typed, the other field shows the new value.
    kp = page.locator("[data-gain='Kp_pos']")
    kp.click()
    page.keyboard.press("Control+A")
    page.keyboard.type("2")
    lease_id = page.evaluate("sessionStorage.getItem('softarm.lease')")
    httpx.put(f"{server}/api/controller/gains", json={"mode": "pi-mbpi", "gains": {"Ki_pos": 2.5}},
              headers={"Authorization": f"Bearer {TOKEN}", "X-Lease": lease_id}).raise_for_status()  # fmt: skip
    expect(page.locator("[data-gain='Ki_pos']")).to_have_value("2.5")
    page.keyboard.type("00")
    expect(kp).to_have_value("200")
    expect(page.locator("#verdict")).to_contain_text("UNSTABLE")
    shot(page, "03-unstable-gains")
    page.click("#gains-apply")
    page.wait_for_timeout(500)
    assert api(server, "/api/controller")["all_gains"]["pi-mbpi"]["Kp_pos"] == 10.0
    page.click("#gains-revert")
    expect(page.locator("[data-gain='Kp_pos']")).to_have_value("10")
    # A preset one click away: it stages the preset's gains, Apply would send them.
    page.select_option("#preset-select", "pi-mbpi-paper")
    expect(page.locator("[data-gain='Kp_pos']")).to_have_value("4")
    expect(page.locator("#gains-title")).to_have_text("edited, not applied")
    page.click("#gains-revert")
    expect(page.locator("[data-gain='Kp_pos']")).to_have_value("10")


def _run_step(page: Page, controller: str) -> None:
    page.select_option("#exp-kind", "step")
    page.select_option("#exp-controller", controller)
    page.fill("[data-field='steps']", "0.3:0.3")
    page.fill("[data-field='duration_s']", "2")
    page.click("#exp-start")
    expect(page.locator("#exp-status")).to_have_attribute("data-status", "running", timeout=5_000)
    expect(page.locator("#exp-status")).to_have_attribute("data-status", "completed", timeout=30_000)


def test_step_experiments_run_and_appear_in_the_runs_table_and_overlay(page: Page, server: str) -> None:
    # The launcher's fields, units and defaults are the server's plan models (its OpenAPI schema).
    page.select_option("#exp-kind", "sine")
    expect(page.locator("[data-field='amplitude_rad']")).to_have_value("0.15")
    omega = page.locator("label.gain", has=page.locator("[data-field='omega_rad_s']"))
    expect(omega.locator(".unit")).to_have_text("rad/s")
    _run_step(page, "pi-mbpi")
    shot(page, "04-step-done")
    _run_step(page, "pid-zn")
    page.click("[data-tab='runs']")
    rows = page.locator("#runs-table tbody tr")
    wait_for(lambda: len(api(server, "/api/runs?plan=step")) >= 2 and all(
        r["metrics"].get("rise_time_s") for r in api(server, "/api/runs?plan=step")), timeout_s=30)  # fmt: skip
    page.click("#runs-refresh")
    page.select_option("#runs-plan", "step")  # the two steps (the server holds a calibration's runs too)
    expect(rows).to_have_count(2, timeout=10_000)
    for controller in ("pi-mbpi", "pid-zn"):
        row = page.locator("#runs-table tbody tr", has=page.locator("td[data-col='controller']", has_text=controller))
        expect(row.locator("td[data-col='rise_time_s']")).to_have_text(re.compile(r"^\d+\.\d{3}$"))
    expect(page.locator("th[data-sort='rise_time_s']")).to_have_text("rise time (s)")  # labels from the schema
    expect(page.locator("th[data-sort='overshoot_pct']")).to_have_text("overshoot (%)")
    page.click("th[data-sort='rise_time_s']")  # sortable: fastest first
    first = page.locator("#runs-table tbody tr").first.locator("td[data-col='controller']")
    expect(first).to_have_text("pi-mbpi")
    page.select_option("#runs-controller", "pid-zn")  # filterable
    expect(rows).to_have_count(1)
    page.select_option("#runs-controller", "")
    for box in page.locator("#runs-table tbody input[type=checkbox]").all():
        box.check()
    page.click("#runs-overlay")
    expect(page.locator("#overlay")).to_have_attribute("data-series", "2")
    expect(page.locator("#overlay canvas")).to_be_visible()
    href = page.locator("#runs-table tbody tr").first.locator("a", has_text="CSV").get_attribute("href")
    assert href is not None
    csv = page.request.get(f"{server}{href}")  # the download works with the panel's cookie
    assert csv.ok and csv.text().startswith("t_s,")
    shot(page, "05-runs-overlay")
    page.click("[data-tab='live']")


def _seek(page: Page, t_s: float) -> None:
    """Drag the replay's slider to t_s (a range input takes no typing)."""
    page.locator("#replay-slider").evaluate(
        "(el, v) => { el.value = String(v); el.dispatchEvent(new Event('input'));"
        " el.dispatchEvent(new Event('change')); }",
        t_s,
    )


def test_a_run_replays_in_3d_with_a_slider_the_plot_cursor_follows(page: Page, server: str) -> None:
    """A step run from the table replays in the 3D view: the view's pixels follow the slider (the bar
    at the step's start, then at its end), the run's plot has a cursor at the view's time, and Back
    to live ends it for every client (the server's transport says so)."""
    page.click("[data-tab='runs']")
    page.select_option("#runs-plan", "step")
    replay_btn = page.locator("#runs-table tbody tr").first.locator("[data-replay]")
    run_id = replay_btn.get_attribute("data-replay")
    replay_btn.click()
    expect(page.locator("#tab-view3d")).to_be_visible()
    expect(page.locator("#replay-bar")).to_be_visible()
    expect(page.locator("#replay-title")).to_have_text(f"REPLAY {run_id}")
    expect(page.locator("#replay-plot canvas")).to_be_visible(timeout=10_000)
    assert api(server, "/api/viewer/replay")["run_id"] == run_id
    page.click("#replay-play")  # pause
    expect(page.locator("#replay-play")).to_have_text("Play")
    wait_for(lambda: not api(server, "/api/viewer/replay")["playing"], timeout_s=5)
    _seek(page, 0.05)
    wait_for(lambda: abs(api(server, "/api/viewer/replay")["t_s"] - 0.05) < 1e-6, timeout_s=5)
    page.wait_for_timeout(800)  # the viewer's next frames
    start = _view_pixels(page)
    x_start = page.locator("#replay-cursor").bounding_box()
    _seek(page, 1.9)
    wait_for(lambda: abs(api(server, "/api/viewer/replay")["t_s"] - 1.9) < 1e-6, timeout_s=5)
    page.wait_for_timeout(800)
    end = _view_pixels(page)
    x_end = page.locator("#replay-cursor").bounding_box()
    assert x_start is not None and x_end is not None and x_end["x"] > x_start["x"] + 100  # the cursor went right
    expect(page.locator("#replay-cursor")).to_have_attribute("data-t", "1.9000")
    moved = float(np.mean(np.abs(end - start).max(axis=2) > 40))
    assert moved > 0.005, moved
    swept = float(np.mean(_bar_mask(end) != _bar_mask(start)))
    assert swept > 0.002, swept  # the bar turned with the recorded angle
    shot(page, "05b-replay")
    page.click("#replay-play")  # play from 1.9 s: it advances
    wait_for(lambda: api(server, "/api/viewer/replay")["t_s"] > 1.9, timeout_s=5)
    page.click("#replay-live")
    expect(page.locator("#replay-bar")).to_be_hidden()
    assert api(server, "/api/viewer/replay")["active"] is False
    page.click("[data-tab='live']")


def test_a_sweep_from_the_studies_tab_shows_its_map(page: Page, server: str) -> None:
    page.click("[data-tab='studies']")
    page.select_option("#st-controller", "pi-mbpi")
    page.fill("#st-duration", "1")
    page.select_option("#st-x", "T_C")
    page.select_option("#st-y", "Kp_pos")  # Kp_pos 100 is unstable unless the PCU is fast
    page.fill("#st-x-range", "0.05:0.4:3")
    page.fill("#st-y-range", "12:200:3")
    page.click("#st-start")
    expect(page.locator("#sweep-map")).to_have_attribute("data-cells", "9", timeout=60_000)
    assert int(page.locator("#sweep-map").get_attribute("data-unstable") or 0) > 0
    assert int(page.locator("#sweep-map").get_attribute("data-boundary-edges") or 0) > 0  # drawn between them
    expect(page.locator("#sweeps-table tbody tr").first).to_have_attribute("data-status", "completed")
    box = page.locator("#sweep-map").bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] * 0.2, box["y"] + box["height"] * 0.8)  # a cell: its numbers
    expect(page.locator("#sweep-hover")).to_contain_text("max_abs_error_rad")
    shot(page, "09-sweep-map")
    page.click("[data-tab='live']")


def test_relay_auto_tuning_proposes_pid_gains_for_the_editor(page: Page, server: str) -> None:
    page.select_option("#exp-kind", "relay")
    page.select_option("#exp-controller", "pid")
    page.fill("[data-field='duration_s']", "4")
    page.fill("[data-field='settle_s']", "1.5")
    page.click("#exp-start")
    expect(page.locator("#relay-kcrit")).to_contain_text("K_crit", timeout=40_000)
    page.click("#relay-stage")
    expect(page.locator("#edit-select")).to_have_value("pid")
    expect(page.locator("#gains-title")).to_have_text("edited, not applied")
    kp = float(page.locator("[data-gain='Kp']").input_value())
    runs = api(server, "/api/runs?plan=relay")
    assert kp == pytest.approx(runs[0]["metrics"]["zn_pid"]["Kp"], rel=1e-3)
    shot(page, "10-relay")
    page.click("#gains-revert")


def test_an_experiment_can_be_aborted(page: Page, server: str) -> None:
    page.select_option("#exp-kind", "sine")
    page.select_option("#exp-controller", "pi-mbpi")
    # Long enough that it is still running whenever the click lands: a browser starved of the CPU
    # once clicked after the default sine had ended on its own (completed, not aborted).
    page.fill("#exp-fields input[data-field='duration_s']", "120")
    page.click("#exp-start")
    expect(page.locator("#exp-abort")).to_be_enabled(timeout=5_000)
    wait_for(lambda: float(page.locator("#exp-progress").get_attribute("value") or 0) > 0.005, timeout_s=10)
    page.click("#exp-abort")
    expect(page.locator("#exp-status")).to_have_attribute("data-status", "aborted", timeout=10_000)
    assert not api(server, "/api/state")["plan_active"]


def test_the_panel_reconnects_when_the_api_server_restarts(page: Page, server: str) -> None:
    events = Path(os.environ["SOFTARM_E2E_DATA"]) / "supervisor.jsonl"

    def api_pid() -> int:
        lines = [json.loads(x) for x in events.read_text().splitlines()]
        return int([e for e in lines if e["child"] == "api" and e["event"] in ("started", "restarted")][-1]["pid"])

    old = api_pid()
    before = len(ERRORS)
    os.kill(old, signal.SIGKILL)
    expect(page.locator("#conn")).to_have_text("reconnecting…", timeout=10_000)
    wait_for(lambda: api_pid() != old, timeout_s=20)  # the supervisor restarts it
    expect(page.locator("#conn")).to_have_text("live", timeout=30_000)
    t0 = newest_t(page)
    wait_for(lambda: newest_t(page) > t0 + 0.5, timeout_s=10)  # and the plots move again
    # While the server was down the browser logged its refused connections; the panel itself
    # must not have thrown.
    during = ERRORS[before:]
    del ERRORS[before:]
    assert [e for e in during if not OUTAGE.search(e)] == [], during
    shot(page, "08-reconnected")


def test_estop_shows_the_trip_banner_and_reset_clears_it(page: Page, server: str) -> None:
    page.locator("body").press("Escape")
    expect(page.locator("#trip")).to_be_visible(timeout=5_000)
    expect(page.locator("#trip-text")).to_contain_text("estop")
    expect(page.locator("#trip-text")).to_contain_text("an emergency stop was commanded")  # what tripped, in words
    assert api(server, "/api/state")["trip"]["cause"] == "estop"
    shot(page, "06-tripped")
    page.click("#trip-reset")
    expect(page.locator("#trip")).to_be_hidden(timeout=5_000)
    assert api(server, "/api/state")["trip"] is None
    shot(page, "07-reset")


def test_a_calibration_profile_is_opened_compared_and_put_in_force(page: Page, server: str) -> None:
    before = len(ERRORS)
    if page.locator("#lease-take").is_visible():
        page.click("#lease-take")
    page.click("[data-mode='pi-mbpi']")
    expect(page.locator("[data-mode='pi-mbpi']")).to_have_attribute("aria-pressed", "true")
    page.click("[data-tab='calibration']")
    expect(page.locator("#cal-in-force")).to_have_text("paper's model")
    for pid in PROFILES.values():
        expect(page.locator(f"#cal-table tr[data-profile='{pid}']")).to_be_visible()
    near = PROFILES["near"]
    page.click(f"[data-open='{near}']")
    t_c = page.locator("#cal-params tr[data-param='T_C']")
    expect(t_c.locator("[data-col='unit']")).to_have_text("s")
    expect(t_c.locator("[data-col='value']")).to_have_text("0.2")
    expect(t_c.locator("[data-col='in_force']")).to_have_text("0.17")
    expect(t_c.locator("[data-col='diff_pct']")).to_have_text("+17.6 %")
    expect(t_c.locator("[data-col='ci95']")).to_have_text("[0.192, 0.208]")
    expect(page.locator("#cal-detail [data-fit='validation']")).to_have_text("validation fit: angle φ 93.2 %, Δp —")
    expect(page.locator("#cal-detail")).not_to_contain_text("NaN")
    # its run was never recorded here: nothing drawn, and the panel says which run and why
    expect(page.locator("#cal-fitplot [data-fit-message]")).to_have_text("none of this profile's runs can be read")
    expect(page.locator("#cal-fitplot .fit-missing")).to_contain_text("20250101T000000Z-00000001")
    # The cascade runs on the model: the server refuses, says why, and offers no force.
    page.click("#cal-apply")
    expect(page.locator("#cal-refusal-text")).to_contain_text("switch to off or a PID first")
    expect(page.locator("#cal-force")).to_have_count(0)
    page.click("[data-mode='pid-zn']")
    expect(page.locator("[data-mode='pid-zn']")).to_have_attribute("aria-pressed", "true")
    page.click("#cal-apply")
    expect(page.locator("#cal-in-force")).to_have_text(near)
    expect(page.locator("#cal-refusal")).to_be_hidden()
    expect(page.locator(f"#cal-table tr[data-profile='{near}'] .badge")).to_have_text("in force")
    expect(t_c.locator("[data-col='diff_pct']")).to_have_text("+0.0 %")
    assert api(server, "/api/calibration")["calibration"] == near
    shot(page, "11-calibration-in-force")
    # A PCU this slow makes the PI-MBPI unstable: the verdict is shown, and only then "Apply anyway".
    slow = PROFILES["slow"]
    page.click(f"[data-open='{slow}']")
    page.click("#cal-apply")
    expect(page.locator("#cal-refusal-verdict")).to_contain_text("UNSTABLE")
    expect(page.locator("#cal-refusal-verdict")).to_contain_text("pi-mbpi on this model")
    assert api(server, "/api/calibration")["calibration"] == near
    shot(page, "12-calibration-refused")
    page.click("#cal-force")
    expect(page.locator("#cal-in-force")).to_have_text(slow)
    assert api(server, "/api/calibration")["calibration"] == slow
    page.click("#cal-paper")  # back to the paper's model for whatever runs next
    expect(page.locator("#cal-in-force")).to_have_text("paper's model")
    assert api(server, "/api/calibration")["calibration"] is None
    page.click("[data-tab='live']")
    # The browser logs the two refusals this test provoked; nothing else may have gone wrong.
    during = ERRORS[before:]
    del ERRORS[before:]
    assert [e for e in during if "status of 409" not in e] == [], during
    assert len(during) == 2, during


def test_a_fitted_profile_is_drawn_against_its_runs(page: Page, server: str) -> None:
    """Measured against model: two charts per run (angle, Δp) with the run's fit %, a run chooser;
    the canvases really hold two curves (the model's red pixels beside the measured blue)."""
    page.click("[data-tab='calibration']")
    fitted = PROFILES["fitted"]
    page.click(f"[data-open='{fitted}']")
    plot = page.locator("#cal-fitplot")
    fit = api(server, f"/api/calibrations/{fitted}/fit")
    first, second = (c["run_id"] for c in fit["runs"])
    expect(plot).to_have_attribute("data-run", first)
    expect(plot.locator("[data-fit-chart]")).to_have_count(2)
    angle_pct = fit["runs"][0]["fit_pct"]["angle_rad"]
    expect(plot.locator("[data-fit-chart='angle'] .u-title")).to_have_text(f"angle φ (°) · fit {angle_pct:.1f} %")
    expect(plot.locator(f"[data-fit-run='{first}']")).to_have_attribute("aria-pressed", "true")
    page.click(f"[data-fit-run='{second}']")
    expect(plot).to_have_attribute("data-run", second)
    expect(plot).to_have_attribute("data-points", str(len(fit["runs"][1]["t_s"])))
    colours = page.evaluate("""() => {
      const c = document.querySelector("#cal-fitplot [data-fit-chart='angle'] canvas");
      const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
      let blue = 0, red = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (d[i + 2] > 180 && d[i] < 90) blue++;
        if (d[i] > 180 && d[i + 1] < 90 && d[i + 2] < 90) red++;
      }
      return { blue, red };
    }""")
    assert colours["blue"] > 200 and colours["red"] > 100, colours
    shot(page, "13-calibration-fit")
    page.click("[data-tab='live']")


def test_the_calibration_sequence_shows_its_progress_and_aborts(page: Page, server: str) -> None:
    if page.locator("#lease-take").is_visible():
        page.click("#lease-take")
    page.click("[data-tab='calibration']")
    page.fill("#cal-rig", "bench-e2e")
    page.check("#cal-seq-quick")
    page.click("#cal-seq-start")
    status = page.locator("#cal-seq-status")
    expect(status).to_have_attribute("data-status", "running", timeout=5_000)
    expect(status).to_contain_text(re.compile(r"bench-e2e: .+ \(step [1-9] of \d+, \d+ %\)"))
    wait_for(lambda: float(page.locator("#cal-seq-progress").get_attribute("value") or 0) > 0.02, timeout_s=10)
    job = api(server, "/api/calibration/sequence")
    assert job["status"] == "running" and job["quick"] and job["rig"] == "bench-e2e"
    shot(page, "13-calibration-sequence")
    page.click("#cal-seq-abort")  # the whole quick sequence takes ~30 s here: too long for this suite
    expect(status).to_have_attribute("data-status", "aborted", timeout=15_000)
    expect(page.locator("#cal-seq-abort")).to_be_disabled()
    assert api(server, "/api/calibration/sequence")["profile_id"] is None
    wait_for(lambda: not api(server, "/api/state")["plan_active"], timeout_s=10)
    page.click("[data-tab='live']")


def test_the_queue_tab_adds_a_campaign_file_reorders_runs_it_and_shows_its_results(page: Page, server: str) -> None:
    """The Queue tab: a bad file is refused naming the item and field (nothing queued), a good one
    is queued while the queue is paused, an entry moves up and one is removed, Resume runs the rest
    under the operator's lease, the history lists them and the campaign's results show its metrics
    and an overlay per plan."""
    before = len(ERRORS)
    if page.locator("#lease-take").is_visible():
        page.click("#lease-take")
    page.click("[data-tab='queue']")
    expect(page.locator("#queue-state")).to_have_text("running")
    page.click("#queue-pause")
    expect(page.locator("#queue-state")).to_have_text("paused")
    bad = b"name: bad\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi, repeat: -1}\n"
    page.set_input_files("#queue-file", files=[{"name": "bad.yaml", "mimeType": "text/yaml", "buffer": bad}])
    expect(page.locator("#toast")).to_contain_text("items.0.repeat")
    assert api(server, "/api/queue")["queued"] == []
    provoked = ERRORS[before:]  # the browser logs the refusal it was sent to provoke, and nothing else
    del ERRORS[before:]
    assert len(provoked) == 1 and "422" in provoked[0], provoked
    good = (b"name: e2e\nitems:\n  - {plan: {kind: step, duration_s: 1}, controller: pi-mbpi, repeat: 2, settle_s: 0}\n"
            b"  - {plan: {kind: sine, duration_s: 1}, controller: pid-zn, settle_s: 0}\n")  # fmt: skip
    page.set_input_files("#queue-file", files=[{"name": "e2e.yaml", "mimeType": "text/yaml", "buffer": good}])
    rows = page.locator("#queue-table tbody tr")
    expect(rows).to_have_count(3)
    expect(page.locator("#queue-eta")).to_contain_text("3 queued")
    last = rows.nth(2).get_attribute("data-entry")
    rows.nth(2).locator("button[title='run it earlier']").click()
    expect(rows.nth(1)).to_have_attribute("data-entry", str(last))  # the sine moved up
    rows.nth(0).locator("[data-remove]").click()
    expect(rows).to_have_count(2)
    shot(page, "13-queue")
    page.click("#queue-resume")
    done = page.locator("#queue-history tbody tr[data-status='completed']")
    expect(done).to_have_count(2, timeout=30_000)
    expect(page.locator("#queue-history tbody tr[data-status='removed']")).to_have_count(1)
    campaign = api(server, "/api/queue/campaigns")[0]["campaign_id"]
    page.select_option("#queue-campaign", campaign)
    expect(page.locator("#queue-summary-table tr[data-item='0'] td[data-metric='rise_time_s']")).to_have_text(
        re.compile(r"^\d+\.\d{3}$")
    )  # one completed step: its value, no spread
    for plan in ("step", "sine"):  # an overlay per plan of its completed runs
        expect(page.locator(f"#queue-overlays [data-plan='{plan}'] canvas").first).to_be_visible()
        expect(page.locator(f"#queue-overlays [data-plan='{plan}']")).to_have_attribute("data-series", "1")
    # Asked again and again at once (as queue events do while a campaign runs): still one overlay per
    # plan once every answer is in (the drawings interleaved and each added its own: five seen).
    page.evaluate("""() => { const s = document.querySelector("#queue-campaign");
      for (let i = 0; i < 5; i++) s.dispatchEvent(new Event("change")); }""")
    count = "() => [...document.querySelectorAll('#queue-overlays [data-plan]')].map(e => e.dataset.plan).join(',')"
    seen: list[str] = []

    def settled() -> bool:  # the same for 2 s: every answer in
        seen.append(page.evaluate(count))
        return len(seen) >= 8 and len(set(seen[-8:])) == 1

    wait_for(settled, 30.0, poll_s=0.25)
    assert seen[-1] == "step,sine", seen
    page.click("[data-tab='live']")
