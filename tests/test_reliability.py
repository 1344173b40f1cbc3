"""Bad input, faults and long runs: clear errors, nothing lost (the README's table)."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck

from conftest import assert_close
from zoomcorr import Corrector, DivisionModel, InputError
from zoomcorr.demo import sample_path
from zoomcorr.host import imageio
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.reference import undistort_reference
from zoomcorr.host.zoomlaw import Table, ZoomLaw, Polynomial

EXE = str(Path(sys.executable).parent / "zoomcorr")


def run(*args, **kw):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, timeout=300, **kw)


def test_truncated_image(tmp_path):
    data = sample_path().read_bytes()
    p = tmp_path / "cut.jpg"
    p.write_bytes(data[:200])
    r = run("correct", p, "-o", tmp_path / "o.png", "--k1", "0")
    assert r.returncode == 2 and "could not be decoded" in r.stderr


def test_full_disk_keeps_the_old_file(tmp_path, monkeypatch):
    out = tmp_path / "o.png"
    out.write_bytes(b"precious")

    def full(path, buf):
        with open("/dev/full", "wb") as fh:
            fh.write(buf.tobytes())
            fh.flush()

    monkeypatch.setattr(imageio, "_write_bytes", full)
    with pytest.raises(InputError, match="No space left on device"):
        imageio.write_image(out, np.zeros((4, 4), np.uint8))
    assert out.read_bytes() == b"precious"
    assert [p.name for p in tmp_path.iterdir()] == ["o.png"]


def test_unwritable_kernel_cache(tmp_path):
    r = run("correct", sample_path(), "-o", tmp_path / "o.png", "--k1", "0",
            env=dict(os.environ, POCL_CACHE_DIR="/proc/no-such-cache"))
    assert r.returncode == 1 and "POCL_CACHE_DIR" in r.stderr and "Traceback" not in r.stderr


def test_unwritable_home_still_works(tmp_path):
    env = dict(os.environ, HOME="/proc/no-such-home", XDG_CACHE_HOME="/proc/no-such-home")
    env.pop("POCL_CACHE_DIR", None)
    r = run("correct", sample_path(), "-o", tmp_path / "o.png", "--k1", "-1e-6", env=env)
    assert r.returncode == 0, r.stderr


def test_debug_shows_traceback(tmp_path):
    r = run("--debug", "correct", tmp_path / "missing.png", "-o", tmp_path / "o.png", "--k1", "0")
    assert r.returncode != 0 and "Traceback" in r.stderr


def long_video(path, n=400):
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((576, 720, 3)) * 255).astype(np.uint8), (0, 0), 3)
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (720, 576))
    for i in range(n):
        wr.write(np.roll(base, i, axis=1))
    wr.release()


def test_interrupt_leaves_no_partial_output(tmp_path):
    src = tmp_path / "in.avi"
    long_video(src)
    Calibration.paper_camera().save(tmp_path / "lens.json")
    out = tmp_path / "out.avi"
    proc = subprocess.Popen([EXE, "correct", str(src), "-o", str(out), "--calib", str(tmp_path / "lens.json"),
                             "--focal", "5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not [p for p in tmp_path.iterdir() if ".part" in p.name]:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if ".part" in p.name]


def test_two_correctors_in_two_threads_match_serial():
    shape = (96, 128, 3)
    rng = np.random.default_rng(5)
    frames = [(rng.random(shape) * 255).astype(np.uint8) for _ in range(12)]
    models = [DivisionModel(k, 63.5, 47.5) for k in np.linspace(-4e-5, 4e-5, 12)]
    serial = [Corrector(shape, np.uint8)(f, m) for f, m in zip(frames, models)]
    results = {}

    def work(tid):
        c = Corrector(shape, np.uint8)
        results[tid] = [c(f, m) for f, m in zip(frames, models)]

    threads = [threading.Thread(target=work, args=(t,)) for t in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for tid in range(2):
        for a, b in zip(results[tid], serial):
            np.testing.assert_array_equal(a, b)


def test_shared_corrector_between_threads_is_safe():
    shape = (64, 80)
    frames = [np.full(shape, v, np.uint8) for v in (10, 200)]
    m = DivisionModel(-5e-5, 39.5, 31.5)
    corr = Corrector(shape, np.uint8)
    want = [corr(f, m) for f in frames]
    errors = []

    def work(i):
        for _ in range(30):
            if not np.array_equal(corr(frames[i], m), want[i]):
                errors.append(i)

    ts = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    [t.start() for t in ts]
    [t.join() for t in ts]
    assert not errors


# -- property tests -----------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(w=st.integers(16, 400), h=st.integers(16, 300), frac=st.floats(-0.99, 0.99),
       cx=st.floats(0.3, 0.7), cy=st.floats(0.3, 0.7), seed=st.integers(0, 1000))
def test_points_round_trip_property(w, h, frac, cx, cy, seed):
    c = (cx * (w - 1), cy * (h - 1))
    m = DivisionModel(frac * DivisionModel(0, *c).k1_limit(w, h), *c).check_domain(w, h)
    pts = np.random.default_rng(seed).random((200, 2)) * [w - 1, h - 1]
    assert np.abs(m.distort_points(m.undistort_points(pts)) - pts).max() < 1e-6


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(w=st.integers(2, 90), h=st.integers(2, 70), cn=st.sampled_from([1, 3, 4]),
       dtype=st.sampled_from([np.uint8, np.uint16, np.float32]), frac=st.floats(-0.95, 0.95),
       cx=st.floats(0.2, 0.8), cy=st.floats(0.2, 0.8), seed=st.integers(0, 1000))
def test_kernel_matches_twin_property(w, h, cn, dtype, frac, cx, cy, seed):
    shape = (h, w) if cn == 1 else (h, w, cn)
    rng = np.random.default_rng(seed)
    scale = 1.0 if dtype == np.float32 else np.iinfo(dtype).max
    frame = (rng.random(shape) * scale).astype(dtype)
    c = (cx * (w - 1), cy * (h - 1))
    m = DivisionModel(frac * DivisionModel(0, *c).k1_limit(w, h), *c)
    corr = Corrector(shape, dtype, fill=1)
    assert_close(corr(frame, m), undistort_reference(frame, m, fill=1, nodes=corr.nodes), dtype,
                 f"{dtype.__name__} {shape} {m}")


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(1, 100), st.floats(-1e-6, 1e-6)), min_size=2, max_size=12,
                unique_by=lambda t: round(t[0], 3)))
def test_table_law_is_monotone_between_samples(samples):
    samples = sorted(samples)
    f = tuple(s[0] for s in samples)
    if any(b - a < 1e-3 for a, b in zip(f, f[1:])):
        return
    k = tuple(s[1] for s in samples)
    law = ZoomLaw(Table(f, k), Polynomial((10.0,)), Polynomial((10.0,)), (f[0], f[-1]))
    for (fa, ka), (fb, kb) in zip(samples, samples[1:]):
        vals = [law.at(x).k1 for x in np.linspace(fa, fb, 9)]
        lo, hi = min(ka, kb), max(ka, kb)
        assert all(lo - 1e-18 <= v <= hi + 1e-18 for v in vals)
        d = np.diff(vals)
        assert np.all(d >= -1e-20) or np.all(d <= 1e-20)


def test_unreadable_video(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 1000)
    Calibration.paper_camera().save(tmp_path / "lens.json")
    r = run("correct", bad, "-o", tmp_path / "o.mp4", "--calib", tmp_path / "lens.json", "--focal", "5")
    assert r.returncode == 2 and ("could not be opened" in r.stderr or "no decodable frame" in r.stderr), r.stderr


def test_corrupt_frame_in_the_middle_keeps_the_frame_count(tmp_path):
    src = tmp_path / "in.avi"
    long_video(src, n=30)
    data = bytearray(src.read_bytes())
    starts = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    mid = starts[len(starts) // 2]
    data[mid + 600:mid + 4000] = bytes(3400)  # garble one frame's entropy-coded data
    src.write_bytes(bytes(data))
    Calibration.paper_camera().save(tmp_path / "lens.json")
    out = tmp_path / "out.avi"
    r = run("correct", src, "-o", out, "--calib", tmp_path / "lens.json", "--focal", "8")
    assert r.returncode == 0, r.stderr
    cap = cv2.VideoCapture(str(out))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 30
