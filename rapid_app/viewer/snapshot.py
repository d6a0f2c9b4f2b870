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


def screenshot(url: str, out, *, size=(1280, 800), budget_ms: int = 15000, timeout_s: float = 120.0) -> Path:
    """Load ``url`` in headless Chromium and save a PNG of the page to ``out``.

    ``budget_ms`` of virtual time lets the page connect to the viser websocket, receive
    the scene and render it (software WebGL: --disable-gpu) before the picture is taken."""
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("no chromium on PATH (apt-get install chromium)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="rapid-chromium-") as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               f"--user-data-dir={profile}", f"--virtual-time-budget={int(budget_ms)}",
               f"--window-size={int(size[0])},{int(size[1])}", "--hide-scrollbars", f"--screenshot={out}", url]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0 or not out.exists():
        raise RuntimeError(f"chromium failed ({r.returncode}): {r.stderr[-2000:]}")
    return out
