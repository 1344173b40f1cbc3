"""calib/refine.py: straightness residuals, the line grouping, the Levenberg-Marquardt fit and its covariance."""

import math

import numpy as np
import pytest
from zoomcorr.calib.edges import Edges
from zoomcorr.calib.refine import (
    _segments,
    merge_collinear,
    refine,
    robust_cost,
    straightness_residuals,
)

from zoomcorr import DivisionModel

W, H = 640, 480


def straight_lines(model, n_lines=10, per_line=60, noise=0.0, seed=0):
    """Points of straight scene lines (both orientations) as ``model`` shows them, and their line."""
    rng = np.random.default_rng(seed)
    pts, grp = [], []
    t = np.linspace(0.05, 0.95, per_line)
    for q in range(n_lines):
        if q % 2:
            line = np.column_stack([np.full(per_line, W * (q + 0.5) / n_lines), t * H])
        else:
            line = np.column_stack([t * W, np.full(per_line, H * (q + 0.5) / n_lines)])
        d = model.distort_points(line)
        pts.append(d + rng.normal(0, noise, d.shape))
        grp.append(np.full(per_line, q))
    return np.concatenate(pts), np.concatenate(grp)


def test_residuals_vanish_under_the_true_model_only():
    true = DivisionModel(-2e-6, 330.0, 236.0, k2=1e-13)
    p, g = straight_lines(true)
    assert np.abs(straightness_residuals(p, g, true, 10)).max() < 1e-6
    assert np.abs(straightness_residuals(p, g, DivisionModel(0.0, 330.0, 236.0), 10)).max() > 1.0


@pytest.mark.parametrize("fit_k2", [False, True])
def test_refine_recovers_the_model_from_known_lines(fit_k2):
    true = DivisionModel(-2.2e-6, 335.0, 230.0, k2=2e-13 if fit_k2 else 0.0)
    p, g = straight_lines(true, noise=0.05)
    r = refine(Edges.of_points(p, (H, W)), DivisionModel(0.0, (W - 1) / 2, (H - 1) / 2), fit_centre=True,
               fit_k2=fit_k2, groups=g)
    m = r.model
    assert m.k1 == pytest.approx(true.k1, rel=0.02)
    assert abs(m.xc - true.xc) < 1.0 and abs(m.yc - true.yc) < 1.0
    assert r.residual_rms == pytest.approx(0.05, rel=0.3)
    # the covariance: the truth within a few standard deviations
    assert abs(m.k1 - true.k1) < 5 * r.param_std[0]
    assert len(r.param_std) == (4 if fit_k2 else 3)


def test_uncertainty_shrinks_with_more_points():
    true = DivisionModel(-2e-6, 330.0, 236.0)
    stds = []
    for per_line in (20, 80):
        p, g = straight_lines(true, per_line=per_line, noise=0.1)
        r = refine(Edges.of_points(p, (H, W)), true, fit_centre=True, groups=g)
        stds.append(r.param_std[1])
    assert stds[1] < 0.7 * stds[0]


def test_fixed_centre_stays_put():
    true = DivisionModel(-2e-6, 330.0, 236.0)
    p, g = straight_lines(true, noise=0.05)
    start = DivisionModel(0.0, 319.5, 239.5)
    r = refine(Edges.of_points(p, (H, W)), start, fit_centre=False, groups=g)
    assert (r.model.xc, r.model.yc) == (319.5, 239.5) and r.model.k1 < 0


def test_robust_cost_downweights_outliers():
    true = DivisionModel(-2e-6, 330.0, 236.0)
    p, g = straight_lines(true)
    e = Edges.of_points(p, (H, W))
    c0, n = robust_cost(e, g, true)
    p2 = p.copy()
    p2[5] += [0.0, 50.0]          # one point far off its line
    c1, _ = robust_cost(Edges.of_points(p2, (H, W)), g, true)
    assert n == len(p) and c0 < 1e-9
    # Huber: linear, not quadratic, in the outlier's distance (its line's fit moves a little too)
    assert 50.0 < c1 < 0.1 * 50.0 ** 2


def test_merge_collinear_joins_pieces_of_one_line_and_keeps_parallel_ones_apart():
    x = np.linspace(0, 600, 301)
    pieces = [np.column_stack([x[i:i + 100], 100 + 0 * x[i:i + 100]]) for i in (0, 100, 200)]
    parallel = np.column_stack([x[:150], np.full(150, 103.0)])
    u = np.concatenate(pieces + [parallel])
    groups = np.concatenate([np.full(100, 0), np.full(100, 1), np.full(100, 2), np.full(150, 3)])
    out = merge_collinear(u, groups)
    assert len(set(out[:300])) == 1 and out[300] != out[0]
    assert math.isclose(len(np.unique(out)), 2)


def test_segments_cut_at_gaps_split_thin_lines_by_polarity_and_drop_short_pieces():
    """Each Hough line's points: cut where they lie over max_gap apart along the line, a thin line's
    two sides (opposite polarity, each straight, together not) apart, a chessboard row (polarity
    alternating along one line) whole, pieces under min_points dropped; numbered line by line."""
    pts, nrm, grp = [], [], []

    def add(x, y, nx, ny, g):
        n = len(x)
        pts.append(np.column_stack([x, np.broadcast_to(y, n)]) if np.ndim(y) == 0 else np.column_stack([x, y]))
        nrm.append(np.column_stack([np.broadcast_to(nx, n), np.broadcast_to(ny, n)]))
        grp.append(np.full(n, g))

    a = np.arange(40.0)
    add(a, 100.0, 0.0, 1.0, 0)                          # line 0 (horizontal): two pieces 60 px apart
    add(a + 100, 100.0, 0.0, 1.0, 0)
    add(np.full(40, 300.0), a, 1.0, 0.0, 1)             # line 1 (vertical): a thin line's two sides
    add(np.full(40, 303.0), a, -1.0, 0.0, 1)
    add(np.full(40, 500.0), a, np.where(a % 2, 1.0, -1.0), 0.0, 2)   # line 2: polarity alternating
    add(np.arange(10.0), 300.0, 0.0, 1.0, 3)            # line 3: too short
    add(a + 200, 400.0, 0.0, 1.0, 4)                    # line 4: a long piece and a short one
    add(np.arange(15.0) + 300, 400.0, 0.0, 1.0, 4)
    add(a, 450.0, 0.0, 1.0, -1)                         # on no line
    p, n, g = np.concatenate(pts), np.concatenate(nrm), np.concatenate(grp)
    theta = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, math.pi / 2])
    out = _segments(p[:, 0], p[:, 1], n, g, theta, np.ones(len(g)), min_points=20, max_gap=20.0)
    sizes = [len(q) for q in grp]
    pieces = [out[i:i + k] for i, k in zip(np.cumsum([0] + sizes[:-1]), sizes)]
    labels = [np.unique(q).tolist() for q in pieces]
    assert all(len(q) == 1 for q in labels), labels
    labels = [q[0] for q in labels]
    # line 0's pieces along the line (t = -x: the right one first), line 1's dark-to-light side first
    assert labels == [1, 0, 2, 3, 4, -1, 5, -1, -1], labels
