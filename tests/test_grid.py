"""calib/grid.py: chessboards found without being told their size, their rows and columns as lines."""

import numpy as np
import pytest
from zoomcorr.calib.edges import area_reduced, to_frame_px
from zoomcorr.calib.estimate import estimate
from zoomcorr.calib.grid import (
    find_chessboard,
    grid_lines,
    max_turn_deg,
    parse_pattern,
    prune_lines,
)
from zoomcorr.calib.refine import straightness_residuals
from zoomcorr.calib.synth import chessboard, render_distorted

from zoomcorr import DivisionModel, InputError

W, H = 640, 480
TRUE = DivisionModel(-2e-6, 330.0, 235.0)


@pytest.fixture(scope="module")
def board_image():
    # squares of 48 px, the board larger than the frame
    return render_distorted(lambda x, y: chessboard(x, y, square=48, origin=(9, 4), angle_deg=2), TRUE, W, H,
                            noise=1.0)


def test_board_size_found_and_lines_straight_under_the_truth(board_image):
    g = find_chessboard(board_image)
    cols, rows = g.pattern
    assert cols >= 9 and rows >= 7
    assert g.lines >= (cols + rows) * 0.8
    r = straightness_residuals(g.points, g.groups, TRUE, g.lines)
    assert np.sqrt(np.mean(r * r)) < 0.1


def test_given_pattern_and_a_wrong_one(board_image):
    g = find_chessboard(board_image)
    assert find_chessboard(board_image, g.pattern).pattern == g.pattern
    assert find_chessboard(board_image, (25, 21)) is None
    with pytest.raises(InputError, match="no 25x21 chessboard found"):
        estimate(board_image, pattern=(25, 21))


def test_no_board():
    img = np.full((H, W), 128, np.uint8)
    assert find_chessboard(img) is None


def test_parse_pattern():
    assert parse_pattern("9x6") == (9, 6) and parse_pattern(" 12X8 ") == (12, 8)
    for bad in ("9", "9x", "ax6", "3x6", "9x6x2"):
        with pytest.raises(InputError, match="COLSxROWS"):
            parse_pattern(bad)


def test_zigzag_lines_are_dropped():
    grid = np.stack(np.meshgrid(np.arange(6) * 40.0, np.arange(5) * 40.0), axis=-1)  # (5, 6, 2) x, y
    grid[:, 3, 0] += np.array([0, 30, 0, 30, 0])        # column 3 zigzags: two columns mixed
    assert max_turn_deg(grid[:, 3]) > 30 and max_turn_deg(grid[:, 0]) == 0
    pts, groups = grid_lines(grid + 100)
    # the rows stay straight (the shift is along them); of the 6 columns the mixed one is dropped
    assert groups.max() + 1 == 5 + 5 and len(pts) == 5 * 6 + 5 * 5


def test_prune_drops_a_wrong_line():
    p, g = [], []
    m = DivisionModel(-1e-6, 319.5, 239.5)
    for q, y in enumerate(np.linspace(60, 420, 8)):
        line = m.distort_points(np.column_stack([np.linspace(40, 600, 12), np.full(12, y)]))
        p.append(line)
        g.append(np.full(12, q))
    p[3] = p[3] + np.column_stack([np.zeros(12), np.tile([0.0, 3.0], 6)])   # a row of corners mixed with another
    _, groups, rms, _, _ = prune_lines(np.concatenate(p), np.concatenate(g), (H, W))
    assert groups.max() + 1 == 7 and rms < 0.05


def test_estimate_by_corners_is_faster_and_as_good_as_by_edges(board_image):
    from zoomcorr.calib.metrics import checkpoint_rmse
    a = estimate(board_image)
    b = estimate(board_image, pattern="none")
    assert a.method == "chessboard" and b.method == "edges"
    assert a.confident and b.confident
    assert checkpoint_rmse(TRUE, a.model, W, H) < 0.3 and checkpoint_rmse(TRUE, b.model, W, H) < 0.3


def test_large_frames_are_searched_at_half_size_first(monkeypatch):
    """From GATE_SIDE up, the plain detection must see a board at half size before anything else runs;
    then the accurate one runs at half size and the plain one at full size. Below it, both at full size."""
    import zoomcorr.calib.grid as grid_mod

    big = render_distorted(lambda x, y: chessboard(x, y, square=90, origin=(11, 7), angle_deg=1.5),
                           DivisionModel(-3e-7, 810.0, 590.0), 1600, 1200, supersample=1, noise=1.0)
    calls = []
    real = grid_mod._detect
    monkeypatch.setattr(grid_mod, "_detect", lambda g, p, accurate=False: calls.append((g.shape, accurate))
                        or real(g, p, accurate))
    g = find_chessboard(big)
    assert calls == [((600, 800), False), ((600, 800), True), ((1200, 1600), False)]
    assert g is not None and g.lines >= 20
    rng = np.random.default_rng(1)
    texture = (rng.random((1200, 1600)) * 255).astype(np.uint8)
    calls.clear()
    assert find_chessboard(texture) is None and calls == [((600, 800), False)]
    small = render_distorted(lambda x, y: chessboard(x, y, square=50, origin=(7, 3), angle_deg=1.5),
                             DivisionModel(-1e-6, 400.0, 300.0), 800, 600, supersample=1, noise=1.0)
    calls.clear()
    assert find_chessboard(small) is not None and calls == [((600, 800), False), ((600, 800), True)]


def test_half_size_corners_land_on_the_full_size_ones_and_the_fullest_board_is_kept(monkeypatch):
    """Corners found at half size, in the frame's pixels, are the full-size detection's (a wrong
    scale or a half-pixel shift would show); of detections that differ, the one with the most lines
    is kept."""
    import zoomcorr.calib.grid as grid_mod

    lens = DivisionModel(-3e-7, 810.0, 590.0)
    big = render_distorted(lambda x, y: chessboard(x, y, square=90, origin=(11, 7), angle_deg=1.5), lens,
                           1600, 1200, supersample=2, noise=1.0)
    full = grid_mod._detect(big, None)
    half = area_reduced(big, 2)
    got = grid_mod._detect(half, None, True)
    a = to_frame_px(got[0].reshape(-1, 2), big.shape[1] / half.shape[1], big.shape[0] / half.shape[0])
    b = np.asarray(full[0], np.float64).reshape(-1, 2)
    d = np.hypot(*(a[:, None] - b[None]).transpose(2, 0, 1)).min(axis=1)
    assert np.median(d) < 0.15
    real = grid_mod._detect

    def partial(g, p, accurate=False):   # every detection but the full-size one sees 5 x 5 corners
        corners, rows, cols = real(g, p, accurate)
        if g.shape == big.shape:
            return corners, rows, cols
        return np.asarray(corners).reshape(rows, cols, 1, 2)[:5, :5].reshape(-1, 1, 2), 5, 5
    monkeypatch.setattr(grid_mod, "_detect", partial)
    g = find_chessboard(big)
    assert g.lines == grid_mod._board_lines(full[0], full[1], full[2], big.shape).lines > 10
