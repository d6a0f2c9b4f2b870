"""Screenshots of a running viewer through headless Chromium (the test and the docs use it).

Uses the system's ``chromium`` (Debian's package) and never downloads a browser: where
none is installed :func:`find_chromium` returns None and callers skip.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> str | None:
    """Path of a Chromium-family browser on PATH (or $CHROMIUM), else None."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in CANDIDATES:
        p = shutil.which(name)
        if p:
            return p
    return None


def screenshot(url: str, out, *, size=(1280, 800), timeout_s: float = 300.0, ready=None,
               every_s: float = 2.0) -> Path:
    """Load ``url`` in headless Chromium, wait in real time until the page shows what is
    wanted, and save a PNG of the window to ``out``; returns ``out``.

    The page is captured through the DevTools protocol every ``every_s`` s: the picture is
    kept once ``ready(rgb)`` is true (rgb: (H, W, 3) uint8 of the window, ``size`` =
    (W, H) px), or, with ``ready=None``, once two captures in a row are equal (a page
    that is complete when still, such as an empty scene: a viewer's canvas can sit blank
    while its websocket data is on the way, so pass ``ready`` there). Chromium's --virtual-time-budget is not used: its
    clock runs on while the page waits for the viser websocket, so on a loaded machine the
    budget ran out before the meshes arrived (a blank canvas). At ``timeout_s`` the last
    capture is saved and subprocess.TimeoutExpired raised (the caller decides whether a
    loaded machine is a failure)."""
    import base64
    import inspect
    import json
    import time
    import urllib.error
    import urllib.request

    import cv2
    import numpy as np
    from websockets.sync.client import connect

    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("no chromium on PATH (apt-get install chromium)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t_end = time.monotonic() + float(timeout_s)
    # ignore_cleanup_errors: a renderer may still write its profile while it dies.
    with tempfile.TemporaryDirectory(prefix="rapid-chromium-", ignore_cleanup_errors=True) as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               f"--user-data-dir={profile}", "--remote-debugging-port=0", "--remote-allow-origins=*",
               f"--window-size={int(size[0])},{int(size[1])}", "--hide-scrollbars", url]
        # Its own process group: the renderer and GPU processes go with the browser.
        # stderr to a file: a pipe nobody reads would fill and stall the browser.
        log = tempfile.TemporaryFile(mode="w+")
        # TMPDIR inside the profile: Chromium's singleton socket directories
        # (org.chromium.Chromium.*) otherwise stay behind in /tmp after every run.
        env = dict(os.environ, TMPDIR=profile)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log, text=True, start_new_session=True,
                                env=env)
        proc.log = log
        # Loopback only: no proxy (urllib and websockets would honour http_proxy).
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        last = None
        try:
            try:
                port = _devtools_port(Path(profile), proc, t_end)
                page = None
                while page is None:
                    targets = json.loads(opener.open(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
                    page = next((t for t in targets if t.get("type") == "page"), None)
                    if page is None:
                        _wait(proc, t_end, 0.2)
                # websockets >= 15 would use a proxy from the environment; older ones know none
                noproxy = {"proxy": None} if "proxy" in inspect.signature(connect).parameters else {}
                with connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=30, **noproxy) as ws:
                    msg_id = 0
                    while True:
                        msg_id += 1
                        ws.send(json.dumps({"id": msg_id, "method": "Page.captureScreenshot",
                                            "params": {"format": "png"}}))
                        while True:  # skip events; the reply carries our id
                            reply = json.loads(ws.recv(timeout=max(1.0, t_end - time.monotonic())))
                            if reply.get("id") == msg_id:
                                break
                        if "result" not in reply:
                            raise RuntimeError(f"chromium could not capture the page: {reply.get('error')}")
                        png = base64.b64decode(reply["result"]["data"])
                        rgb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
                        done = ready(rgb) if ready is not None else (last is not None and png == last)
                        last = png
                        if done:
                            out.write_bytes(png)
                            return out
                        if time.monotonic() > t_end:
                            raise subprocess.TimeoutExpired(cmd, timeout_s)
                        _wait(proc, t_end + every_s, every_s)
            except (TimeoutError, urllib.error.URLError, subprocess.TimeoutExpired) as e:
                # A page that did not come in time (a capture or the DevTools endpoint not
                # answering counts too): keep the last picture for a look, say TimeoutExpired.
                if last is not None:
                    out.write_bytes(last)
                if isinstance(e, subprocess.TimeoutExpired):
                    raise
                raise subprocess.TimeoutExpired(cmd, timeout_s) from e
        finally:
            _stop(proc)
            log.close()


def _stop(proc):
    import signal

    for sig, grace in ((signal.SIGTERM, 10), (signal.SIGKILL, 30)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=grace)
            break
        except subprocess.TimeoutExpired:
            continue
    try:  # the group's last processes (renderers) may outlive the browser for a moment
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _wait(proc, t_end, dt):
    import time

    if proc.poll() is not None:
        proc.log.seek(0)
        raise RuntimeError(f"chromium exited ({proc.returncode}): {proc.log.read()[-2000:]}")
    if time.monotonic() > t_end:
        raise subprocess.TimeoutExpired(proc.args, 0)
    time.sleep(dt)


def _devtools_port(profile: Path, proc, t_end) -> int:
    """Chromium writes the port it chose (--remote-debugging-port=0) to DevToolsActivePort."""
    f = profile / "DevToolsActivePort"
    while True:
        if f.exists():
            lines = f.read_text().split()
            if lines and lines[0].isdigit():
                return int(lines[0])
        _wait(proc, t_end, 0.1)
