"""Screenshot of the studio's take timeline for docs/studio.md: docs/images/studio_timeline.png, a bundled take opened
at its worst frame with a range pinned, in headless Debian chromium against a real daemon and refinement service that
``onmodel studio`` starts on private endpoints.

    python scripts/timeline_screenshot.py [--out docs/images]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.viewer.studio.launch import start_child  # noqa: E402

CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
WAIT_MS = 120_000


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "images")
    args = parser.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix="omshot", dir="/tmp"))
    eps = {role: f"ipc://{folder}/{role}" for role in ("control", "input", "output", "refine")}
    proc, url = start_child(["--port", "0", "--db", str(folder / "bm.sqlite"),
                             *[a for role, ep in eps.items() for a in (f"--{role}", ep)]],
                            dict(os.environ, XDG_RUNTIME_DIR=str(folder), XDG_DATA_HOME=str(folder)))
    out = args.out / "studio_timeline.png"
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
            page.set_default_timeout(WAIT_MS)
            page.goto(url)
            page.wait_for_function("() => window.studio && window.studio.state.connected && window.studio.faces")
            page.fill("#tl-take", bundled_takes()[0].stem)
            page.click("#tl-open-form button[type=submit]")
            page.wait_for_function("() => window.studio.timeline.shown && window.studio.timeline.faces")
            worst = int(page.evaluate("window.studio.timeline.take.worst[0].frame"))
            page.select_option("#tl-pin-name", "jawOpen")
            page.fill("#tl-first", str(max(0, worst - 60)))
            page.fill("#tl-last", str(worst + 60))
            page.fill("#tl-pin-value", "0.3")
            page.click("#tl-pin")
            page.wait_for_function("() => window.studio.timeline.take.fixes.length === 1")
            page.click(f"#tl-worst button[data-frame='{worst}']")
            page.wait_for_function(f"() => window.studio.timeline.shown && window.studio.timeline.shown.frame === "
                                   f"{worst}")
            page.wait_for_function("() => new Promise((done) => requestAnimationFrame(() => "
                                   "requestAnimationFrame(done)))")
            page.locator("#timeline-pane").screenshot(path=str(out))
            browser.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        shutil.rmtree(folder, ignore_errors=True)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
