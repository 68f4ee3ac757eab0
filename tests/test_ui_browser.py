"""mapl ui in a real browser: headless Chromium (Debian's package) driven by Playwright's Python API.

Starts ``mapl ui`` on a small run, clicks through a pair, labels it with the keyboard, checks the label in
SQLite, and checks that a reply holding ``<script>`` and ``onerror=`` shows as text and runs nothing.
Also writes the screenshot used by docs/ui.md when ``MAPL_UI_SCREENSHOT`` names a file.
"""

from __future__ import annotations

import os
import re
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from .test_ui import HOSTILE, make_run

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]  # fmt: skip

CLIPS_PLAYING = (
    "() => { const v = [...document.querySelectorAll('#clips video')];"
    " return v.length === 2 && v.every(x => x.readyState >= 2 && x.videoWidth === 320 && x.currentTime > 0); }"
)

if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")


@pytest.fixture
def ui(tmp_path):
    info = make_run(tmp_path)
    cmd = [sys.executable, "-m", "mapl.cli", "ui", str(tmp_path), "--port", "0", "--who", "tester"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()
        match = re.search(r"http://127\.0\.0\.1:\d+/", line)
        assert match, line + proc.stdout.read() if proc.poll() is not None else line
        yield {**info, "url": match.group(0), "dir": tmp_path}
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_label_a_pair_with_the_keyboard(ui):
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(ui["url"])
            page.wait_for_selector("body[data-ready='1']", timeout=10_000)
            assert page.locator("#pair-list li").count() == len(ui["pair_ids"])
            split = page.locator("#pair-list li .flag", has_text="split").count()
            page.select_option("#f-agreement", "split")
            assert page.locator("#pair-list li").count() == split
            page.select_option("#f-agreement", "")
            page.fill("#f-search", "no such teacher")
            assert page.locator("#pair-list li").count() == 0
            page.fill("#f-search", "")

            page.locator("#pair-list li").first.click()
            page.wait_for_selector("#pair:not([hidden]) .reply-text")
            # the hostile reply is shown as text and nothing in it ran
            texts = page.locator(".reply-text").all_text_contents()
            assert any(t.startswith(HOSTILE) for t in texts)
            assert page.locator("#prompts script, #prompts img").count() == 0
            assert page.evaluate("typeof window.pwned") == "undefined"
            assert page.locator("#plots svg").count() == 6
            # both clips decode and play in the browser (rendered by the server from the stored joint states)
            page.wait_for_function(CLIPS_PLAYING, timeout=60_000)
            assert page.locator("#clips .clip-error").count() == 0

            page.locator("#f-search").blur()
            # typed at once: keys wait for the label before them, so each goes to its own objective
            page.keyboard.press("1")  # first objective (alphabetical: smoothness): first better
            page.keyboard.press("e")  # stability: equal
            page.keyboard.press("s")  # velocity: skipped, then the next pair opens
            page.wait_for_selector(f"#pair-title:has-text('Pair {int(ui['pair_ids'][1])}:')")
            if os.environ.get("MAPL_UI_SCREENSHOT"):
                page.locator("#pair-list li").first.click()
                page.wait_for_selector("#objective-steps span.done")
                page.wait_for_function(CLIPS_PLAYING, timeout=60_000)
                page.screenshot(path=os.environ["MAPL_UI_SCREENSHOT"])

            page.locator("#tab-agreement").click()
            page.wait_for_selector("#agreement h3")
            assert page.locator("#agreement").is_visible() and not page.locator("#pairs-view").is_visible()
            assert "human:tester" in page.locator("#agreement").text_content()
            assert page.evaluate("typeof window.pwned") == "undefined" and not errors
        finally:
            browser.close()
    with sqlite3.connect(ui["dir"] / "labels.sqlite") as con:
        rows = con.execute(
            "SELECT pair_id, objective, label, model FROM labels WHERE teacher = 'human' ORDER BY objective"
        ).fetchall()
    first = int(ui["pair_ids"][0])
    assert rows == [(first, "smoothness", 0.0, "human:tester"), (first, "stability", 0.5, "human:tester")]
