"""A page on another origin, open in the same browser as the studio, cannot reach any of its doors,
even knowing the page's key; the studio's own page still teaches."""

import functools
import http.server
import threading
import time

from helpers import free_port, wait_until

FOREIGN_PAGE = """<!doctype html><html><body><script>
window.results = {};
const doors = __DOORS__;
for (const [name, url, protocols] of doors) {
  const ws = protocols ? new WebSocket(url, protocols) : new WebSocket(url);
  ws.onopen = () => {
    window.results[name] = "open";
    ws.send(JSON.stringify({type: "press", control: "ArrowRight", source: "keyboard"}));
  };
  ws.onerror = () => { if (!window.results[name]) window.results[name] = "refused"; };
}
fetch(__STATUS__).then(r => r.text()).then(t => { window.results.status = "read"; })
  .catch(() => { window.results.status = "refused"; });
</script></body></html>"""


def _received_with_h(session):
    return [step for step, h, _ in list(session.learner.received) if any(h)]


def test_a_page_on_another_origin_reaches_no_door(make_server, open_page, browser_context, tmp_path):
    import json

    server = make_server()
    key = server.page_token
    doors = [
        ["browser", f"ws://127.0.0.1:{server.api_port}/ws/browser?client=tab-evil&token={key}", None],
        ["frames", f"ws://127.0.0.1:{server.api_port}/ws/frames?token={key}", None],
        ["teacher", f"ws://127.0.0.1:{server.api_port}/ws/teacher?client=evil", None],
        ["viser", f"ws://127.0.0.1:{server.port}/", ["viser-v1.1.1"]],
    ]
    status = json.dumps(f"http://127.0.0.1:{server.api_port}/api/sessions?token={key}")
    (tmp_path / "index.html").write_text(FOREIGN_PAGE.replace("__DOORS__", json.dumps(doors)).replace("__STATUS__", status))
    port = free_port()
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    foreign = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
    threading.Thread(target=foreign.serve_forever, daemon=True).start()
    page = browser_context.new_page()
    try:
        session = server.session
        before = _received_with_h(session)
        page.goto(f"http://127.0.0.1:{port}/index.html")
        page.wait_for_function("Object.keys(window.results).length === 5", timeout=20_000)
        results = page.evaluate("window.results")
        assert results == {"browser": "refused", "frames": "refused", "teacher": "refused", "viser": "refused", "status": "refused"}, (
            results
        )
        time.sleep(0.5)
        assert session.channel.held() == [] and _received_with_h(session) == before
        assert "tab-evil" not in (session.folder / "events.jsonl").read_text()
    finally:
        page.close()
        foreign.shutdown()
    # the studio's own page, beside it, still teaches
    own = open_page(server)
    own.keyboard.down("ArrowRight")
    assert wait_until(lambda: len(_received_with_h(session)) > len(before) + 5, 10)
    own.keyboard.up("ArrowRight")
