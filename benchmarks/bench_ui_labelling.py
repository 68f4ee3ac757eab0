"""Label N pairs of a run in ``mapl ui`` with the keyboard, in headless Chromium, and time the page's share.

    python benchmarks/bench_ui_labelling.py RUN_DIR --pairs 20 --look 0

For each pair: wait until both clips play (or show why they cannot), wait ``--look`` seconds (a person watching),
press 1, 2 and e for the three objectives, and wait for the next pair to open. Prints the seconds the page made
the labeller wait per pair (clips not yet playing) and in all, and checks the labels in SQLite. Needs
/usr/bin/chromium and playwright. The labels are written as ``human:bench`` into RUN_DIR's store.
"""

from __future__ import annotations

import argparse
import json
import re
import sqlite3
import statistics
import subprocess
import sys
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]  # fmt: skip
CLIPS_READY = (
    "() => { const v = [...document.querySelectorAll('#clips video')];"
    " return document.querySelectorAll('#clips .clip-error').length > 0 ||"
    " (v.length === 2 && v.every(x => x.readyState >= 2 && x.currentTime > 0)); }"
)


def main() -> None:
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--look", type=float, default=0.0, help="seconds spent looking at each pair")
    args = parser.parse_args()
    cmd = [sys.executable, "-m", "mapl.cli", "ui", str(args.run_dir), "--port", "0", "--who", "bench"]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    waits, per_pair = [], []
    try:
        url = re.search(r"http://127\.0\.0\.1:\d+/", server.stdout.readline()).group(0)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(url)
            page.wait_for_selector("body[data-ready='1']")
            page.select_option("#f-agreement", "unlabelled")
            page.locator("#pair-list li").first.click()
            page.wait_for_selector("#pair:not([hidden])")
            start = time.perf_counter()
            for _ in range(args.pairs):
                t0 = time.perf_counter()
                title = page.locator("#pair-title").text_content()
                page.wait_for_function(CLIPS_READY, timeout=120_000)
                waits.append(time.perf_counter() - t0)
                time.sleep(args.look)
                page.locator("#f-search").blur()
                for key in ("1", "2", "e"):
                    page.keyboard.press(key)
                page.wait_for_function(  # the next pair opened, or none is left unlabelled
                    f"() => document.querySelector('#pair-title').textContent !== {title!r} ||"
                    " document.querySelectorAll('#pair-list li').length === 0"
                )
                per_pair.append(time.perf_counter() - t0)
            total = time.perf_counter() - start
            browser.close()
    finally:
        server.terminate()
        server.wait(timeout=10)
    with sqlite3.connect(args.run_dir / "labels.sqlite") as con:
        stored = con.execute("SELECT count(*) FROM labels WHERE model = 'human:bench'").fetchone()[0]
    print(json.dumps({
        "pairs": args.pairs, "look_s": args.look, "total_s": round(total, 1),
        "clip_wait_median_s": round(statistics.median(waits), 2), "clip_wait_total_s": round(sum(waits), 1),
        "per_pair_median_s": round(statistics.median(per_pair), 2), "labels_stored": stored,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
