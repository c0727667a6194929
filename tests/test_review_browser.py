"""The review page end to end in headless chromium: render it for two samples, review with keys and clicks,
save the overrides, feed them to relabel-parts and check the manifest changed as the reviewer said."""

from __future__ import annotations

import json
import math
import os
import shutil
import threading
from pathlib import Path

import pytest

from opdsynth.assets.relabel import relabel_parts
from opdsynth.inspect.review import OVERRIDES_NAME, make_review_server, write_review_page

pytestmark = [pytest.mark.browser, pytest.mark.render]
CHROMIUM = Path(os.environ.get("OPDSYNTH_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parents[1] / "out" / "test-artifacts"


@pytest.fixture(scope="module")
def browser():
    why = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        why = f"playwright is not installed ({e})"
    if why is None and not CHROMIUM.is_file():
        why = f"no chromium at {CHROMIUM} (scripts/setup_system.sh installs it; OPDSYNTH_CHROMIUM overrides)"
    if why:
        if os.environ.get("CI"):
            pytest.fail(f"CI=true and the browser test cannot run: {why}")
        pytest.skip(why)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def reviewed(require_renderer, samples_root, tmp_path_factory):
    root = tmp_path_factory.mktemp("review_root")
    for i in (40147, 7179):
        (root / str(i)).symlink_to(samples_root / str(i), target_is_directory=True)
    manifest = relabel_parts(root)
    page = write_review_page(manifest, tmp_path_factory.mktemp("review"))
    return {"root": root, "manifest": manifest, "page": page}


def _open(browser, url: str):
    context = browser.new_context(viewport={"width": 1500, "height": 1000}, accept_downloads=True)
    page = context.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_selector(".card")
    return context, page, errors


def test_review_with_keys_and_clicks_then_relabel(browser, reviewed, tmp_path):
    page_path = reviewed["page"]
    assert page_path.name == "review.html" and "data:image/jpeg;base64," in page_path.read_text()
    context, page, errors = _open(browser, page_path.as_uri())
    assert page.inner_text("#obj-title").startswith("7179")
    links = [c.get_attribute("data-link") for c in page.query_selector_all(".card")]
    assert links == ["link_3", "link_4", "link_0", "link_1", "link_2"]  # openable parts, then excluded links
    assert len(page.query_selector_all(".card .frame img")) == 5 * 5

    page.keyboard.press("r")  # reject the focused part: the first door
    page.keyboard.press("Tab")
    page.keyboard.press("Tab")  # the excluded tray link_0 ...
    page.keyboard.press("1")  # ... becomes a drawer
    page.keyboard.press("j")  # next object
    assert page.inner_text("#obj-title").startswith("40147")
    page.click('.card[data-link="link_1"] button[data-label="lid"]')  # the drawer becomes a lid
    page.fill('.card[data-link="link_1"] input.note', "checked by the test")
    page.keyboard.press("Enter")
    page.click('.card[data-link="link_0"] .frame:last-child')  # the door's closed state is its far end
    page.keyboard.press("k")
    page.keyboard.press("j")  # the choices survive leaving and coming back
    assert "closed" in page.get_attribute('.card[data-link="link_0"] .frame:last-child', "class")

    with page.expect_download() as info:
        page.keyboard.press("s")
    saved = tmp_path / "overrides.json"
    info.value.save_as(saved)
    from_box = json.loads(page.input_value("#overrides"))
    assert json.loads(saved.read_text()) == from_box
    assert "saved overrides.json" in page.inner_text("#status")

    shot = tmp_path / "review_page.png"
    page.screenshot(path=str(shot), full_page=False)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(shot, ARTIFACTS / "review_page.png")
    context.close()
    assert not errors, errors

    by = {(d["model_id"], d["link"], d["action"]): d for d in from_box["decisions"]}
    assert set(by) == {
        (7179, "link_3", "reject"),
        (7179, "link_0", "accept"),
        (40147, "link_1", "relabel"),
        (40147, "link_0", "accept"),
        (40147, "link_0", "set_closed"),
    }
    assert by[(7179, "link_0", "accept")]["label"] == "drawer"
    assert by[(40147, "link_1", "relabel")]["label"] == "lid"
    assert by[(40147, "link_1", "relabel")]["note"] == "checked by the test"

    m = relabel_parts(reviewed["root"], overrides_path=saved)
    oven, cabinet = m.object(7179), m.object(40147)
    assert {p.link: p.label for p in oven.parts} == {"link_0": "drawer", "link_4": "door"}
    assert any(e.link == "link_3" and "rejected by reviewer" in e.reason for e in oven.excluded)
    assert {p.link: p.label for p in cabinet.parts} == {"link_0": "door", "link_1": "lid"}
    door = next(p for p in cabinet.parts if p.link == "link_0")
    assert door.closed_value == pytest.approx(math.pi / 2) and door.open_value == pytest.approx(0.0)
    before = reviewed["manifest"].object(40147)
    assert next(p for p in before.parts if p.link == "link_0").closed_value == 0.0


def test_served_page_writes_the_overrides_beside_it(browser, reviewed):
    review_dir = reviewed["page"].parent
    (review_dir / OVERRIDES_NAME).unlink(missing_ok=True)
    server = make_review_server(review_dir, port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/review.html"
        context, page, errors = _open(browser, url)
        page.keyboard.press("r")
        with page.expect_download():
            page.keyboard.press("s")
        page.wait_for_function("document.getElementById('status').textContent.includes('written beside')")
        context.close()
    finally:
        server.shutdown()
        server.server_close()
    assert not errors, errors
    written = json.loads((review_dir / OVERRIDES_NAME).read_text())
    assert written["decisions"] == [{"model_id": 7179, "link": "link_3", "action": "reject", "note": ""}]
