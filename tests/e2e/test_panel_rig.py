"""The operator panel on a rig of two joints (`softarm run --rig testbed-pair`) in a real browser:
the joint selector shows the rig's joints; picking one streams its samples and sends the set-point,
the controller switch and the experiment to it, the other joint holding."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Page, expect, sync_playwright

from app.rt import shm
from tests.e2e.test_panel import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, ROOT
from tests.system.procs import free_port, start_stack, stop, wait_for

pytestmark = [pytest.mark.system, pytest.mark.browser]

TOKEN = "panel-rig-e2e-token-01"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    if not (ROOT / "frontend" / "dist" / "index.html").exists():
        pytest.fail("frontend/dist missing: `make test` builds the panel (npm ci, npm run build)")
    data = tmp_path_factory.mktemp("panel-rig-data")
    viser = {"SOFTARM_VISER_PORT": free_port()}
    proc, url, name = start_stack("run", data, TOKEN, "--rig", "testbed-pair", ports=viser, log=data / "run.log")
    yield url
    stop(proc, timeout_s=30.0)
    shm.segment_path(name).unlink(missing_ok=True)


@pytest.fixture(scope="module")
def page(server: str) -> Iterator[Page]:
    if not Path(CHROMIUM).exists():
        pytest.fail("Chromium missing: `make test` installs Debian's chromium")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        pg = browser.new_page(viewport={"width": 1280, "height": 800})
        pg.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
        pg.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
        pg.goto(f"{server}/?token={TOKEN}")
        yield pg
        pg.screenshot(path=ARTIFACTS / "rig-99-last.png")
        browser.close()
    assert errors == [], f"errors in the browser console: {errors}"


def state(server: str, joint: str = "first") -> dict:
    r = httpx.get(f"{server}/api/state?joint={joint}", headers={"Authorization": f"Bearer {TOKEN}"})
    r.raise_for_status()
    return r.json()


def test_the_joint_selector_addresses_the_chosen_joint(page: Page, server: str) -> None:
    expect(page.locator("#conn")).to_have_text("live", timeout=20_000)
    selector = page.locator("#joint")
    expect(page.locator("#joint-box")).to_be_visible()
    assert selector.locator("option").all_inner_texts() == ["first", "second"]
    latest_j = "window.softarm.store.latest.inertia_kgm2 ?? 0"  # float32 on the wire
    try:
        wait_for(lambda: abs(page.evaluate(latest_j) - 0.0085) < 1e-6, timeout_s=10)  # the first joint's samples
    except AssertionError:
        raise AssertionError(page.evaluate("JSON.stringify(window.softarm.store.latest)")) from None
    expect(page.locator("#setpoint")).to_contain_text("within ±1.608 rad")  # the first joint's limit
    selector.select_option("second")
    wait_for(lambda: abs(page.evaluate(latest_j) - 0.02) < 1e-6, timeout_s=10)  # the second's, streamed now
    expect(page.locator("#setpoint")).to_contain_text("within ±1.655 rad")  # and its own limit
    page.click("#lease-take")
    expect(page.locator("#lease-holder")).to_have_attribute("data-mine", "true")
    page.click("[data-mode='pi-mbpi']")
    expect(page.locator("#mode-applied")).to_contain_text("pi-mbpi applied at t =")
    page.fill("#sp-deg", "20")
    page.press("#sp-deg", "Enter")
    wait_for(lambda: abs(state(server, "second")["angle_rad"] - math.radians(20)) < 0.03, timeout_s=10)
    first = state(server)
    assert first["mode"] != "pi-mbpi" and first["joints"][0]["reference_rad"] == 0.0  # the first held as it was
    assert state(server, "second")["mode"] == "pi-mbpi"
    page.screenshot(path=ARTIFACTS / "rig-01-second-joint.png")  # its 3D scene: tests/backend/test_viewer_rig.py
