"""The autotuner: the fastest shape of the tuned kernel on this device, timed once and kept.

As FFTW keeps its wisdom and CLBlast its tuning database, zoomcorr times a
few shapes of ``kernels/undistort.cl`` (:meth:`KernelConfig.candidates`:
runs per work-item, gathers or lane loads, run width) on a frame of real size
with the parameters changing every call, all of them in interleaved rounds
(a shared machine's drift then favours none), and keeps the fastest per
(device, driver, kernel compiler target, kernel source, pixel type,
channels) in ``tuning.json`` in the user's cache folder
(``ZOOMCORR_CACHE_DIR`` overrides; :func:`zoomcorr.host.cache.cache_dir`). Later processes
read it: :meth:`KernelConfig.for_device` returns the kept shape.

When it runs: ``zoomcorr tune`` on purpose (every candidate, and it prints
the table); the long jobs (video correction, the raw pipe, the GStreamer
element, batch workers) at their first use of a key the cache lacks, within
a time budget of about two seconds of timing (the device's default shape
is always one of the timed; see :func:`ensure_tuned`). A plain ``Corrector``
and a one-image ``zoomcorr correct`` never wait for tuning: they take the
kept shape or the device's default. ``ZOOMCORR_TUNE=0`` turns tuning at
first use off. A corrupt or foreign cache file is ignored with one
warning and rewritten by the next tuning, never fatal.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from .cache import cache_dir, write_json
from .errors import InputError

CACHE_VERSION = 1
CACHE_NAME = "tuning.json"
#: The frame the tuner times on when none is given: 1080p, the common case.
TUNE_SHAPE = (1080, 1920)
#: Seconds of tuning at a long job's first use (candidates after the first
#: two are built while half the budget lasts; then all built are timed).
FIRST_USE_BUDGET_S = 2.0

_lock = threading.Lock()
_memo = {}          # path -> entries, read once per process
_warned = set()


def cache_path():
    return cache_dir() / CACHE_NAME


@functools.lru_cache(maxsize=1)
def _source_digest():
    from .device import kernel_source

    return hashlib.sha256(kernel_source("undistort.cl").encode()).hexdigest()[:12]


def device_key(device, dtype, channels):
    """The cache key: platform, device, its compiler target and driver, kernel source, pixel type, channels.

    PoCL's device version names the compiler's CPU target (e.g. ``znver3``,
    ``skylake-avx512``), so a key never crosses to another ISA.
    """
    p = device.platform
    parts = (p.name, p.version, device.name, device.version, device.driver_version,
             f"undistort.cl@{_source_digest()}", np.dtype(dtype).name, f"cn{int(channels)}")
    return " | ".join(str(v).strip() for v in parts)


def _warn_once(path, why):
    if path not in _warned:
        _warned.add(path)
        warnings.warn(f"ignoring the tuning cache {path} ({why}); the next tuning rewrites it",
                      RuntimeWarning, stacklevel=3)


def _read(path):
    """The cache's entries, {} when it is missing; a corrupt or foreign file warns once and counts as empty."""
    key = str(path)
    if key in _memo:
        return _memo[key]
    entries = {}
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        text = None
    except OSError as exc:
        _warn_once(key, f"unreadable: {exc.strerror or exc}")
        text = None
    if text is not None:
        try:
            doc = json.loads(text)
            if not isinstance(doc, dict) or doc.get("format") != "zoomcorr-tuning":
                raise ValueError("not a zoomcorr tuning file")
            if doc.get("version") != CACHE_VERSION:
                raise ValueError(f"version {doc.get('version')!r}, this zoomcorr reads {CACHE_VERSION}")
            entries = doc["entries"]
            if not isinstance(entries, dict):
                raise ValueError("'entries' is not an object")
        except (ValueError, KeyError, TypeError) as exc:
            _warn_once(key, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
            entries = {}
    _memo[key] = entries
    return entries


def _write(path, entries):
    write_json(path, {"format": "zoomcorr-tuning", "version": CACHE_VERSION, "entries": entries})
    _memo[str(path)] = entries


def tuned_entry(device, dtype, channels):
    """The cache's entry for this device, pixel type and channel count, or None."""
    with _lock:
        e = _read(cache_path()).get(device_key(device, dtype, channels))
    return e if isinstance(e, dict) else None


def tuned_config(device, dtype, channels):
    """The kept fastest :class:`KernelConfig`, or None where nothing (valid) is kept."""
    from .kernelconfig import KernelConfig

    e = tuned_entry(device, dtype, channels)
    if e is None:
        return None
    try:
        return KernelConfig.from_dict(e.get("config"))
    except InputError:
        _warn_once(str(cache_path()), "an entry is not a kernel configuration")
        return None


def _test_frames(shape, dtype, n=4):
    rng = np.random.default_rng(1)
    h, w = shape[:2]
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    base = 0.5 + 0.3 * np.sin(x / 9.0) * np.cos(y / 13.0)
    frames = []
    for _ in range(n):
        img = base.reshape(h, w, *([1] * (len(shape) - 2))) + 0.2 * rng.random(shape, np.float32)
        if np.dtype(dtype).kind == "f":
            frames.append(img.astype(dtype))
        else:
            frames.append((img.clip(0, 1) * np.iinfo(dtype).max).astype(dtype))
    return frames


#: The k2 of a sweep's k2 frames in units of 1 / r_max^4, its sign alternating frame by frame (the
#: tuner's and the corrector benchmark's sweeps)
SWEEP_K2 = 0.12


def with_k2(models, w, h):
    """``models`` with a second coefficient of SWEEP_K2 / r_max^4 (r_max of a w x h frame from its
    centre), its sign alternating model by model."""
    from .model import DivisionModel

    r4 = DivisionModel(0, (w - 1) / 2, (h - 1) / 2).r_max(w, h) ** 4
    return [DivisionModel(m.k1, m.xc, m.yc, k2=SWEEP_K2 * (-1) ** i / r4) for i, m in enumerate(models)]


def _sweep(w, h, n=8, k2=False):
    """A zoom sweep from barrel to pincushion; with ``k2``, :func:`with_k2` of it (k2 frames take the
    kernel's nodes, whose speed the shape changes too)."""
    from .model import DivisionModel

    c = ((w - 1) / 2, (h - 1) / 2)
    kmax = DivisionModel(0, *c).k1_limit(w, h)
    models = [DivisionModel(f * kmax, c[0] + 2 * np.sin(i), c[1]) for i, f in enumerate(np.linspace(-0.5, 0.3, n))]
    return with_k2(models, w, h) if k2 else models


def _planned(config, shape, dtype, context, queue, frames, models, out):
    """A Corrector of ``config``, built and launched twice (PoCL compiles at the first launch), and the
    seconds that took."""
    from .corrector import Corrector

    t0 = time.perf_counter()
    corr = Corrector(shape, dtype, context=context, queue=queue, config=config, backend="opencl")
    corr(frames[0], models[0], out=out)
    build_s = time.perf_counter() - t0
    corr(frames[1], models[1], out=out)
    return corr, build_s


def round_orders(n, rounds):
    """The order of each of ``rounds`` interleaved timing rounds over ``n`` contenders: shuffled per
    round (seeded: the same orders on every run), so that none always comes first in a round (reading
    the round's frame from memory, the later ones finding it in the cache) or after the same other (one
    after a single-threaded contender finds the OpenCL device's worker threads asleep). The tuner's
    and the benchmarks' rounds."""
    rng = np.random.default_rng(0)
    return [rng.permutation(n) for _ in range(rounds)]


def interleaved_ms(correctors, frames, models, out, calls=15):
    """Median ms per frame of each Corrector over a zoom sweep, timed in interleaved rounds (each round
    calls each once, in the order of :func:`round_orders`), so that a shared machine's drift hits every
    candidate alike."""
    times = [[] for _ in correctors]
    for i, order in enumerate(round_orders(len(correctors), calls)):
        f, m = frames[i % len(frames)], models[i % len(models)]
        for j in order:
            a = time.perf_counter()
            correctors[j](f, m, out=out)
            times[j].append(time.perf_counter() - a)
    return [float(np.median(t)) * 1e3 for t in times]


def tune(dtype=np.uint8, channels=3, shape=None, context=None, queue=None, budget_s=None, save=True,
         progress=None):
    """Time the candidate shapes on a real-size frame and keep the fastest.

    Each shape is timed over two zoom sweeps, one with k2 = 0 and one with k2 != 0, in interleaved
    rounds; its score (``ms``) is the mean of the two medians, so that a shape quick on one kind of
    frame only is not kept.

    Parameters
    ----------
    dtype, channels
        The frames the result is for (the cache key has both).
    shape : (H, W), optional
        The frame size timed; 1080p by default.
    budget_s : float, optional
        Build no new candidate once half of this many seconds have passed
        (the first two are always built); None: every candidate. The built
        ones are then timed in interleaved rounds.
    save : bool
        Keep the result in the cache.
    progress : callable, optional
        Called with each table row as it is timed.

    Returns
    -------
    dict
        ``{"key", "config" (the fastest, as a dict), "table": [{"config", "build_s", "ms_k1", "ms_k2", "ms"}],
        "frame", ...}``
    """
    from .device import device_kind
    from .kernelconfig import KernelConfig
    from .pixels import frame_layout

    context, queue = _context_queue(context, queue)
    device = queue.device
    if device_kind(device) != "cpu":
        raise InputError(f"the tuner shapes the CPU kernel; {device.name.strip()} runs the portable one")
    h, w = shape or TUNE_SHAPE
    frame_shape = (h, w) if channels == 1 else (h, w, channels)
    frame_layout(frame_shape, dtype)
    start = time.perf_counter()
    frames = _test_frames(frame_shape, dtype)
    sweeps = {"k1": _sweep(w, h), "k2": _sweep(w, h, k2=True)}
    out = np.empty(frame_shape, dtype)
    built = []
    for i, cfg in enumerate(KernelConfig.candidates(device, dtype)):
        if budget_s is not None and i >= 2 and time.perf_counter() - start > budget_s / 2:
            break
        built.append((cfg, *_planned(cfg, frame_shape, dtype, context, queue, frames, sweeps["k1"], out)))
    timed = {tag: interleaved_ms([c for _, c, _ in built], frames, models, out) for tag, models in sweeps.items()}
    rows = []
    for (cfg, _, build_s), k1_ms, k2_ms in zip(built, timed["k1"], timed["k2"]):
        row = {"config": cfg.to_dict(), "short": cfg.short(), "build_s": round(build_s, 3),
               "ms_k1": round(k1_ms, 3), "ms_k2": round(k2_ms, 3), "ms": round((k1_ms + k2_ms) / 2, 3)}
        rows.append(row)
        if progress is not None:
            progress(row)
    best = min(rows, key=lambda r: r["ms"])
    from .. import __version__
    from .cpu import cpu_summary

    result = {"key": device_key(device, dtype, channels), "config": best["config"], "table": rows,
              "frame": list(frame_shape), "dtype": np.dtype(dtype).name, "cpu": cpu_summary(),
              "seconds": round(time.perf_counter() - start, 2), "zoomcorr": __version__,
              "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if save:
        with _lock:
            path = cache_path()
            entries = dict(_read(path))
            entries[result["key"]] = result
            _write(path, entries)
    return result


def first_use_tuning():
    """Whether long jobs tune at their first use of a key (``ZOOMCORR_TUNE``, default on)."""
    return os.environ.get("ZOOMCORR_TUNE", "1").strip().lower() not in ("0", "off", "no", "false")


def ensure_tuned(dtype, channels, context=None, queue=None):
    """Tune for (this device, ``dtype``, ``channels``) unless kept or turned off; a long job calls it first.

    CPU devices only (GPUs run the portable kernel); never raises for a
    timing problem, which leaves the device's default in use.
    """
    from .device import device_kind

    if not first_use_tuning() or os.environ.get("ZOOMCORR_KERNEL"):
        return None
    context, queue = _context_queue(context, queue)
    device = queue.device
    if device_kind(device) != "cpu" or tuned_entry(device, dtype, channels) is not None:
        return None
    try:
        return tune(dtype, channels, context=context, queue=queue, budget_s=FIRST_USE_BUDGET_S)
    except Exception as exc:  # noqa: BLE001 - tuning only speeds things up: the default shape serves
        warnings.warn(f"tuning the kernel failed ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                      "the device's default shape is used", RuntimeWarning, stacklevel=2)
        return None


def _context_queue(context, queue):
    """The context and queue to tune on: the given ones, else the default device's."""
    from .device import default_context

    if context is None:
        context, default_queue = default_context()
        return context, queue or default_queue
    if queue is None:
        import pyopencl as cl
        queue = cl.CommandQueue(context)
    return context, queue
