"""The main job on the built-in default: ``zoomcorr demo`` / ``make demo``."""

from __future__ import annotations

import json
import statistics
import time
from importlib import resources
from pathlib import Path

import numpy as np

from .host.corrector import Corrector
from .host.imageio import atomic_output, read_image, write_image
from .host.model import DivisionModel

#: The IPOL 2014 method's estimate for the sample (zoomcorr/data/README.md).
SAMPLE_K1 = -1.851e-06


def sample_path(name="building_1_1.jpg"):
    """Path of a sample image shipped in ``zoomcorr/data``."""
    return Path(str(resources.files("zoomcorr").joinpath("data", name)))


def montage(images, height=360, gap=8):
    """Side-by-side picture of ``images`` (BGR uint8), each scaled to ``height`` rows."""
    import cv2

    tiles = []
    for img in images:
        scale = height / img.shape[0]
        tiles.append(cv2.resize(img, (round(img.shape[1] * scale), height), interpolation=cv2.INTER_AREA))
        tiles.append(np.full((height, gap, 3), 255, np.uint8))
    return np.concatenate(tiles[:-1], axis=1)


def run_demo(out_dir="demo-out", repeats=20):
    """Correct the sample photo and write before/after pictures and ``summary.json``.

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    src = sample_path()
    img = read_image(src)
    h, w = img.shape[:2]
    model = DivisionModel(SAMPLE_K1, (w - 1) / 2, (h - 1) / 2)
    results = {}
    for fit in ("same", "crop"):
        corr = Corrector(img.shape, img.dtype, fit=fit)
        corrected = corr(img, model)  # warm-up (and the result)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            corr(img, model)
            times.append(time.perf_counter() - t0)
        write_image(out / f"after_{fit}.jpg", corrected)
        results[fit] = {"output": f"after_{fit}.jpg", "size": [corrected.shape[1], corrected.shape[0]],
                        "median_ms": round(statistics.median(times) * 1e3, 3)}
    write_image(out / "before.jpg", img)
    write_image(out / "before_after.jpg",
                montage([img, read_image(out / "after_same.jpg"), read_image(out / "after_crop.jpg")]))
    summary = {
        "input": src.name, "size": [w, h],
        "model": {"k1": model.k1, "xc": model.xc, "yc": model.yc},
        "device": corr.queue.device.name.strip(),
        "fits": results,
        "montage": "before_after.jpg",
    }
    with atomic_output(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    return summary
