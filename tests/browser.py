"""A headless chromium driven through chromedriver's W3C WebDriver protocol (plain HTTP JSON,
stdlib only): load a page, run a script, and move, press and release a real mouse pointer
(the page sees trusted mousedown / mousemove / mouseup events, as from a person).

Debian's ``chromium`` and ``chromium-driver`` packages (``.ci/install-system-deps``).
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import time
import urllib.error
import urllib.request
from typing import Any

CHROMIUM = (
    shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
)
CHROMEDRIVER = shutil.which("chromedriver")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Browser:
    """One chromedriver process and one headless chromium session (a context manager)."""

    def __init__(self, width: int = 1600, height: int = 1400) -> None:
        assert CHROMIUM and CHROMEDRIVER, "chromium and chromedriver (.ci/install-system-deps)"
        self.port = free_port()
        self.driver = subprocess.Popen(
            [CHROMEDRIVER, f"--port={self.port}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self.base = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        while True:  # chromedriver answers /status once it listens
            try:
                self._call("GET", "/status")
                break
            except OSError:
                assert time.monotonic() < deadline, "chromedriver did not start"
                assert self.driver.poll() is None, "chromedriver exited"
                time.sleep(0.1)
        args = ["--headless", "--no-sandbox", "--disable-gpu", f"--window-size={width},{height}"]
        caps = {"browserName": "chrome",
                "goog:chromeOptions": {"binary": CHROMIUM, "args": args}}  # fmt: skip
        self.session = self._call("POST", "/session", {"capabilities": {"alwaysMatch": caps}})[
            "sessionId"
        ]

    def _call(self, method: str, path: str, body: Any = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(
            self.base + path, data=data, method=method,
            headers={"Content-Type": "application/json"},
        )  # fmt: skip
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return json.loads(r.read())["value"]
        except urllib.error.HTTPError as e:
            raise AssertionError(f"webdriver {method} {path}: {e.read()[:500]!r}") from None

    def _session(self, method: str, path: str, body: Any = None) -> Any:
        return self._call(method, f"/session/{self.session}{path}", body)

    def get(self, url: str) -> None:
        self._session("POST", "/url", {"url": url})

    def run(self, script: str, *args: Any) -> Any:
        """The value of ``script`` (a function body: ``return ...``) in the page."""
        return self._session("POST", "/execute/sync", {"script": script, "args": list(args)})

    def wait(self, script: str, timeout: float = 60.0) -> Any:
        """Poll ``script`` until it returns something true; that value."""
        deadline = time.monotonic() + timeout
        while not (value := self.run(script)):
            assert time.monotonic() < deadline, f"timed out waiting for: {script}"
            time.sleep(0.1)
        return value

    def mouse(self, *steps: tuple[str, float, float]) -> None:
        """Real pointer input: ``("move"|"down"|"up", x, y)`` in viewport pixels."""
        actions: list[dict[str, Any]] = []
        for kind, x, y in steps:
            actions.append({"type": "pointerMove", "x": round(x), "y": round(y),
                            "origin": "viewport", "duration": 50})  # fmt: skip
            if kind != "move":
                actions.append({"type": f"pointer{kind.title()}", "button": 0})
        self._session("POST", "/actions", {"actions": [
            {"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"},
             "actions": actions}]})  # fmt: skip
        self._session("DELETE", "/actions")

    def drag(self, start: tuple[float, float], end: tuple[float, float]) -> None:
        """Press at ``start``, move half way and to ``end``, release there."""
        mid = ((start[0] + end[0]) / 2, (start[1] + end[1]) / 2)
        self.mouse(("down", *start), ("move", *mid), ("move", *end), ("up", *end))

    def click(self, selector: str) -> None:
        """Press and release the mouse on the middle of the element ``selector``."""
        x, y = self.run(
            "const r=document.querySelector(arguments[0]).getBoundingClientRect();"
            "return [r.left+r.width/2, r.top+r.height/2]",
            selector,
        )
        self.mouse(("down", x, y), ("up", x, y))

    def close(self) -> None:
        try:
            self._session("DELETE", "")
        finally:
            self.driver.terminate()
            try:
                self.driver.wait(30)
            finally:
                self.driver.kill()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
