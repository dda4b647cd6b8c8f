"""Headless Chromium for the tests, driven over the DevTools protocol: open pages in tabs, run
JavaScript in them, take screenshots. Debian's chromium; a test without it skips, except under
CI (CI=true), where a missing browser fails: the browser tests must run there."""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from websockets.sync.client import ClientConnection, connect


def chromium() -> str:
    """The browser's path; skips the test without one (fails it under CI)."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        if os.environ.get("CI") == "true":
            pytest.fail("no Chromium under CI: .ci/run installs Debian's chromium, and these tests must run")
        pytest.skip("no Chromium on this machine (Debian package chromium)")
    return browser


class Tab:
    """One page in the browser."""

    def __init__(self, ws_url: str) -> None:
        self._stack = contextlib.ExitStack()
        self._ws: ClientConnection = self._stack.enter_context(
            connect(ws_url, max_size=None, open_timeout=30))
        self._ids = itertools.count(1)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        i = next(self._ids)
        self._ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = json.loads(self._ws.recv(timeout=60))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return dict(msg.get("result", {}))

    def evaluate(self, expression: str) -> Any:
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_loaded(self, url: str, timeout_s: float = 60.0) -> None:
        """Until the page at ``url`` (a whole address, or a part of one without a scheme) has
        loaded: a new tab is about:blank, and complete, before its page arrives."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            href = self.evaluate("location.href")
            if (href == url if "://" in url else url in href) and \
                    self.evaluate("document.readyState") == "complete":
                return
            time.sleep(0.05)
        raise AssertionError(f"the page {url} did not load in {timeout_s:g} s")

    def screenshot(self) -> NDArray[np.uint8]:
        """The visible page, RGB."""
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        return np.ascontiguousarray(image[:, :, ::-1])

    def close(self) -> None:
        self._stack.close()


class Browser:
    """A headless Chromium with its own profile, stopped on exit."""

    def __init__(self, width: int = 1400, height: int = 1000) -> None:
        browser = chromium()   # before the profile: a test that skips here leaves no folder behind
        self._profile = tempfile.TemporaryDirectory(prefix="station-chromium-", ignore_cleanup_errors=True)
        self._proc = subprocess.Popen(
            [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
             # Every tab a viewer in its own right: no throttling of tabs in the background.
             "--disable-background-timer-throttling", "--disable-renderer-backgrounding",
             "--disable-backgrounding-occluded-windows",
             "--remote-debugging-port=0", f"--user-data-dir={self._profile.name}",
             f"--window-size={width},{height}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = Path(self._profile.name) / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if time.monotonic() > deadline or self._proc.poll() is not None:
                raise RuntimeError("chromium did not start")
            time.sleep(0.05)
        self.port = int(port_file.read_text().split()[0])
        self.tabs: list[Tab] = []

    def open(self, url: str) -> Tab:
        request = urllib.request.Request(f"http://127.0.0.1:{self.port}/json/new?{url}", method="PUT")
        with urllib.request.urlopen(request, timeout=30) as r:
            target = json.load(r)
        tab = Tab(target["webSocketDebuggerUrl"])
        self.tabs.append(tab)
        return tab

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        for tab in self.tabs:
            tab.close()
        self._proc.terminate()
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
        self._profile.cleanup()
