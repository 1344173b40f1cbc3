"""The Vulkan backend (wgpu, kernels/undistort.wgsl) against the NumPy twin, the OpenCL corrector and a
reference on a real photo; skipped where no Vulkan adapter exists."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close, textured
from zoomcorr.host.imageio import read_image
from zoomcorr.host.reference import undistort_reference
from zoomcorr.host.backends.vulkan import adapters

from zoomcorr import Corrector, DivisionModel, InputError
from zoomcorr.demo import SAMPLE_K1, sample_path

ADAPTERS = adapters()
pytestmark = pytest.mark.skipif(not ADAPTERS, reason="no Vulkan adapter (pip install wgpu; apt-get install "
                                                     "mesa-vulkan-drivers for lavapipe, the CPU driver)")

MODELS = {
    "barrel": lambda w, h: DivisionModel(-0.6 / (w * w + h * h), (w - 1) / 2 + 0.7, (h - 1) / 2 - 0.4),
    "pincushion": lambda w, h: DivisionModel(0.5 / (w * w + h * h), (w - 1) / 2 - 1.3, (h - 1) / 2 + 0.9),
    "k2+": lambda w, h: DivisionModel(-0.4 / (w * w + h * h), (w - 1) / 2, (h - 1) / 2, 1.2 / (w * w + h * h) ** 2),
    "k2-": lambda w, h: DivisionModel(0.3 / (w * w + h * h), (w - 1) / 2 + 2, (h - 1) / 2, -0.5 / (w * w + h * h) ** 2),
}


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("channels", [1, 3, 4])
@pytest.mark.parametrize("kind", list(MODELS))
@pytest.mark.parametrize("fit", ["same", "full", "crop"])
def test_vulkan_matches_the_twin(dtype, channels, kind, fit):
    w, h = 53, 37                                            # odd sizes: words span rows and pixels
    shape = (h, w) if channels == 1 else (h, w, channels)
    img = textured(shape, dtype, seed=channels)
    model = MODELS[kind](w, h).check_domain(w, h)
    fill = [5, 9, 200, 77][:channels] if dtype != np.float32 else 0.25
    corr = Corrector(shape, dtype, fit=fit, fill=fill, backend="vulkan")
    assert corr.build_info()["backend"] == "vulkan"
    got = corr(img, model)
    want = undistort_reference(img, model, corr.geometry(model), fill=fill)
    assert_close(got, want, dtype, f"vulkan {np.dtype(dtype).name} x{channels} {kind} {fit}")


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_vulkan_matches_opencl_frame_for_frame(dtype):
    shape = (96, 130, 3)
    frames = [textured(shape, dtype, seed=s) for s in range(4)]
    models = [DivisionModel(k, 64.5 + i, 47.5 - i, k2) for i, (k, k2) in
              enumerate([(-3e-5, 0), (2e-5, 0), (-2e-5, 1e-10), (1e-5, -4e-10)])]
    vk = Corrector(shape, dtype, backend="vulkan")
    cl = Corrector(shape, dtype, backend="opencl")
    assert not vk.nodes
    for f, m in zip(frames, models):
        if m.k2 == 0 or not cl.nodes:   # else the CPU kernel's map is the quadratics between nodes
            assert_close(vk(f, m), cl(f, m), dtype, "vulkan vs opencl")
        assert_close(cl(f, m), undistort_reference(f, m, nodes=cl.nodes), dtype, "opencl vs the twin")
        assert_close(vk(f, m), undistort_reference(f, m), dtype, "vulkan vs the twin")
    batch = vk.correct_batch(frames, models)
    assert_close(batch, np.stack([vk(f, m) for f, m in zip(frames, models)]), dtype, "batch")


@pytest.mark.parametrize("k1, k2", [(SAMPLE_K1, 0.0), (SAMPLE_K1, 1e-12), (4e-7, -1e-12)])
def test_vulkan_matches_an_independent_reference_on_a_real_photo(k1, k2):
    import cv2
    from test_opencv_reference import eq3_inverse_map

    img = read_image(sample_path())
    h, w = img.shape[:2]
    m = DivisionModel(k1, (w - 1) / 2 + 4.5, (h - 1) / 2 - 3.0, k2).check_domain(w, h)
    mapx, mapy = eq3_inverse_map(m, w, h)
    ref = cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    got = Corrector(img.shape, img.dtype, backend="vulkan")(img, m)
    assert np.abs(got.astype(int) - ref.astype(int)).max() <= 1


def test_backend_from_the_environment_and_bad_choices(monkeypatch):
    monkeypatch.setenv("ZOOMCORR_BACKEND", "vulkan")
    assert Corrector((8, 8)).build_info()["backend"] == "vulkan"
    monkeypatch.setenv("ZOOMCORR_BACKEND", "opencl")
    assert Corrector((8, 8)).build_info()["backend"] == "opencl"
    monkeypatch.setenv("ZOOMCORR_BACKEND", "metal")
    with pytest.raises(InputError, match="backend must be one of opencl, vulkan, numpy, auto"):
        Corrector((8, 8))
    monkeypatch.delenv("ZOOMCORR_BACKEND")
    # auto: lavapipe is a CPU adapter, so OpenCL on the CPU (as before) unless a GPU is there
    gpu = any(a["type"] in ("DiscreteGPU", "IntegratedGPU") for a in ADAPTERS)
    assert Corrector((8, 8), backend="auto").backend in (("vulkan", "opencl") if gpu else ("opencl",))
    import pyopencl.array as cla
    cl = Corrector((8, 8), backend="opencl")
    dev = cla.to_device(cl.queue, np.zeros((8, 8), np.uint8))
    with pytest.raises(InputError, match="vulkan backend takes NumPy frames"):
        Corrector((8, 8), backend="vulkan")(dev, DivisionModel(0, 3.5, 3.5))


def test_info_lists_vulkan_adapters_and_the_auto_choice():
    exe = str(Path(sys.executable).parent / "zoomcorr")
    r = subprocess.run([exe, "info"], capture_output=True, text=True, timeout=120, check=False,
                       env=dict(os.environ))
    assert r.returncode == 0, r.stderr
    assert "Vulkan adapter 0:" in r.stdout and ADAPTERS[0]["name"] in r.stdout
    assert "backend auto would choose:" in r.stdout
    assert "XDG_RUNTIME_DIR" not in r.stderr
    r = subprocess.run([exe, "info"], capture_output=True, text=True, timeout=120, check=False,
                       env=dict(os.environ, ZOOMCORR_BACKEND="vulkan"))
    assert r.returncode == 0, r.stderr
    assert "a Corrector here runs: vulkan on" in r.stdout and "undistort.wgsl" in r.stdout


def test_the_parameter_block_follows_frame_params():
    """The WGSL struct is generated from FRAME_PARAMS, as ZC_NPARAMS is for OpenCL."""
    from zoomcorr.host.backends.vulkan import PARAMS_BYTES, _source, pack_params, params_struct
    from zoomcorr.host.device import kernel_source
    from zoomcorr.host.kernelconfig import FRAME_PARAMS

    text = params_struct()
    assert ", ".join(f"{n}: f32" for n in FRAME_PARAMS) in text
    assert "struct Params {" not in kernel_source("undistort.wgsl")
    assert text in _source(3, 0)
    assert len(pack_params(range(8), list(range(len(FRAME_PARAMS))), [1, 2, 3, 4])) == PARAMS_BYTES


def test_a_batch_is_one_submission(monkeypatch):
    shape = (33, 50, 3)
    frames = [textured(shape, np.uint8, seed=s) for s in range(5)]
    models = [DivisionModel(k, 24.5, 16.5) for k in (-2e-4, -1e-4, 0.0, 1e-4, 2e-4)]
    vk = Corrector(shape, np.uint8, backend="vulkan")
    queue = vk._backend.device.queue
    calls = []
    real = type(queue).submit
    monkeypatch.setattr(type(queue), "submit", lambda self, bufs: (calls.append(len(bufs)), real(self, bufs))[1])
    batch = vk.correct_batch(frames, models)
    in_batch = len(calls)
    calls.clear()
    vk(frames[0], models[0])
    assert in_batch == len(calls) <= 2          # one for the kernels, one (wgpu's own) for the read back
    for f, m, b in zip(frames, models, batch):
        np.testing.assert_array_equal(b, vk(f, m))
    info = vk.build_info()
    assert info["backend"] == "vulkan" and "undistort.wgsl" in info["kernel"]
