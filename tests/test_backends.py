"""The corrector's backends as siblings: one interface, each answering what it built."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close, textured
from zoomcorr.host.backends import BACKENDS, choose_backend
from zoomcorr.host.reference import undistort_reference

from zoomcorr import Corrector, DivisionModel, Geometry, InputError


def _model(w, h, k1_frac=-0.4, k2=0.0):
    c = ((w - 1) / 2 + 0.5, (h - 1) / 2 - 0.3)
    return DivisionModel(k1_frac * DivisionModel(0, *c).k1_limit(w, h), *c, k2)


@pytest.mark.parametrize("shape,dtype", [((31, 45, 3), np.uint8), ((29, 40), np.uint16), ((20, 33, 4), np.float32)])
def test_the_numpy_backend_is_the_twin(shape, dtype):
    frame = textured(shape, dtype, seed=3)
    h, w = shape[:2]
    for m in (_model(w, h), _model(w, h, 0.3), _model(w, h, -0.3, 0.1 / DivisionModel(0, 0, 0).r_max(w, h) ** 4)):
        corr = Corrector(shape, dtype, fit="full", fill=2, backend="numpy")
        g = corr.geometry(m)
        np.testing.assert_array_equal(corr(frame, m), undistort_reference(frame, m, g, fill=2))
        ocl = Corrector(shape, dtype, fit="full", fill=2, backend="opencl")
        assert_close(ocl(frame, m), undistort_reference(frame, m, g, fill=2, nodes=ocl.nodes), dtype,
                     "opencl vs the twin")
        if not ocl.nodes:
            assert_close(ocl(frame, m), corr(frame, m), dtype, "opencl vs numpy")


def test_the_numpy_backend_batches_and_refuses_device_arrays():
    import pyopencl.array as cla

    shape = (24, 30, 3)
    frames = [textured(shape, np.uint8, seed=s) for s in range(3)]
    models = [_model(30, 24, f) for f in (-0.5, 0.0, 0.4)]
    corr = Corrector(shape, np.uint8, backend="numpy")
    batch = corr.correct_batch(frames, models)
    for f, m, b in zip(frames, models, batch):
        np.testing.assert_array_equal(b, corr(f, m))
    dev = cla.to_device(Corrector(shape, np.uint8, backend="opencl").queue, frames[0])
    with pytest.raises(InputError, match="numpy backend takes NumPy frames"):
        corr(dev, models[0])
    assert corr.context is None and corr.queue is None and corr.config is None


@pytest.mark.parametrize("backend", ["opencl", "numpy"])
def test_every_backend_says_what_it_built(backend):
    corr = Corrector((16, 16), np.uint8, backend=backend)
    info = corr.build_info()
    assert info["backend"] == backend and info["device"] and info["kernel"]
    assert backend in corr.describe() and corr.device_name() in repr(corr)


def test_the_chooser():
    assert "numpy" in BACKENDS
    assert choose_backend("numpy") == "numpy"
    with pytest.raises(InputError, match="backend must be one of"):
        choose_backend("metal")
    with pytest.raises(InputError, match="OpenCL context was given"):
        choose_backend("numpy", context=object())
    with pytest.raises(InputError, match="takes none"):
        Corrector((8, 8), backend="numpy", config=Corrector((8, 8), backend="opencl").config)


@pytest.mark.parametrize("backend", ["opencl", "numpy"])
def test_info_works_with_every_backend_chosen(backend):
    exe = str(Path(sys.executable).parent / "zoomcorr")
    r = subprocess.run([exe, "info"], capture_output=True, text=True, timeout=300, check=False,
                       env=dict(os.environ, ZOOMCORR_BACKEND=backend))
    assert r.returncode == 0, r.stderr
    assert f"a Corrector here runs: {backend} on" in r.stdout and f"(backend {backend})" in r.stdout


def test_a_pinned_geometry_on_the_numpy_backend():
    m = _model(40, 30, 0.35)
    g = Geometry.crop(m, 40, 30)
    frame = textured((30, 40), np.uint8, seed=9)
    out = Corrector((30, 40), np.uint8, fit=g, backend="numpy")(frame, m)
    np.testing.assert_array_equal(out, undistort_reference(frame, m, g))


def _exe():
    return str(Path(sys.executable).parent / "zoomcorr")


def test_the_command_line_chooses_a_backend_as_the_api_does(tmp_path):
    import cv2

    img = textured((40, 56, 3), np.uint8, seed=5)
    cv2.imwrite(str(tmp_path / "in.png"), img)
    m = DivisionModel(-2e-4, 27.5, 19.5)
    r = subprocess.run([_exe(), "correct", str(tmp_path / "in.png"), "-o", str(tmp_path / "out.png"), "--k1", "-2e-4",
                        "--backend", "numpy"], capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "out.png")), undistort_reference(img, m))
    frames = np.stack([textured((40, 56, 3), np.uint8, seed=s) for s in range(3)])
    r = subprocess.run([_exe(), "pipe", "--size", "56x40", "--k1", "-2e-4", "--backend", "numpy", "-q"],
                       input=frames.tobytes(), capture_output=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout == b"".join(undistort_reference(f, m).tobytes() for f in frames)
    r = subprocess.run([_exe(), "pipe", "--size", "56x40", "--k1", "-2e-4", "--backend", "metal"],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "invalid choice: 'metal'" in r.stderr


def test_the_stage_takes_a_backend_and_a_new_model():
    from zoomcorr.host.stream.runner import Frame
    from zoomcorr.host.stream.stage import FrameCorrection

    frame = textured((30, 44), np.uint8, seed=1)
    m1, m2 = DivisionModel(-3e-4, 21.5, 14.5), DivisionModel(2e-4, 22.0, 14.0)
    stage = FrameCorrection(m1, frame_size=(44, 30), backend="numpy")
    np.testing.assert_array_equal(stage(Frame(0, 0.0, frame)), undistort_reference(frame, m1))
    corr = stage.corrector
    stage.set_model(m2)
    np.testing.assert_array_equal(stage(Frame(1, 0.04, frame)), undistort_reference(frame, m2))
    assert stage.corrector is corr and corr.build_info()["backend"] == "numpy"
    with pytest.raises(InputError, match="backend must be one of"):
        FrameCorrection(m1, frame_size=(44, 30), backend="metal")


def test_auto_asks_vulkan_for_a_gpu_only_where_one_can_exist(monkeypatch):
    """Where Linux has no GPU device node the "auto" choice starts no Vulkan probe (a child process: the
    cold start's 0.7 s); where one exists, a Vulkan GPU is chosen over OpenCL on the CPU."""
    import pyopencl as cl
    from zoomcorr.host.backends import vulkan
    from zoomcorr.host.device import choose_device

    if choose_device().type & cl.device_type.GPU:
        pytest.skip("OpenCL has a GPU here: auto takes it without asking Vulkan")
    monkeypatch.delenv("ZOOMCORR_BACKEND", raising=False)

    def no_probe():
        raise AssertionError("probed")

    monkeypatch.setattr(vulkan, "no_gpu_nodes", lambda: True)
    monkeypatch.setattr(vulkan, "probe_adapters", no_probe)
    assert choose_backend("auto") == "opencl"
    monkeypatch.setattr(vulkan, "no_gpu_nodes", lambda: False)
    monkeypatch.setattr(vulkan, "probe_adapters", lambda: [{"type": "DiscreteGPU", "name": "a GPU"}])
    assert choose_backend("auto") == "vulkan"
    monkeypatch.setattr(vulkan, "probe_adapters", lambda: [{"type": "Cpu", "name": "llvmpipe"}])
    assert choose_backend("auto") == "opencl"
