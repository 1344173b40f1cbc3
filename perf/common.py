"""Helpers shared by the benchmarks: timing, environment record, atomic JSON."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from ..host.tuner import round_orders

#: Where results go by default: $ZOOMCORR_RESULTS, else perf/results of the checkout the
#: command runs in, else ./zoomcorr-results (``-o DIR`` chooses another folder).
RESULTS = Path(os.environ.get("ZOOMCORR_RESULTS") or (
    Path.cwd() / "perf" / "results" if (Path.cwd() / "perf").is_dir() else Path.cwd() / "zoomcorr-results"))


def output_path(value, name):
    """A benchmark's JSON path from ``-o``: a ``.json`` file as given, else ``name`` in that folder."""
    p = Path(value) if value else RESULTS
    return p if p.suffix.lower() == ".json" else p / name


def add_output(ap, name):
    """``-o/--output DIR|FILE.json`` (default: ``name`` in :data:`RESULTS`); the plot goes beside the JSON."""
    ap.add_argument("-o", "--output", default=str(RESULTS / name), metavar="DIR|FILE.json",
                    type=lambda v: output_path(v, name),
                    help=f"results folder, or the JSON file (default {RESULTS / name}); the PNG goes beside it")


def median_time(fn, repeats=20, warmup=3, min_seconds=0.0):
    """Median wall time (s) of ``fn()`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    t_end = time.perf_counter() + min_seconds
    while len(times) < repeats or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def interleaved_times(fns, rounds=20, warmup=3):
    """Time several functions in interleaved rounds, so drifts of a shared machine hit all alike.

    Parameters
    ----------
    fns : dict
        name -> ``(fn, frames)``: ``fn()`` processes ``frames`` frames per call.
    rounds : int
        Timed calls of each function; each round calls every function once,
        in an order shuffled from round to round
        (:func:`zoomcorr.host.tuner.round_orders`).
    warmup : int
        Untimed calls of each function first.

    Returns
    -------
    dict
        name -> ``{"ms", "fps", "ms_q25", "ms_q75"}``, per frame (median and
        quartiles over the rounds).
    """
    names = list(fns)
    for name in names:
        for _ in range(warmup):
            fns[name][0]()
    times = {name: [] for name in names}
    for order in round_orders(len(names), rounds):
        for name in (names[i] for i in order):
            fn, frames = fns[name]
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) / frames)
    out = {}
    for name, ts in times.items():
        q25, med, q75 = np.percentile(ts, [25, 50, 75])
        out[name] = {"ms": med * 1e3, "fps": 1.0 / med, "ms_q25": q25 * 1e3, "ms_q75": q75 * 1e3}
    return out


def environment(queue=None):
    """What the figures were measured on: machine, device, driver, versions."""
    import cv2
    import pyopencl as cl

    env = {"machine": platform.machine(), "processor": platform.processor() or platform.machine(),
           "cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
           "opencv": cv2.__version__, "opencv_threads": cv2.getNumThreads(),
           "pyopencl": cl.VERSION_TEXT, "pocl_max_pthread_count": os.environ.get("POCL_MAX_PTHREAD_COUNT")}
    from ..host.cpu import cpu_summary

    env["cpu"] = cpu_summary()
    if queue is not None:
        d = queue.device
        env.update(device=d.name.strip(), device_type=cl.device_type.to_string(d.type),
                   platform=d.platform.name.strip(), platform_version=d.platform.version.strip(),
                   driver=d.driver_version.strip(), device_version=d.version.strip(),
                   compute_units=d.max_compute_units, kernel_config=kernel_configs(queue))
    return env


def kernel_configs(queue):
    """The corrector kernel's shape in use for uint8 gray and BGR on ``queue``'s device, and where it came from."""
    from ..host.corrector import Corrector
    from ..host.tuner import tuned_entry

    out = {}
    for name, shape in (("uint8_gray", (8, 8)), ("uint8_bgr", (8, 8, 3))):
        corr = Corrector(shape, np.uint8, context=queue.context, queue=queue, backend="opencl")
        info = corr.build_info()
        out[name] = {**corr.config.to_dict(), "gathers_in_use": info["gathers"], "compiler_isa": info["isa"],
                     "from": "tuner" if tuned_entry(queue.device, np.uint8, len(shape) == 3 and 3 or 1)
                     else "device default"}
    return out


def write_json(path, data):
    """Write JSON atomically (temporary file, then rename)."""
    from ..host.imageio import output_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with output_file(path, suffixes=(".json",)) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")
    return path


def save_figure(fig, path, dpi=90):
    """Save a matplotlib figure atomically as PNG and close it."""
    import matplotlib.pyplot as plt

    from ..host.imageio import output_file

    path = Path(path)
    with output_file(path, suffixes=(".png",)) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path


def finish_figure(fig, ax, title, path, legend_size=8):
    """Title, legend and layout of a one-axes benchmark figure; saved as :func:`save_figure` does."""
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=legend_size)
    fig.tight_layout()
    return save_figure(fig, path)


def lensfun_parser(doc, name):
    """The argument parser of a benchmark over lensfun's database: ``--db`` and ``-o``."""
    import argparse

    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--db", help="lensfun XML file or folder (default: the system's)")
    add_output(ap, name)
    return ap
