"""Shared fixtures. The tests import the *installed* zoomcorr (``make test``
installs it first and runs from this folder, so the source tree is not on the
path), and run on the device zoomcorr chooses: PoCL here, a GPU where one is
present, or whatever ``ZOOMCORR_DEVICE`` names.
"""

import fcntl
import tempfile
from pathlib import Path

import numpy as np
import pytest

import zoomcorr

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"

#: Largest allowed difference between kernel and NumPy twin, per dtype:
#: integer types in grey levels, float32 relative to the largest value of the frame.
TOLERANCE = {np.uint8: 1, np.uint16: 1, np.float32: 1e-4}


def pytest_report_header(config):
    from zoomcorr.host.device import choose_device

    return [f"zoomcorr from {Path(zoomcorr.__file__).parent}",
            f"OpenCL device: {choose_device().name.strip()}"]


@pytest.fixture(scope="session", autouse=True)
def _installed_package():
    assert "site-packages" in zoomcorr.__file__ or "dist-packages" in zoomcorr.__file__, \
        f"tests must import the installed package, got {zoomcorr.__file__}"


@pytest.fixture
def ray_alone():
    """One test at a time, machine-wide, with Ray running: the test processes of ``make test -n 2`` and
    any other run here. A test that runs ``ray stop --force`` or kills Ray's workers by name would
    otherwise stop another test's Ray."""
    with open(Path(tempfile.gettempdir()) / "zoomcorr-tests-ray.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def assert_close(actual, expected, dtype, where=""):
    """Compare a kernel result with its twin; on failure report max, RMS and where."""
    actual = np.asarray(actual)
    assert actual.shape == expected.shape, f"shape {actual.shape} != {expected.shape}"
    assert actual.dtype == expected.dtype
    a, e = actual.astype(np.float64), expected.astype(np.float64)
    diff = np.abs(a - e)
    tol = TOLERANCE[np.dtype(dtype).type]
    if np.dtype(dtype).kind == "f":
        limit = np.full(diff.shape, tol * max(1.0, float(np.abs(e).max())))
    else:
        limit = np.full(diff.shape, float(tol))
    bad = diff > limit
    if bad.any():
        idx = np.unravel_index(np.argmax(diff - limit), diff.shape)
        raise AssertionError(
            f"{where}: {bad.sum()} of {diff.size} values differ beyond tolerance {tol}; "
            f"max {diff.max():.6g} at {idx} (kernel {a[idx]}, twin {e[idx]}), "
            f"RMS {np.sqrt(np.mean(diff ** 2)):.6g}")


def textured(shape, dtype, seed=0):
    """A smooth-plus-noise test frame of ``shape`` and ``dtype``."""
    rng = np.random.default_rng(seed)
    h, w = shape[:2]
    y, x = np.mgrid[0:h, 0:w]
    base = 0.5 + 0.25 * np.sin(x / 5.0) * np.cos(y / 7.0)
    cn = shape[2] if len(shape) == 3 else 1
    img = base[..., None] + 0.2 * rng.random((h, w, cn))
    img = img.reshape(shape)
    if np.dtype(dtype).kind == "f":
        return (img * 100).astype(dtype)
    return (img * np.iinfo(dtype).max * 0.9).astype(dtype)


def lensfun_xml(*profiles, maker="Testar", model="Zoomar 4-48mm"):
    """A one-lens lensfun database: ``profiles`` are ``(model, focal_mm, {coefficient: value})``."""
    rows = "\n".join(f'      <distortion model="{m}" focal="{f:g}" '
                     + " ".join(f'{k}="{v}"' for k, v in params.items()) + "/>" for m, f, params in profiles)
    return (f'<lensdatabase version="1">\n  <lens>\n    <maker>{maker}</maker>\n    <model>{model}</model>\n'
            f"    <calibration>\n{rows}\n    </calibration>\n  </lens>\n</lensdatabase>\n")
