"""Make docs/studio.png: the studio page after a short teaching session (a real server, a real
headless Chromium; a few held arrow keys, a few short episodes so the curves have points).

    python docs/screenshot.py [--seconds 90] [--out docs/studio.png] [--guide]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=90.0)
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--method", default="dcoach")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "studio.png")
    parser.add_argument("--guide", action="store_true", help="keep the first-time guide open in the picture")
    args = parser.parse_args()

    from helpers import CHROMIUM, CHROMIUM_FLAGS, free_port
    from playwright.sync_api import sync_playwright

    from studio.core.config import serve_config
    from studio.runs.serve import StudioServer

    config = serve_config(env=args.env, method=args.method, sessions_dir=tempfile.mkdtemp(), episode_steps=100)
    with StudioServer(config, port=free_port(), api_port=free_port()) as server, sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            tempfile.mkdtemp(), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS, viewport={"width": 1600, "height": 1000}
        )
        page = context.new_page()
        page.goto(server.url)
        page.wait_for_function("window.__studio && window.__studio.connected", timeout=60_000)
        if not args.guide:
            page.get_by_role("button", name="Got it").click()
        started = time.monotonic()
        while time.monotonic() - started < args.seconds:
            page.keyboard.down("ArrowRight")
            page.wait_for_timeout(600)
            page.keyboard.up("ArrowRight")
            page.wait_for_timeout(1400)
        page.evaluate("document.querySelectorAll('.mantine-Notification-root button').forEach(b => b.click())")
        page.wait_for_timeout(500)
        page.screenshot(path=str(args.out))
        context.close()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
