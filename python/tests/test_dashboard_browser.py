"""The dashboard in a real browser (headless Chromium over the DevTools protocol) against a real
`coalition serve`: log in, pick two finished runs in the list, open their comparison, check the
overlaid series, then the latest evaluation's path view. Screenshots go to target/browser/.

Chromium is Debian's `chromium` (`.ci/run` installs it); without it the test is skipped, except
under CI, where that is a failure.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

import coalition
from conftest import REPO, small_quick_spec

SHOTS = REPO / "target" / "browser"


def chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (.ci/run installs Debian's chromium)")
        pytest.skip("chromium is not installed")
    return found


class Browser:
    """One headless Chromium page driven over the DevTools protocol."""

    def __init__(self, binary: str, profile: Path) -> None:
        import websocket  # websocket-client

        self.proc = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--remote-debugging-port=0", f"--user-data-dir={profile}",
             "--window-size=1280,1000", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.exists() and port_file.read_text().strip()):
            assert time.monotonic() < deadline, "chromium did not open its DevTools port"
            time.sleep(0.1)
        port = port_file.read_text().split()[0]
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
        url = next(p for p in pages if p["type"] == "page")["webSocketDebuggerUrl"]
        self.ws = websocket.create_connection(url, timeout=60, suppress_origin=True)
        self.next_id, self.events = 0, []
        self.call("Page.enable")

    def call(self, method: str, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                assert "error" not in msg, msg
                return msg["result"]
            self.events.append(msg.get("method"))

    def wait_load(self) -> None:
        while "Page.loadEventFired" not in self.events:
            self.events.append(json.loads(self.ws.recv()).get("method"))
        self.events.clear()

    def eval(self, js: str):
        result = self.call("Runtime.evaluate", expression=js, returnByValue=True)
        assert "exceptionDetails" not in result, result
        return result["result"].get("value")

    def goto(self, url: str) -> None:
        self.events.clear()
        self.call("Page.navigate", url=url)
        self.wait_load()

    def act_and_wait(self, js: str) -> None:
        """Runs `js`, which navigates (a form submit), and waits for the next page."""
        self.events.clear()
        self.eval(js)
        self.wait_load()

    def screenshot(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        shot = self.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
        path.write_bytes(base64.b64decode(shot["data"]))

    def close(self) -> None:
        self.ws.close()
        self.proc.terminate()
        self.proc.wait(timeout=30)


def test_a_researcher_compares_two_runs_and_sees_the_path(server, tmp_path):
    binary = chromium()
    address, http, key = server
    with coalition.Client(address, key) as c:
        # Six iterations each, so every curve has a few points to overlay.
        slow = small_quick_spec("lr-spec")
        fast = small_quick_spec("lr-5e-4")
        fast["ppo"]["learning_rate"] = 5e-4
        for spec in (slow, fast):
            spec["budget_env_steps"] = 6 * 16 * 256
        runs = [c.submit(slow), c.submit(fast)]
        for e in runs:
            assert coalition.state_name(c.wait(e.id)) == "succeeded"
    ids = [e.id for e in runs]

    b = Browser(binary, tmp_path / "profile")
    try:
        base = f"http://{http}"
        b.goto(f"{base}/login")
        b.act_and_wait(
            f"document.querySelector('input[name=key]').value = {json.dumps(key)};"
            "document.querySelector('form').submit()"
        )
        assert b.eval("location.pathname") == "/"
        # Pick both runs in the list and submit the list's comparison form.
        for i in ids:
            assert b.eval(f"!!document.querySelector('input[name=ids][value=\"{i}\"]')"), i
            b.eval(f"document.querySelector('input[name=ids][value=\"{i}\"]').checked = true")
        b.act_and_wait("document.querySelector('form[action=\"/compare\"] button').click()")
        assert b.eval("location.pathname") == "/compare"
        labels = b.eval(
            "[...document.querySelectorAll('polyline.series')].map(p => p.dataset.label)"
        )
        for e in runs:
            drawn = [label for label in labels if label == f"{e.name} ({e.id})"]
            assert len(drawn) >= 3, (e.id, labels)
        charts = b.eval("document.querySelectorAll('.charts svg').length")
        assert charts >= 3
        differ = b.eval(
            "[...document.querySelectorAll('tr.diff td:first-child')].map(td => td.textContent)"
        )
        assert "ppo.learning_rate" in differ and "name" in differ, differ
        # Both runs' latest evaluation paths, loaded under the CSP.
        widths = b.eval(
            "[...document.querySelectorAll('figure img[src$=\"eval.svg\"]')].map(i => i.naturalWidth)"
        )
        assert len(widths) == 2 and min(widths) > 0, widths
        b.screenshot(SHOTS / "compare.png")

        # The experiment page shows the latest evaluation's path; the picture itself holds
        # the layout's racks, the UGV path and the UAV's altitude along its path.
        b.goto(f"{base}/experiments/{ids[1]}")
        assert b.eval("document.querySelector('img[src$=\"eval.svg\"]').naturalWidth") > 0
        b.goto(f"{base}/experiments/{ids[1]}/eval.svg")
        assert b.eval("document.querySelectorAll('rect.rack').length") > 0
        assert b.eval("document.querySelectorAll('polyline.ugv-path').length") == 1
        assert b.eval("document.querySelectorAll('g.side-view line.docked, g.side-view line.airborne').length") > 10
        assert b.eval("!!document.querySelector('g.scale-bar')")
        b.screenshot(SHOTS / "path.png")
    finally:
        b.close()
