"""Headless Chromium for the tests, driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``:
commands in on the child's fd 3, replies and events out on its fd 4, NUL-terminated JSON), with the standard
library only. ``visit`` opens a page and returns every URL the page requested (``Network.requestWillBeSent``,
sent for a request even when it then fails), the JavaScript exceptions it threw and the value of an expression
evaluated in it once a readiness expression holds.

Host names resolve to nothing (``--host-resolver-rules``), so a page that refers to the network still makes
no connection: its requests are seen and fail at once. Background services (sync, component updates, field
trials) are off; the browser's own requests would not appear among the page's anyway."""

from __future__ import annotations

import fcntl
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

LOCAL_SCHEMES = ("data:", "file:", "blob:", "about:", "chrome:", "chrome-error:", "devtools:")


def chromium() -> str | None:
    """The Chromium binary (Debian's package: /usr/bin/chromium), or None."""
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None


@dataclass
class Visit:
    """What a page did: ``requests`` (every URL requested), ``exceptions`` (uncaught JavaScript errors),
    ``value`` (the expression's value), ``ready`` (the readiness expression held before the timeout)."""

    requests: list[str] = field(default_factory=list)
    exceptions: list[str] = field(default_factory=list)
    value: Any = None
    ready: bool = False

    @property
    def network(self) -> list[str]:
        """The requests that would leave the machine: any scheme but data:, file:, blob:, about: ..."""
        return [url for url in self.requests if not url.startswith(LOCAL_SCHEMES)]


class _Pipe:
    def __init__(self, send_fd: int, receive_fd: int) -> None:
        self.send_fd, self.receive_fd = send_fd, receive_fd
        self.buffer = b""
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> int:
        self.next_id += 1
        message: dict[str, Any] = {"id": self.next_id, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        os.write(self.send_fd, json.dumps(message).encode() + b"\0")
        return self.next_id

    def receive(self, deadline: float) -> dict[str, Any] | None:
        while b"\0" not in self.buffer:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.receive_fd], [], [], left)[0]:
                return None
            chunk = os.read(self.receive_fd, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed its DevTools pipe")
            self.buffer += chunk
        message, self.buffer = self.buffer.split(b"\0", 1)
        return json.loads(message)

    def call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None,
             timeout: float = 30.0) -> dict[str, Any]:
        """Send a command and wait for its reply (events meanwhile go to ``events``)."""
        wanted = self.send(method, params, session)
        deadline = time.monotonic() + timeout
        while True:
            message = self.receive(deadline)
            if message is None:
                raise TimeoutError(f"chromium did not answer {method} within {timeout} s")
            if message.get("id") == wanted:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (message := self.receive(deadline)) is not None:
            self.events.append(message)


def visit(page: str | Path, expression: str, ready: str = "document.readyState === 'complete'",
          timeout: float = 60.0, settle: float = 0.5) -> Visit:
    """Open ``page`` (a file path or a URL) in headless Chromium, wait until ``ready`` (a JavaScript expression)
    is true or ``timeout`` s pass, let it ``settle`` s more, then evaluate ``expression`` (JSON-serialisable)."""
    binary = chromium()
    if binary is None:
        raise FileNotFoundError("chromium is not installed")
    url = page if isinstance(page, str) and ":" in page.split("/", 1)[0] else Path(page).resolve().as_uri()
    command_read, command_write = os.pipe()
    reply_read, reply_write = os.pipe()

    def to_fds_3_and_4() -> None:  # in the child: the protocol's descriptors, inheritable
        high = [fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (command_read, reply_write)]  # either may be 3 or 4
        for fd, wanted in zip(high, (3, 4), strict=True):
            os.dup2(fd, wanted)
            os.set_inheritable(wanted, True)

    with tempfile.TemporaryDirectory(prefix="wbc-chromium-") as profile:
        args = [binary, "--headless", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe",
                f"--user-data-dir={profile}", "--no-first-run", "--no-default-browser-check",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-extensions", "--disable-default-apps", "--disable-field-trial-config",
                "--metrics-recording-only", "--mute-audio", "--host-resolver-rules=MAP * ~NOTFOUND", "about:blank"]
        process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, close_fds=False, preexec_fn=to_fds_3_and_4)
        os.close(command_read)
        os.close(reply_write)
        pipe = _Pipe(command_write, reply_read)
        out = Visit()
        try:
            target = pipe.call("Target.createTarget", {"url": "about:blank"}, timeout=timeout)["targetId"]
            session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Network.enable", "Page.enable", "Runtime.enable"):
                pipe.call(domain, session=session)
            pipe.call("Page.navigate", {"url": url}, session=session, timeout=timeout)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                check = pipe.call("Runtime.evaluate", {"expression": f"Boolean({ready})", "returnByValue": True},
                                  session=session, timeout=timeout)
                if check.get("result", {}).get("value") is True:
                    out.ready = True
                    break
                pipe.pump(0.2)
            pipe.pump(settle)
            result = pipe.call("Runtime.evaluate", {"expression": f"JSON.stringify({expression})",
                                                    "returnByValue": True}, session=session, timeout=timeout)
            text = result.get("result", {}).get("value")
            out.value = json.loads(text) if isinstance(text, str) else None
            pipe.pump(0.1)
            try:
                pipe.call("Browser.close", timeout=5.0)
            except (TimeoutError, RuntimeError):
                pass
        finally:
            os.close(command_write)
            os.close(reply_read)
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for event in pipe.events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Network.requestWillBeSent":
                out.requests.append(params["request"]["url"])
            elif method == "Runtime.exceptionThrown":
                details = params.get("exceptionDetails", {})
                out.exceptions.append(details.get("exception", {}).get("description") or details.get("text", ""))
        return out
