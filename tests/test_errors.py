"""Bad input to the corrector: the package's error type, with a clear message."""

import numpy as np
import pytest

import zoomcorr
from zoomcorr import Corrector, DivisionModel, DomainError, InputError, ZoomcorrError

SHAPE = (24, 32, 3)
GOOD = DivisionModel(-1e-4, 15.5, 11.5)


@pytest.fixture(scope="module")
def corr():
    return Corrector(SHAPE, np.uint8)


@pytest.mark.parametrize("frame,match", [
    (np.zeros(SHAPE, np.float64), r"must be uint8 \(24, 32, 3\).*got float64 \(24, 32, 3\)"),
    (np.zeros((24, 32), np.uint8), r"got uint8 \(24, 32\)"),
    (np.zeros((24, 32, 2), np.uint8), r"got uint8 \(24, 32, 2\)"),
    (np.zeros((0, 0, 3), np.uint8), r"got uint8 \(0, 0, 3\)"),
    ([[1, 2], [3, 4]], r"NumPy or pyopencl array, got list"),
])
def test_wrong_frame(corr, frame, match):
    with pytest.raises(InputError, match=match):
        corr(frame, GOOD)


def test_non_contiguous(corr):
    big = np.zeros((24, 64, 3), np.uint8)
    with pytest.raises(InputError, match="C-contiguous"):
        corr(big[:, ::2], GOOD)


def test_k1_outside_domain(corr):
    with pytest.raises(DomainError, match=r"k1 = 0.01 px\^-2 is outside"):
        corr(np.zeros(SHAPE, np.uint8), DivisionModel(0.01, 15.5, 11.5))


def test_nan_parameters():
    with pytest.raises(InputError, match="k1 must be finite, got nan"):
        DivisionModel(float("nan"), 1.0, 1.0)


def test_model_type(corr):
    with pytest.raises(InputError, match="model must be a DivisionModel"):
        corr(np.zeros(SHAPE, np.uint8), (1e-7, 1, 1))


@pytest.mark.parametrize("shape,dtype,match", [
    ((24, 32), np.float64, r"uint8, uint16 or float32.*got float64 \(24, 32\)"),
    ((24, 32, 5), np.uint8, r"got uint8 \(24, 32, 5\)"),
    ((0, 32), np.uint8, "at least 2x2"),
    ((24,), np.uint8, r"got uint8 \(24,\)"),
    ((40000, 30000, 3), np.uint8, r"32-bit offsets, so at most 2\*\*31 - 1"),
])
def test_bad_plan(shape, dtype, match):
    with pytest.raises(InputError, match=match):
        Corrector(shape, dtype)


@pytest.mark.parametrize("fill", [300, -1, [1, 2], float("nan")])
def test_bad_fill(fill):
    with pytest.raises(InputError, match="fill"):
        Corrector(SHAPE, np.uint8, fill=fill)


def test_bad_out(corr):
    with pytest.raises(InputError, match="out must be"):
        corr(np.zeros(SHAPE, np.uint8), GOOD, out=np.zeros((2, 2), np.uint8))


def test_batch_mismatch(corr):
    with pytest.raises(InputError, match=r"\(3, 24, 32, 3\)"):
        corr.correct_batch(np.zeros((2,) + SHAPE, np.uint8), [GOOD] * 3)
    with pytest.raises(InputError, match="at least one"):
        corr.correct_batch(np.zeros((0,) + SHAPE, np.uint8), [])


def test_error_hierarchy():
    assert issubclass(InputError, ValueError) and issubclass(InputError, ZoomcorrError)
    assert issubclass(DomainError, InputError)
    assert issubclass(zoomcorr.DeviceError, RuntimeError)


def test_no_device_matches(monkeypatch):
    from zoomcorr.host.device import choose_device

    with pytest.raises(zoomcorr.DeviceError, match="matches no OpenCL device"):
        choose_device("no-such-device-xyz")


def test_no_platform_message(monkeypatch):
    from zoomcorr.host import device

    monkeypatch.setattr(device, "list_devices", lambda: [])
    with pytest.raises(zoomcorr.DeviceError, match="pip install pocl-binary-distribution"):
        device.choose_device()


def test_kernel_build_failure_reports_options_and_log():
    from zoomcorr.host.device import build_program, default_context

    ctx, _ = default_context()
    with pytest.raises(zoomcorr.KernelBuildError, match="-DCN=2") as info:
        build_program(ctx, "undistort.cl", {"PIXEL_T": "uchar", "CN": 2})
    assert "CN must be 1, 3 or 4" in str(info.value)


def test_every_name_the_readme_api_cites_exists():
    """README's API section names only names that import."""
    import importlib
    import re
    from pathlib import Path

    import zoomcorr

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    api = text[text.index("## The API in five lines"):text.index("## Command line")]
    names = set(re.findall(r"`(zoomcorr(?:\.\w+)+)", api))
    assert len(names) > 10
    for dotted in sorted(names):
        parts = dotted.split(".")
        for cut in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            for attr in parts[cut:]:
                assert hasattr(obj, attr), f"README cites {dotted}, which does not exist"
                obj = getattr(obj, attr)
            break
    for name in zoomcorr.__all__:
        assert getattr(zoomcorr, name) is not None
