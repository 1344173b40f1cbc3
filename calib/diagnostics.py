"""Diagnostic pictures of an estimate: edges, lines, the corrected image, votes against k1."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..host.corrector import Corrector
from ..host.imageio import output_file, write_image
from .edges import detect_edges, to_gray_float
from .refine import group_points
from .search import DEFAULT_CONFIG, SearchConfig, subsample
from .vote_engine import OpenCLVoteEngine


def _bgr(image):
    g = image
    if g.dtype != np.uint8:
        g = np.clip(to_gray_float(g), 0, 255).astype(np.uint8)
    if g.ndim == 2:
        g = np.repeat(g[:, :, None], 3, axis=2)
    return np.ascontiguousarray(g[:, :, :3])


def save_diagnostics(image, est, out_dir, config: SearchConfig = DEFAULT_CONFIG, sweep=201):
    """Write ``edges.png``, ``lines.png``, ``corrected.png`` and ``votes_k1.png`` to ``out_dir``.

    ``votes_k1.png`` is the paper's Fig. 3: the linearity votes against k1 at
    the estimated centre. Returns the paths written.
    """
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bgr = _bgr(image)
    h, w = bgr.shape[:2]
    edges = detect_edges(image)
    model = est.model
    written = []

    pic = (bgr * 0.35).astype(np.uint8)
    p = np.rint(edges.points).astype(int)
    pic[p[:, 1], p[:, 0]] = (0, 255, 255)
    written.append(write_image(out / "edges.png", pic))

    corr = Corrector(bgr.shape, np.uint8)
    corrected = corr(bgr, model)
    groups = group_points(edges, model, config)
    pic = (corrected * 0.6).astype(np.uint8)
    u = model.undistort_points(edges.points)
    rng = np.random.default_rng(1)
    colours = rng.integers(64, 256, size=(max(1, groups.max() + 1), 3))
    for q in range(groups.max() + 1):
        pts = u[groups == q]
        if len(pts) < 2:
            continue
        c = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
        t = (pts - c) @ vt[0]
        a, b = c + t.min() * vt[0], c + t.max() * vt[0]
        cv2.line(pic, tuple(np.rint(a).astype(int)), tuple(np.rint(b).astype(int)),
                 tuple(int(v) for v in colours[q]), 2, cv2.LINE_AA)
    written.append(write_image(out / "lines.png", pic))
    written.append(write_image(out / "corrected.png", corrected))

    kmax = model.k1_limit(w, h)
    ks = np.linspace(-0.999 * kmax, 0.999 * kmax, sweep)
    engine = OpenCLVoteEngine(subsample(edges, config.max_points), config)
    votes = engine.votes(np.column_stack([ks, np.full(sweep, est.xc), np.full(sweep, est.yc)]))
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(ks, votes, lw=1.2)
    ax.axvline(est.k1, color="C3", lw=1, ls="--", label=f"estimate k1 = {est.k1:.4g}")
    ax.set_xlabel("k1 (px$^{-2}$)")
    ax.set_ylabel("linearity votes")
    ax.set_title(f"votes against k1 at centre ({est.xc:.1f}, {est.yc:.1f})")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    with output_file(out / "votes_k1.png") as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    written.append(out / "votes_k1.png")
    return written
