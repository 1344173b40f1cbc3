"""The tuned kernel's shapes, the autotuner and its cache, and a clean cold start."""

import json
import os
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from conftest import assert_close, textured
from zoomcorr.host.device import build_logs, build_program, default_context
from zoomcorr.host.kernelconfig import RUN_WIDTHS, KernelConfig
from zoomcorr.host.reference import undistort_reference

from zoomcorr import Corrector, DivisionModel


def _model(shape, frac, k2_frac=0.0):
    h, w = shape[:2]
    c = ((w - 1) / 2 + 0.6, (h - 1) / 2 - 0.4)
    base = DivisionModel(0, *c)
    r = base.r_max(w, h)
    return DivisionModel(frac * base.k1_limit(w, h), *c, k2=k2_frac / r ** 4).check_domain(w, h)


@pytest.mark.parametrize("run", RUN_WIDTHS)
@pytest.mark.parametrize("runs", [1, 3])
@pytest.mark.parametrize("gather", [True, False], ids=["gather", "lane-loads"])
@pytest.mark.parametrize("shape", [(41, 77, 3), (23, 70), (19, 45, 4)])
def test_every_shape_matches_the_twin(run, runs, gather, shape):
    """Every shape builds and computes the twin's result here, whether or not this CPU prefers it."""
    _, queue = default_context()
    cfg = KernelConfig("tuned", run, runs, gather, (8, 4))
    frame = textured(shape, np.uint8, seed=run + runs)
    corr = Corrector(shape, np.uint8, fill=7, config=cfg)
    for m in (_model(shape, -0.45), _model(shape, 0.3), _model(shape, -0.3, 0.15)):
        assert_close(corr(frame, m), undistort_reference(frame, m, fill=7, nodes=True), np.uint8,
                     f"{cfg.short()} {shape} {m}")


def test_shapes_the_kernel_cannot_build_are_refused_in_one_line():
    from zoomcorr.host.errors import InputError

    for args, words in [((3, 4), "must be 4, 8 or 16 pixels, got 3"), ((8, 9), "must be 1..8, got 9"),
                        ((4, 7), "take 1-6 or 8 runs per work-item")]:
        with pytest.raises(InputError, match=words) as err:
            KernelConfig("tuned", *args, False, (8, 4))
        assert "\n" not in str(err.value)


@pytest.mark.parametrize("dtype", [np.uint16, np.float32])
@pytest.mark.parametrize("run", RUN_WIDTHS)
def test_wide_pixel_types_in_every_width(dtype, run):
    shape = (29, 53, 3)
    frame = textured(shape, dtype, seed=2)
    corr = Corrector(shape, dtype, config=KernelConfig("tuned", run, 2, False, (8, 4)))
    for m in (_model(shape, -0.4), _model(shape, 0.35, -0.1)):
        assert_close(corr(frame, m), undistort_reference(frame, m, nodes=True), dtype, f"run {run} {dtype.__name__}")


@pytest.mark.parametrize("run", [8, 16])
@pytest.mark.parametrize("channels", [1, 3])
def test_8_and_16_wide_shapes_build_without_compiler_output(run, channels):
    """No shape warns on this machine, whatever its ISA (on AVX2 a 16-wide vector passed
    to a function used to change the ABI, and the compiler said so on every build)."""
    ctx, _ = default_context()
    for gather in (True, False):
        cfg = KernelConfig("tuned", run, 4, gather, (16, 8))
        defines = cfg.defines(np.uint8, channels)
        defines["ZC_UNCACHED"] = f"{os.getpid()}{time.time_ns()}"    # a real build, never a cached binary
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            build_program(ctx, cfg.source, defines)
        options = tuple(f"-D{k}={v}" for k, v in sorted(defines.items()))
        assert build_logs()[(cfg.source, options)] == "", build_logs()[(cfg.source, options)]


def test_search_kernel_builds_without_compiler_output():
    from zoomcorr.calib.vote_engine import OpenCLVoteEngine

    ctx, _ = default_context()
    defines = {**OpenCLVoteEngine.defines(top_n=24, cpu=True), "ZC_UNCACHED": f"{os.getpid()}{time.time_ns()}"}
    build_program(ctx, "vote.cl", defines)
    options = tuple(f"-D{k}={v}" for k, v in sorted(defines.items()))
    assert build_logs()[("vote.cl", options)] == ""


def test_candidates_follow_the_device():
    _, queue = default_context()
    cands = KernelConfig.candidates(queue.device, np.uint8)
    assert cands[0] == KernelConfig.default_for(queue.device, np.uint8)
    assert len(set(cands)) == len(cands) >= 3
    assert all(c.run <= cands[0].run for c in cands)            # nothing wider than the device's vectors
    assert any(not c.gather for c in cands)
    assert not any(c.gather for c in KernelConfig.candidates(queue.device, np.float32))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    from zoomcorr.host import tuner

    monkeypatch.setenv("ZOOMCORR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(tuner, "_memo", {})
    monkeypatch.setattr(tuner, "_warned", set())
    return tmp_path / tuner.CACHE_NAME


def test_tune_keeps_the_fastest_and_later_correctors_use_it(cache):
    from zoomcorr.host.tuner import tune, tuned_config

    _, queue = default_context()
    res = tune(np.uint8, 1, shape=(96, 160))
    assert [r["ms"] for r in res["table"]] and res["config"] == min(res["table"], key=lambda r: r["ms"])["config"]
    # each shape timed on k2 = 0 and k2 != 0 frames, scored by the mean (k2 frames take the nodes)
    assert all(r["ms_k1"] > 0 and r["ms_k2"] > 0 and abs(r["ms"] - (r["ms_k1"] + r["ms_k2"]) / 2) < 1e-3
               for r in res["table"])
    doc = json.loads(cache.read_text())
    assert doc["format"] == "zoomcorr-tuning" and res["key"] in doc["entries"]
    assert oct(cache.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    kept = tuned_config(queue.device, np.uint8, 1)
    assert kept == KernelConfig.from_dict(res["config"])
    assert Corrector((30, 40), np.uint8).config == kept
    assert Corrector((30, 40, 3), np.uint8).config == KernelConfig.default_for(queue.device, np.uint8)
    assert res["cpu"]["isa"] and res["cpu"]["model"]


def _umask():
    u = os.umask(0)
    os.umask(u)
    return u


@pytest.mark.parametrize("text", ["{not json", '{"format": "other", "entries": {}}',
                                  '{"format": "zoomcorr-tuning", "version": 99, "entries": {}}'])
def test_a_corrupt_or_foreign_cache_is_one_warning(cache, text):
    from zoomcorr.host.tuner import tuned_config

    cache.write_text(text)
    _, queue = default_context()
    with pytest.warns(RuntimeWarning, match="ignoring the tuning cache") as rec:
        assert tuned_config(queue.device, np.uint8, 3) is None
        assert tuned_config(queue.device, np.uint8, 1) is None
    assert len(rec) == 1
    assert Corrector((20, 30, 3), np.uint8).config == KernelConfig.default_for(queue.device, np.uint8)


def test_a_long_job_tunes_once_at_first_use(cache, monkeypatch):
    from zoomcorr.host import tuner

    monkeypatch.setattr(tuner, "TUNE_SHAPE", (64, 96))
    monkeypatch.setenv("ZOOMCORR_TUNE", "1")
    monkeypatch.delenv("ZOOMCORR_KERNEL", raising=False)
    Corrector((20, 30, 4), np.uint8, tune=True)
    first = json.loads(cache.read_text())["entries"]
    assert len(first) == 1
    Corrector((20, 30, 4), np.uint8, tune=True)                     # kept: not tuned again
    assert json.loads(cache.read_text())["entries"] == first
    monkeypatch.setenv("ZOOMCORR_TUNE", "0")
    Corrector((20, 30), np.uint16, tune=True)
    assert len(json.loads(cache.read_text())["entries"]) == 1


def _cold_env(tmp_path):
    env = dict(os.environ)
    for name in ("POCL_CACHE_DIR", "XDG_CACHE_HOME", "ZOOMCORR_CACHE_DIR"):
        env[name] = str(tmp_path / name.lower())
    env.pop("PYOPENCL_NO_CACHE", None)
    env.pop("PYOPENCL_COMPILER_OUTPUT", None)
    return env


def test_cold_cache_correct_prints_only_its_result(tmp_path):
    """A new user's first command: every cache empty, nothing on stderr, one line on stdout."""
    import cv2

    img = textured((240, 320, 3), np.uint8, seed=4)
    cv2.imwrite(str(tmp_path / "in.png"), img)
    env = _cold_env(tmp_path)
    exe = os.path.join(os.path.dirname(sys.executable), "zoomcorr")
    for _ in range(2):                                        # cold, then warm
        (tmp_path / "out.png").unlink(missing_ok=True)
        r = subprocess.run([exe, "correct", str(tmp_path / "in.png"), "-o", str(tmp_path / "out.png"),
                            "--k1", "-1e-6"], capture_output=True, text=True, env=env, timeout=300)
        assert r.returncode == 0 and r.stderr == "", r.stderr
        assert len(r.stdout.strip().splitlines()) == 1 and "out.png" in r.stdout
    assert not (tmp_path / "zoomcorr_cache_dir" / "tuning.json").exists()   # one image: no tuning


def test_tune_command_prints_its_table(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "zoomcorr")
    env = dict(os.environ, ZOOMCORR_CACHE_DIR=str(tmp_path))
    r = subprocess.run([exe, "tune", "--channels", "1", "--size", "120x80", "--json"], capture_output=True,
                       text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "ms/frame" in r.stdout and "fastest:" in r.stdout and "vector ISA" in r.stdout
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res[0]["frame"] == [80, 120] and (tmp_path / "tuning.json").is_file()
