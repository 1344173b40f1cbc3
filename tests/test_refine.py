"""calib/refine.py: straightness residuals, the line grouping, the Levenberg-Marquardt fit and its covariance."""

import math

import numpy as np
import pytest
from zoomcorr.calib.edges import Edges
from zoomcorr.calib.refine import (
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
