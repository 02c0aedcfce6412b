"""The HTML report of ``stereovs reproduce`` opened in a real headless browser (Debian's
``chromium``, driven by ``playwright``): every image loads and the page logs no error.

A small report (two scenarios, one with the arm plant's extra figure) is generated for the
test; a page with a missing image and a script error checks that the same probe fails.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from playwright.sync_api import sync_playwright

from stereovs.cli.main import main

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]
SCENARIOS = ("fig3_4_euclidean", "robot_viper650_euclidean")


def _probe(pw, profile: Path, page_path: Path) -> dict:
    """Open ``page_path`` in a fresh profile: the images (src, naturalWidth), table rows, the
    console errors, uncaught page errors and failed requests."""
    ctx = pw.chromium.launch_persistent_context(str(profile), executable_path=CHROMIUM, headless=True, args=FLAGS)
    try:
        page = ctx.new_page()
        errors, failed = [], []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.on("requestfailed", lambda req: failed.append(req.url))
        page.goto(page_path.as_uri(), wait_until="load")
        images = page.evaluate("Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, i.naturalWidth])")
        rows = page.evaluate("document.querySelectorAll('table tr').length")
        return {"images": images, "rows": rows, "errors": errors, "failed": failed}
    finally:
        ctx.close()


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    _require_chromium()
    out = tmp_path_factory.mktemp("report") / "reproduce"
    argv = ["reproduce", "--out", str(out)] + [a for name in SCENARIOS for a in ("--only", name)]
    assert main(argv) == 0
    return out


def _require_chromium() -> None:
    """The browser is a system component: checked explicitly, named when missing, never skipped."""
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} not found: this test needs Debian's chromium; run make system-deps "
                    f"(or: sudo apt-get install -y --no-install-recommends chromium)")


def test_chromium_is_the_debian_one():
    _require_chromium()
    assert shutil.which("chromium") is not None


def test_every_image_of_the_report_loads_without_a_console_error(report, tmp_path):
    rows = json.loads((report / "results.json").read_text())
    expected = [f"{r['scenario']}/{fig}" for r in rows for fig in r["figures"]]
    assert "robot_viper650_euclidean/robot_joints.png" in expected  # the plant's own figure is in the report
    with sync_playwright() as pw:
        seen = _probe(pw, tmp_path / "profile", report / "index.html")
    assert [src for src, _, _ in seen["images"]] == expected
    bad = [(src, complete, width) for src, complete, width in seen["images"] if not complete or width <= 0]
    assert bad == [], bad
    assert seen["rows"] == 1 + len(SCENARIOS)  # header + one row per scenario
    assert seen["errors"] == [] and seen["failed"] == [], seen


def test_the_probe_sees_a_broken_image_and_a_script_error(tmp_path):
    page = tmp_path / "broken.html"
    page.write_text("<!doctype html><html><body><img src='missing.png'><script>undefined_name();</script></body></html>")
    with sync_playwright() as pw:
        seen = _probe(pw, tmp_path / "profile", page)
    assert seen["images"] == [["missing.png", True, 0]]
    assert any("undefined_name" in e for e in seen["errors"]), seen
    assert any(url.endswith("missing.png") for url in seen["failed"]), seen
