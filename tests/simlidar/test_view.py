"""The Rerun viewer: a saved recording read back with Rerun's query API, the web viewer seen
by headless Chromium, the frustum outline, bad input."""
import base64
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun", reason="rerun-sdk is the optional 'viewer' extra")
pytest.importorskip("datafusion", reason="reading a recording back needs rerun-sdk[catalog]")

from simlidar.generate import main as generate  # noqa: E402
from simlidar.view import OFF_BODY, frustum_lines, read_recording  # noqa: E402

ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def _view(*args, **kw):
    return subprocess.run([sys.executable, "-m", "simlidar.view", *map(str, args)], capture_output=True, text=True,
                          env=ENV, timeout=300, **kw)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    assert generate(["--sequences", "1", "--frames", "3", "--points", "64", "--motions", "walk", "--quiet",
                     "--out", str(root / "crop")]) == 0
    return root / "crop"


@pytest.fixture(scope="module")
def saved(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("rrd") / "seq0.rrd"
    r = _view(data, "--sequence", "0", "--save", out, "--quiet")
    assert r.returncode == 0, r.stderr
    assert "3 frames, sweeps re-simulated" in r.stdout
    return out


@pytest.mark.slow
def test_saved_recording_holds_the_entities_and_frames(data, saved):
    from simlidar.dataset import open_dataset
    paths, df = read_recording(saved, ["/world/sensor/truth/skeleton", "/world/sensor/crop", "/world/sensor/sweep",
                                       "/world/sensor"])
    for entity in ("/world/scene", "/world/scene/car", "/world/sensor", "/world/sensor/frustum",
                   "/world/sensor/sweep", "/world/sensor/crop", "/world/sensor/truth/skeleton",
                   "/world/sensor/truth/skeleton/bones", "/world/sensor/truth/mesh"):
        assert entity in paths, entity
    assert any(p.startswith("/world/sensor/people/") for p in paths), "other people are shown"
    assert df["frame"].tolist() == [0, 1, 2]
    with open_dataset(next(data.glob("*.h5"))) as ds:
        seq = ds.sequence(0)
    # The logged skeleton is the dataset's sensor-frame truth; the crop carries its body parts.
    for f in range(3):
        joints = np.stack(df["/world/sensor/truth/skeleton:Points3D:positions"][f])
        np.testing.assert_allclose(joints, seq["full_joints"][f] + seq["trans"][f], atol=1e-6)
        part = np.asarray(df["/world/sensor/crop:Points3D:class_ids"][f])
        np.testing.assert_array_equal(part, np.where(seq["body_part"][f] < 0, OFF_BODY, seq["body_part"][f]))
        sweep_cls = np.asarray(df["/world/sensor/sweep:Points3D:class_ids"][f])
        assert len(sweep_cls) > 10000 and {1, 2, 6} <= set(sweep_cls.tolist()), "ground, buildings, people"
        origin = np.stack(df["/world/sensor:Transform3D:translation"][f])[0]
        np.testing.assert_allclose(origin, seq["sensor_origin"][f], atol=1e-6)
        # Rerun keeps matrices column-major.
        rotation = np.stack(df["/world/sensor:Transform3D:mat3x3"][f])[0].reshape(3, 3).T
        np.testing.assert_allclose(rotation, seq["sensor_rotation"][f], atol=1e-6)
    # Both timelines: frames and seconds (the dataset's timestamps).
    secs = df["time"].dt.total_seconds().to_numpy()
    np.testing.assert_allclose(secs, seq["timestamp"], atol=1e-6)


def test_stored_only_shows_just_the_file(data, tmp_path):
    from simlidar.view import main
    out = tmp_path / "stored.rrd"
    assert main([str(data), "--save", str(out), "--stored-only", "--quiet"]) == 0
    paths, df = read_recording(out, ["/world/sensor/crop"])
    assert "/world/sensor/truth/mesh" in paths and "/world/sensor/crop" in paths
    assert not any(p.startswith(("/world/sensor/sweep", "/world/sensor/people", "/world/scene")) for p in paths)
    assert df["frame"].tolist() == [0, 1, 2]


def test_frustum_of_a_spinning_and_a_forward_sensor():
    from simlidar.sensors import get_sensor
    d = get_sensor("ouster-os1-128").pattern(0).directions
    strips = frustum_lines(d, reach=10.0)
    assert len(strips) == 2 + 16, "two full circles and eight spokes up and down"
    elev = np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))
    top = strips[1]
    np.testing.assert_allclose(np.linalg.norm(top, axis=1), 10.0)
    np.testing.assert_allclose(np.degrees(np.arcsin(top[:, 2] / 10.0)), elev.max(), atol=1e-9)
    assert np.allclose(top[0], top[-1]), "a 360-degree sensor's outline closes"
    fwd = np.array([[np.cos(a), np.sin(a), 0.1] for a in np.radians(np.linspace(-35, 35, 50))])
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    strips = frustum_lines(fwd, reach=5.0)
    assert len(strips) == 2 + 4, "two arcs and four edges"
    az = np.degrees(np.arctan2(strips[0][:, 1], strips[0][:, 0]))
    np.testing.assert_allclose([az.min(), az.max()], [-35, 35], atol=1e-6)


@pytest.mark.slow
def test_bad_input_is_one_line_and_writes_nothing(data, tmp_path):
    r = _view(data, "--sequence", "4", "--save", tmp_path / "x.rrd")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "sequence is 4" in r.stderr
    r = _view(data, "--save", tmp_path / "x.png")
    assert r.returncode == 2 and "expected a file ending in .rrd" in r.stderr
    r = _view(tmp_path)
    assert r.returncode == 2 and "no dataset" in r.stderr
    assert list(tmp_path.iterdir()) == []


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _chromium_screenshot(url: str, out: Path, wait: float) -> None:
    """Open ``url`` in headless Chromium, wait ``wait`` s (the viewer is WebAssembly that loads
    and renders after the page's load event), and save a PNG, over the DevTools protocol."""
    from websockets.sync.client import connect
    port = _free_port()
    profile = out.parent / "chromium-profile"
    profile.mkdir()
    proc = subprocess.Popen([shutil.which("chromium"), "--headless", "--no-sandbox", "--disable-gpu",
                             "--disable-background-networking", "--disable-component-update", "--disable-sync",
                             "--no-first-run", f"--user-data-dir={profile}", "--enable-unsafe-swiftshader",
                             "--window-size=1280,800", f"--remote-debugging-port={port}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2))
                break
            except OSError:
                time.sleep(0.2)
        page = next(t for t in tabs if t["type"] == "page")
        with connect(page["webSocketDebuggerUrl"], max_size=2**27) as ws:
            n = 0

            def call(method, **params):
                nonlocal n
                n += 1
                ws.send(json.dumps({"id": n, "method": method, "params": params}))
                while True:
                    msg = json.loads(ws.recv(timeout=60))
                    if msg.get("id") == n:
                        return msg

            call("Page.enable")
            call("Page.navigate", url=url)
            time.sleep(wait)
            out.write_bytes(base64.b64decode(call("Page.captureScreenshot", format="png")["result"]["data"]))
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.mark.slow
def test_web_viewer_shows_the_sweep_in_chromium(data, tmp_path):
    if shutil.which("chromium") is None:
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    pytest.importorskip("websockets", reason="driving Chromium over DevTools needs the websockets package")
    from PIL import Image

    from simlidar.preview import SEMANTIC_COLOURS
    from simlidar.labels import Semantic
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "simlidar.view", str(data), "--web", "--web-port", str(web),
                             "--grpc-port", str(grpc), "--quiet"], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        line = proc.stdout.readline()
        assert "serving http://localhost" in line, line
        url = line.split("serving ", 1)[1].split()[0]
        assert "url=rerun%2Bhttp" in url, "the data address is escaped in the printed link"
        shot = tmp_path / "viewer.png"
        _chromium_screenshot(url, shot, wait=20)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[0] > 500 and img.shape[1] > 1000
    # The sweep's points are drawn flat in their class colours: buildings and cars are on screen.
    for cls in (Semantic.BUILDING, Semantic.VEHICLE):
        h = SEMANTIC_COLOURS[cls].lstrip("#")
        rgb = np.array([int(h[i:i + 2], 16) for i in (0, 2, 4)])
        assert (np.abs(img - rgb).max(-1) < 40).sum() > 200, f"{cls.name.lower()} points in the screenshot"
