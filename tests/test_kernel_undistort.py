"""kernels/undistort.cl against its NumPy twin (zoomcorr.host.reference)."""

import numpy as np
import pytest
import pyopencl.array as cla

from conftest import assert_close, textured
from zoomcorr import Corrector, DivisionModel, Geometry
from zoomcorr.host.reference import undistort_reference

DTYPES = [np.uint8, np.uint16, np.float32]
# Odd sizes, none a multiple of the work-group size (32, 4).
SHAPES = [(37, 53), (37, 53, 3), (29, 61, 4), (31, 33, 1), (5, 3)]


def model_for(shape, frac, centre_shift=(0.0, 0.0)):
    h, w = shape[:2]
    c = ((w - 1) / 2 + centre_shift[0], (h - 1) / 2 + centre_shift[1])
    kmax = DivisionModel(0, *c).k1_limit(w, h)
    return DivisionModel(frac * kmax, *c)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("frac", [-0.7, -0.2, 0.3, 0.8], ids=["barrel", "mild-barrel", "pin", "strong-pin"])
def test_kernel_matches_twin_same(dtype, shape, frac):
    frame = textured(shape, dtype)
    m = model_for(shape, frac, (0.7, -0.4))
    fill = 3
    got = Corrector(shape, dtype, fill=fill)(frame, m)
    assert_close(got, undistort_reference(frame, m, fill=fill), dtype, f"{dtype.__name__} {shape} k1={m.k1:.3g}")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("fit", ["full", "crop"])
@pytest.mark.parametrize("frac", [-0.5, 0.5])
def test_kernel_matches_twin_full_crop(dtype, fit, frac):
    shape = (45, 67, 3)
    frame = textured(shape, dtype, seed=3)
    m = model_for(shape, frac, (2.0, 1.5))
    got = Corrector(shape, dtype, fit=fit, fill=[1, 2, 3])(frame, m)
    g = Geometry.full(m, 67, 45) if fit == "full" else Geometry.crop(m, 67, 45)
    assert got.shape[:2] == g.shape
    assert_close(got, undistort_reference(frame, m, g, fill=[1, 2, 3]), dtype, f"{fit} {dtype.__name__}")


def test_identity_when_k1_zero():
    frame = textured((40, 50, 3), np.uint8)
    got = Corrector(frame.shape, np.uint8)(frame, DivisionModel(0.0, 20.0, 20.0))
    np.testing.assert_array_equal(got, frame)


def test_fill_where_no_source():
    shape = (64, 80)
    frame = np.full(shape, 200, np.uint8)
    m = model_for(shape, 0.9)  # pincushion: corners of `same` have no source
    got = Corrector(shape, np.uint8, fill=17)(frame, m)
    assert got[0, 0] == 17 and got[-1, -1] == 17
    assert got[32, 40] == 200


@pytest.mark.parametrize("dtype", DTYPES)
def test_batch_matches_single_frames(dtype):
    shape = (33, 47, 3)
    n = 5
    frames = np.stack([textured(shape, dtype, seed=s) for s in range(n)])
    models = [model_for(shape, f, (s * 0.5, -s * 0.3)) for s, f in enumerate(np.linspace(-0.6, 0.6, n))]
    corr = Corrector(shape, dtype)
    batch = corr.correct_batch(frames, models)
    for i in range(n):
        assert_close(batch[i], undistort_reference(frames[i], models[i]), dtype, f"batch frame {i}")
        np.testing.assert_array_equal(batch[i], corr(frames[i], models[i]))


def test_batch_full_geometry_is_shared():
    shape = (33, 47)
    frames = np.stack([textured(shape, np.uint8, seed=s) for s in range(3)])
    models = [model_for(shape, f) for f in (-0.5, 0.0, 0.5)]
    out = Corrector(shape, np.uint8, fit="full").correct_batch(frames, models)
    g = Geometry.full(models, 47, 33)
    assert out.shape == (3,) + g.shape
    for i in range(3):
        assert_close(out[i], undistort_reference(frames[i], models[i], g), np.uint8, f"frame {i}")


def test_device_arrays_stay_on_device():
    shape = (41, 43, 4)
    frame = textured(shape, np.uint8)
    m = model_for(shape, -0.4)
    corr = Corrector(shape, np.uint8)
    dev = cla.to_device(corr.queue, frame)
    res = corr(dev, m)
    assert isinstance(res, cla.Array)
    np.testing.assert_array_equal(res.get(), corr(frame, m))
    out = cla.empty(corr.queue, shape, np.uint8)
    assert corr(dev, m, out=out) is out
    stack = cla.to_device(corr.queue, np.stack([frame, frame]))
    res2 = corr.correct_batch(stack, [m, m])
    np.testing.assert_array_equal(res2.get()[1], corr(frame, m))


def test_out_argument_numpy():
    shape = (20, 30)
    frame = textured(shape, np.float32)
    corr = Corrector(shape, np.float32)
    out = np.empty(shape, np.float32)
    m = model_for(shape, 0.2)
    assert corr(frame, m, out=out) is out
    assert_close(out, undistort_reference(frame, m), np.float32, "out=")


def test_plan_reused_across_changing_parameters():
    """The zoom changes every frame: one plan, no rebuild, results follow the parameters."""
    shape = (48, 64, 3)
    frame = textured(shape, np.uint8)
    corr = Corrector(shape, np.uint8)
    prg = corr.program
    for frac in np.linspace(-0.8, 0.8, 9):
        m = model_for(shape, frac)
        assert_close(corr(frame, m), undistort_reference(frame, m), np.uint8, f"frac {frac}")
    assert corr.program is prg


def test_read_only_frame_and_copy_path_agree(monkeypatch):
    """Zero-copy (CPU devices) and copying paths give the same frames; read-only input is fine."""
    shape = (37, 53, 3)
    frame = textured(shape, np.uint8)
    frame.setflags(write=False)
    m = model_for(shape, -0.5)
    a = Corrector(shape, np.uint8)(frame, m)
    monkeypatch.setenv("ZOOMCORR_ZERO_COPY", "0")
    b = Corrector(shape, np.uint8)(frame, m)
    np.testing.assert_array_equal(a, b)
    assert_close(a, undistort_reference(frame, m), np.uint8, "read-only frame")
