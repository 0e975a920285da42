"""A tiny Chrome DevTools Protocol client over ``--remote-debugging-pipe`` (test helper).

No websocket library and no downloaded browser: Debian's ``chromium`` is started with the
pipe transport (file descriptors 3 and 4, NUL-separated JSON messages, as Puppeteer's
``pipe: true`` mode does) and driven with a few CDP commands.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["find_chromium", "PageCheck", "check_page"]

FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-extensions", "--disable-dev-shm-usage", "--mute-audio",
]


def find_chromium() -> str | None:
    """The Chromium executable on PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


@dataclass
class PageCheck:
    images: list[dict]
    """Per <img>: complete, naturalWidth/Height, rendered width/height, data-figure."""
    missing_blocks: list[str]
    console_errors: list[str]
    requests: list[str]
    """URLs the page requested (a self-contained page requests only itself / data:)."""
    title: str
    body_height: float
    screenshot_png: bytes = b""
    events: list[dict] = field(default_factory=list)
    script_result: object = None
    """The JSON value of ``check_page(script=...)``, evaluated after the probe."""


class _Pipe:
    def __init__(self, proc: subprocess.Popen, wfd: int, rfd: int):
        self.proc, self.wfd, self.rfd = proc, wfd, rfd
        self.buf = b""
        self.next_id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 30.0) -> dict:
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.wfd, json.dumps(msg).encode() + b"\0")
        want = self.next_id
        deadline = time.monotonic() + timeout
        while True:
            for m in self._read(deadline):
                if m.get("id") == want:
                    if "error" in m:
                        raise RuntimeError(f"CDP {method}: {m['error']}")
                    return m.get("result", {})
                self.events.append(m)

    def wait_event(self, name: str, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        for i, m in enumerate(self.events):
            if m.get("method") == name:
                return self.events.pop(i)
        while True:
            for m in self._read(deadline):
                if m.get("method") == name:
                    return m
                self.events.append(m)

    def _read(self, deadline: float) -> list[dict]:
        import select

        while b"\0" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("chromium did not answer in time")
            r, _, _ = select.select([self.rfd], [], [], left)
            if not r:
                continue
            chunk = os.read(self.rfd, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self.buf += chunk
        *msgs, self.buf = self.buf.split(b"\0")
        return [json.loads(m) for m in msgs if m]


_PROBE = """(() => {
  const imgs = Array.from(document.images).map(i => {
    const r = i.getBoundingClientRect();
    return {complete: i.complete, naturalWidth: i.naturalWidth, naturalHeight: i.naturalHeight,
            width: r.width, height: r.height, figure: i.dataset.figure || "",
            visible: getComputedStyle(i).visibility !== "hidden" &&
                     getComputedStyle(i).display !== "none"};
  });
  const missing = Array.from(document.querySelectorAll("[data-missing]")).map(
      e => e.dataset.missing);
  return JSON.stringify({imgs, missing, title: document.title,
                         height: document.body.scrollHeight});
})()"""


def check_page(html_path: Path, *, chromium: str, width: int = 1100,
               timeout: float = 60.0, script: str | None = None) -> PageCheck:
    """Open ``html_path`` in headless Chromium; report images, console errors, requests,
    and a full-page screenshot."""
    with tempfile.TemporaryDirectory(prefix="imunav-chromium-") as profile:
        r_to_child, w_to_child = os.pipe()
        r_from_child, w_from_child = os.pipe()
        # the child must see the pipes as fds 3 (its input) and 4 (its output)
        def _fds() -> None:
            a, b = os.dup(r_to_child), os.dup(w_from_child)  # never clobber each other
            for src, dst in ((a, 3), (b, 4)):
                if src != dst:
                    os.dup2(src, dst)
                os.set_inheritable(dst, True)  # dup2(fd, fd) keeps close-on-exec

        proc = subprocess.Popen(
            [chromium, *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-pipe",
             f"--window-size={width},900", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            # close_fds would run after preexec_fn and close 3/4; our other fds are
            # close-on-exec anyway (PEP 446)
            preexec_fn=_fds, close_fds=False,
        )
        os.close(r_to_child)
        os.close(w_from_child)
        pipe = _Pipe(proc, w_to_child, r_from_child)
        try:
            targets = pipe.send("Target.getTargets", timeout=timeout)["targetInfos"]
            page = next(t for t in targets if t["type"] == "page")
            sid = pipe.send("Target.attachToTarget",
                            {"targetId": page["targetId"], "flatten": True})["sessionId"]
            for dom in ("Page", "Runtime", "Log", "Network"):
                pipe.send(f"{dom}.enable", session=sid)
            pipe.send("Emulation.setDeviceMetricsOverride",
                      {"width": width, "height": 900, "deviceScaleFactor": 1, "mobile": False},
                      session=sid)
            pipe.send("Page.navigate", {"url": Path(html_path).resolve().as_uri()}, session=sid)
            pipe.wait_event("Page.loadEventFired", timeout=timeout)
            res = pipe.send("Runtime.evaluate", {"expression": _PROBE, "returnByValue": True},
                            session=sid)
            probe = json.loads(res["result"]["value"])
            extra = None
            if script is not None:  # a page-specific check (clicks, reads back the DOM)
                r = pipe.send("Runtime.evaluate", {"expression": script, "returnByValue": True},
                              session=sid)
                extra = json.loads(r["result"]["value"])
            height = int(min(max(probe["height"], 900), 16000))
            pipe.send("Emulation.setDeviceMetricsOverride",
                      {"width": width, "height": height, "deviceScaleFactor": 1,
                       "mobile": False}, session=sid)
            shot = pipe.send("Page.captureScreenshot", {"format": "png"}, session=sid,
                             timeout=timeout)
            png = base64.b64decode(shot["data"])
            errors: list[str] = []
            requests: list[str] = []
            for ev in pipe.events:
                m, p = ev.get("method"), ev.get("params", {})
                if m == "Runtime.exceptionThrown":
                    errors.append(str(p.get("exceptionDetails", {}).get("text")))
                elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                    errors.append(" ".join(str(a.get("value")) for a in p.get("args", [])))
                elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                    errors.append(p["entry"].get("text", ""))
                elif m == "Network.requestWillBeSent":
                    requests.append(p.get("request", {}).get("url", "")[:200])
                elif m == "Network.loadingFailed":
                    errors.append(f"loading failed: {p.get('errorText')}")
            try:
                pipe.send("Browser.close", timeout=10)
            except (RuntimeError, TimeoutError):
                pass
            return PageCheck(images=probe["imgs"], missing_blocks=probe["missing"],
                             console_errors=errors, requests=requests, title=probe["title"],
                             body_height=probe["height"], screenshot_png=png,
                             events=pipe.events, script_result=extra)
        finally:
            os.close(w_to_child)
            os.close(r_from_child)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
