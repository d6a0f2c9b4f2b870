"""rapid-app view: the Viser viewer on a tiny generated dataset, seen by headless Chromium.

The browser is the system's ``chromium`` (Debian's package); nothing here downloads one.
Where it (or viser) is missing the browser tests skip and say why.
"""

import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rapid_app.viewer import have_viser
from rapid_app.viewer.snapshot import find_chromium, screenshot

ROOT = Path(__file__).resolve().parents[1]
needs_viser = pytest.mark.skipif(not have_viser(), reason="viser is not installed (pip install '.[viewer]')")
needs_chromium = pytest.mark.skipif(find_chromium() is None,
                                    reason="no chromium on PATH (Debian: apt-get install chromium)")


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "rapid_app.cli", *args], capture_output=True, text=True, **kw)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """The tiny real run of tests/test_generate.py: one warehouse map, one episode (~15 s)."""
    out = tmp_path_factory.mktemp("viewer") / "ds"
    r = cli("generate", "--config", str(ROOT / "tests/data/tiny_generate.yaml"), "--out", str(out), "--device", "cpu")
    assert r.returncode == 0, r.stderr
    return out


def _viewer(dataset):
    from rapid_app.config import load_config
    from rapid_app.dataset import open_dataset
    from rapid_app.viewer import Viewer

    ds = open_dataset(dataset)
    cfg = load_config(str(dataset / "metadata" / "generation_config.yaml"), [])
    return Viewer(cfg=cfg, dataset=ds, device="cpu", port=0)


def _served(args):
    """Start ``rapid-app view ARGS --port 0`` in its own process; returns (process, url).
    The browser tests screenshot a server of their own process: in-process viser threads
    stalled behind the rest of a long pytest run (headless Chromium then waited forever)."""
    p = subprocess.Popen([sys.executable, "-m", "rapid_app.cli", "view", *args, "--port", "0", "--device", "cpu"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.time()
    while time.time() - t0 < 180:
        line = p.stdout.readline()
        if not line:
            break
        m = re.search(r"rapid-app view: (http://\S+)", line)
        if m:
            return p, m.group(1)
    p.terminate()
    raise AssertionError("rapid-app view printed no URL")


def _empty_server():
    code = ("import sys, time, viser; s = viser.ViserServer(host='127.0.0.1', port=0, verbose=False); "
            "print('port', s.get_port(), flush=True); time.sleep(900)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    for line in p.stdout:  # viser may print a banner first
        if line.startswith("port "):
            return p, f"http://127.0.0.1:{int(line.split()[1])}"
    raise AssertionError("the empty viser server did not start")


def _shot(url, out, ok=None):
    """Screenshot with headless Chromium once ``ok(viewport pixels)`` holds (None: once the
    page is still). Software WebGL of a full scene takes ~20 s on an idle 2-core machine
    and minutes beside other jobs; a page that shows nothing in 420 s fails, with the last
    picture at ``out`` for a look."""
    ready = None if ok is None else (lambda rgb: ok(_viewport(rgb)))
    try:
        screenshot(url, out, size=(1000, 700), timeout_s=420.0, ready=ready)
    except subprocess.TimeoutExpired:
        pytest.fail(f"headless Chromium showed no scene in 420 s (last picture: {out})")


def _colours(a):
    return len(np.unique(a.reshape(-1, 3), axis=0))


def _changed(a, e):
    """Fraction of the viewport's pixels that differ from the empty scene's by > 30."""
    return float((np.abs(a - e).max(axis=2) > 30).mean())


def _viewport(img):
    """RGB pixels (int16) of the 3-D canvas left of viser's control panel (the panel is the
    right ~30 %); ``img`` is an RGB array or a PNG's path."""
    if not isinstance(img, np.ndarray):
        import cv2

        img = cv2.imread(str(img))[:, :, ::-1]
    return img[60:, : int(img.shape[1] * 0.62)].astype(np.int16)


@needs_viser
@needs_chromium
def test_browser_loads_the_scene_and_replays_an_episode(dataset, tmp_path):
    # An empty viser scene, the picture to differ from.
    ep, eurl = _empty_server()
    try:
        _shot(eurl, tmp_path / "empty.png")
    finally:
        ep.terminate()
    v = _viewer(dataset)
    try:
        assert v.ready.is_set() and v.episode is not None and v.scene is not None
        assert v.server.get_host() == "127.0.0.1"
        # The scene the expert flew (same hash), the episode's steps, and what is drawn.
        assert v.scene.scene_hash == v.episode.meta["scene_hash"]
        assert {"/scene", "/slice", "/episode/executed", "/drone", "/camera", "/plan/line"} <= set(v._nodes)
        assert any(n.startswith("/pair/class_") for n in v._nodes)
        v.g["step"].value = 40  # replay: the drone, its frustum and depth image follow the slider
        assert "step 40 /" in v.g["stepinfo"].content
    finally:
        v.stop()
    # The same viewer served by the CLI, in its own process, seen by the browser.
    shot = tmp_path / "viewer.png"
    e = _viewport(tmp_path / "empty.png")
    p, url = _served([str(dataset)])
    try:
        _shot(url, shot, ok=lambda a: _colours(a) > 1000 and _changed(a, e) > 0.2 and a.std() > 2 * e.std() + 10)
    finally:
        p.terminate()
        p.wait(timeout=30)
    a = _viewport(shot)
    assert a.shape == e.shape
    # The empty canvas is nearly one colour; the scene has meshes, the ESDF slice, paths.
    colours = _colours(a)
    changed = _changed(a, e)
    assert colours > 1000 and changed > 0.2, (colours, changed)
    assert a.std() > 2 * e.std() + 10, (a.std(), e.std())


@needs_viser
@needs_chromium
def test_scene_mode_shows_a_scene_without_dataset(tmp_path):
    from rapid_app.config import load_config
    from rapid_app.viewer import Viewer

    v = Viewer(cfg=load_config(None, []), scene=("maze", 2), device="cpu", port=0)
    try:
        assert v.ready.is_set() and v.episode is None and v.esdf is not None
        v.g["voxels"].value = True  # occupied voxels on request (not in the picture: slow in software WebGL)
        assert "/voxels" in v._nodes and v._nodes["/voxels"].points.shape[0] > 1000
    finally:
        v.stop()
    p, url = _served(["--scene", "maze", "--seed", "2"])
    try:
        _shot(url, tmp_path / "scene.png", ok=lambda a: _colours(a) > 1000)
    finally:
        p.terminate()
        p.wait(timeout=30)
    a = _viewport(tmp_path / "scene.png")
    assert _colours(a) > 1000


@needs_viser
def test_cli_view_binds_localhost_and_prints_the_url(dataset):
    p, url = _served([str(dataset)])
    try:
        host, port = re.match(r"http://([\d.]+):(\d+)$", url).groups()
        assert host == "127.0.0.1"
        import urllib.request

        assert b"<html" in urllib.request.urlopen(url, timeout=10).read().lower()
        tcp = Path("/proc/net/tcp")
        if tcp.exists():  # Linux: the listening socket's local address is 127.0.0.1, not 0.0.0.0
            listen = [ln.split()[1] for ln in tcp.read_text().splitlines()[1:] if ln.split()[3] == "0A"]
            assert f"0100007F:{int(port):04X}" in listen and f"00000000:{int(port):04X}" not in listen
    finally:
        p.terminate()
        p.wait(timeout=30)


def test_default_host_is_localhost():
    from rapid_app.cli import build_parser

    args = build_parser().parse_args(["view", "somewhere"])
    assert args.host == "127.0.0.1" and args.port == 8080


@pytest.mark.parametrize("make, words", [
    (lambda d: ["view", str(d / "nope")], ["does not exist"]),
    (lambda d: ["view", str(d)], ["not a RAPID dataset", "metadata/dataset.json"]),
    (lambda d: ["view"], ["DATASET_DIR", "--scene"]),
    (lambda d: ["view", str(d), "--scene", "forest"], ["not both"]),
    (lambda d: ["view", "--scene", "lava"], ["invalid choice", "lava"]),
    (lambda d: ["view", "--scene", "forest", "--seed", "-1"], ["--seed", "-1"]),
    (lambda d: ["view", "--scene", "forest", "--port", "70000"], ["--port", "70000"]),
])
def test_bad_input_exits_2(make, words, tmp_path):
    (tmp_path / "notes.txt").write_text("not a dataset")
    r = cli(*make(tmp_path))
    assert r.returncode == 2, (r.returncode, r.stderr)
    for w in words:
        assert w in r.stderr
    assert "Traceback" not in r.stderr


def test_bad_episode_id_exits_2(dataset):
    r = cli("view", str(dataset), "--episode", "no-such-episode")
    assert r.returncode == 2 and "no-such-episode" in r.stderr and "Traceback" not in r.stderr


def test_geometry_frames():
    from rapid_app.viewer import geometry as G

    # Heading frame -> world: yaw 90 deg turns body x into world +y, about the drone.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    w = G.waypoints_to_world(np.array([[1.0, 0, 0], [0, 2.0, 0.5], [9, 9, 9]]), [10, 20, 3], q, num_valid=2)
    np.testing.assert_allclose(w, [[10, 21, 3], [8, 20, 3.5]], atol=1e-12)
    # Level camera: optical z = body x (world +y here), optical x = -body y (world +x), 0.1 m ahead.
    p, cq = G.camera_pose([0, 0, 1], q)
    R = G.quat_wxyz_to_matrix(cq)
    np.testing.assert_allclose(p, [0, 0.1, 1], atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(G.quat_wxyz_to_matrix(G.matrix_to_quat_wxyz(R)), R, atol=1e-12)
    # ESDF image: row = iy, column = ix; obstacles black.
    f = np.zeros((4, 3))
    f[3, 0] = 2.0
    img = G.esdf_image(f, d_max=2.0)
    assert img.shape == (3, 4, 3) and (img[0, 3] != 0).any() and (img[2, 1] == 0).all()
