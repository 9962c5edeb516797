"""A real studio server and a real headless Chromium (Debian's, driven by Playwright)."""

import os
import shutil
import tempfile

import pytest
from helpers import CHROMIUM, CHROMIUM_FLAGS, free_port

from studio.core.config import serve_config
from studio.runs.serve import StudioServer


@pytest.fixture(scope="session")
def browser_context():
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="studio-chromium-")
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS, viewport={"width": 1600, "height": 1000}
        )
        yield context
        context.close()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def make_server(tmp_path):
    servers = []

    def make(**values):
        values.setdefault("episode_steps", 60)
        config = serve_config(sessions_dir=str(tmp_path / "sessions"), **values)
        server = StudioServer(config, port=free_port(), api_port=free_port()).start()
        servers.append(server)
        return server

    yield make
    for server in servers:
        server.stop()


@pytest.fixture
def open_page(browser_context):
    pages = []

    def open_(server):
        page = browser_context.new_page()
        pages.append(page)
        page.goto(server.url)
        page.wait_for_function(
            "window.__studio && window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0", timeout=30_000
        )
        return page

    yield open_
    for page in pages:
        page.close()
