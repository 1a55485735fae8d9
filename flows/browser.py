"""Headless Chromium driven over the DevTools protocol: open a page, read its text, take screenshots.

Used by ``pilot view --screenshot`` (the docs' screenshots of the Rerun web viewer) and by the browser tests of
the viewer and the Prefect UI. Chromium is the system's (Debian's ``chromium``; ``PILOT_CHROMIUM`` names
another binary); nothing is downloaded. WebGL runs on SwiftShader, Chromium's software renderer, so no GPU is
needed.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from pilotcore.data.io import atomic_path
from pilotcore.errors import PilotcoreError

WINDOW = (1600, 1000)


def stop_group(process: subprocess.Popen[bytes]) -> None:
    """SIGTERM to a process started with ``start_new_session=True`` and its children, SIGKILL after 10 s."""
    try:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    except ProcessLookupError:
        pass  # already gone


def chromium_binary() -> str | None:
    """The Chromium to drive: ``PILOT_CHROMIUM``, else ``chromium`` or ``chromium-browser`` on PATH."""
    named = os.environ.get("PILOT_CHROMIUM")
    if named:
        if not Path(named).exists():
            raise PilotcoreError(f"PILOT_CHROMIUM: {named} does not exist")
        return named
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Browser:
    """One headless Chromium with one page, closed (and its profile folder removed) on exit."""

    def __init__(self, window: tuple[int, int] = WINDOW, timeout_s: float = 30.0) -> None:
        binary = chromium_binary()
        if binary is None:
            raise PilotcoreError("chromium: not found (apt-get install -y chromium, or set PILOT_CHROMIUM to a "
                                 "Chromium binary)")
        self._profile = Path(tempfile.mkdtemp(prefix="pilot-chromium-"))
        self._process = subprocess.Popen(
            [binary, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--no-first-run",
             "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--ignore-gpu-blocklist",
             f"--window-size={window[0]},{window[1]}", "--remote-debugging-port=0",
             f"--user-data-dir={self._profile}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self._ids = itertools.count(1)
        try:
            self._socket: ClientConnection = connect(self._browser_socket(timeout_s), max_size=None,
                                                     open_timeout=timeout_s)
            self._session = ""
            target = self.call("Target.createTarget", url="about:blank", newWindow=True, width=window[0],
                                   height=window[1])["targetId"]
            self._session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        except BaseException:
            self._stop()
            raise

    def _browser_socket(self, timeout_s: float) -> str:
        active = self._profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                raise PilotcoreError(f"chromium: exited with code {self._process.returncode} at start")
            if active.exists() and len(active.read_text().split()) == 2:
                port, path = active.read_text().split()
                return f"ws://127.0.0.1:{port}{path}"
            time.sleep(0.2)
        raise PilotcoreError(f"chromium: no DevTools endpoint within {timeout_s:g} s")

    def call(self, method: str, timeout_s: float = 60.0, **params: Any) -> dict[str, Any]:
        """One DevTools command on the page; events that arrive before its answer are dropped."""
        message_id = next(self._ids)
        message = {"id": message_id, "method": method, "params": params}
        try:
            self._socket.send(json.dumps(message | ({"sessionId": self._session} if self._session else {})))
            return self._answer(method, message_id, timeout_s)
        except (ConnectionClosed, TimeoutError) as error:
            raise PilotcoreError(f"chromium: {method}: no answer ({error or 'timed out'})") from None

    def _answer(self, method: str, message_id: int, timeout_s: float) -> dict[str, Any]:
        while True:
            reply = json.loads(self._socket.recv(timeout=timeout_s))
            if reply.get("id") == message_id:
                if "error" in reply:
                    raise PilotcoreError(f"chromium: {method}: {reply['error'].get('message', reply['error'])}")
                return dict(reply.get("result", {}))

    def open(self, url: str, timeout_s: float = 60.0) -> None:
        """Navigate and wait until the document has loaded."""
        self.call("Page.enable")
        navigation = self.call("Page.navigate", url=url)
        if navigation.get("errorText"):
            raise PilotcoreError(f"chromium: {url}: {navigation['errorText']}")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            time.sleep(0.3)
            try:
                state = self.call("Runtime.evaluate", expression="document.readyState", returnByValue=True)
            except PilotcoreError:
                continue  # between documents
            if state.get("result", {}).get("value") == "complete":
                return
        raise PilotcoreError(f"chromium: {url} did not load within {timeout_s:g} s")

    def text(self) -> str:
        """The page's visible text (``document.body.innerText``)."""
        result = self.call("Runtime.evaluate", expression="document.body ? document.body.innerText : ''",
                           returnByValue=True)
        return str(result.get("result", {}).get("value", ""))

    def screenshot(self, path: Path | None = None) -> bytes:
        """A PNG of the page as shown; written to ``path`` when given."""
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        if path is not None:
            with atomic_path(path) as tmp:
                tmp.write_bytes(png)
        return png

    def close(self) -> None:
        try:
            self._socket.close()
        finally:
            self._stop()

    def _stop(self) -> None:
        """Chromium and its renderer and GPU processes (one process group); then its profile folder."""
        stop_group(self._process)
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()


def page_screenshot(url: str, out: Path, wait_text: str = "", timeout_s: float = 90.0) -> str:
    """A PNG of ``url`` once its text holds ``wait_text``; the page's text."""
    with Browser() as browser:
        browser.open(url)
        deadline = time.monotonic() + timeout_s
        while wait_text not in browser.text():
            if time.monotonic() > deadline:
                raise PilotcoreError(f"{url}: {wait_text!r} not on the page within {timeout_s:g} s")
            time.sleep(1.0)
        browser.call("Runtime.evaluate", expression="[...document.querySelectorAll('button')]"
                     ".filter(b => b.innerText.trim() === 'Skip').forEach(b => b.click())")  # Prefect's sign-up prompt
        time.sleep(2.0)
        browser.screenshot(out)
        return browser.text()


if __name__ == "__main__":  # python -m flows.browser URL OUT.png [TEXT]: a page's screenshot (the docs' Prefect UI)
    import sys

    if len(sys.argv) not in (3, 4):
        sys.exit("usage: python -m flows.browser URL OUT.png [TEXT]")
    try:
        page_screenshot(sys.argv[1], Path(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else "")
    except PilotcoreError as error:
        sys.exit(f"error: {error}")
    print(f"wrote {sys.argv[2]}")
