"""calib/vote_engine.py and calib/hough.py: one interface for the kernel and its twin, shared constants."""

import numpy as np
import pytest
from zoomcorr.calib import hough
from zoomcorr.calib.edges import detect_edges
from zoomcorr.calib.search import SearchConfig, search, subsample
from zoomcorr.calib.synth import chessboard, render_distorted
from zoomcorr.calib.vote_engine import NumpyVoteEngine, OpenCLVoteEngine

from zoomcorr import DivisionModel, InputError


@pytest.fixture(scope="module")
def edges():
    img = render_distorted(lambda x, y: chessboard(x, y, square=18, origin=(3, 2), angle_deg=4),
                           DivisionModel(-6e-6, 102.0, 73.0), 200, 150, noise=1.0)
    return subsample(detect_edges(img), 1200)


def test_kernel_constants_come_from_python_only():
    from importlib import resources

    text = (resources.files("zoomcorr.kernels") / "vote.cl").read_text()
    for name in hough.KERNEL_CONSTANTS:
        assert f"#define {name} " not in text, name     # no second definition in C
    assert hough.hot_votes(60) == 30 and hough.hot_votes(4) == hough.HOT_MIN_VOTES


def test_n_beta_is_checked():
    with pytest.raises(InputError, match=f"n_beta must be 1..{hough.MAX_BETA}"):
        SearchConfig(n_beta=hough.MAX_BETA + 1)


def test_engines_share_the_interface(edges):
    cfg = SearchConfig(top_n=16)
    cands = np.array([[-6e-6, 102.0, 73.0], [0.0, 99.5, 74.5]])
    for engine in (OpenCLVoteEngine(edges, cfg), NumpyVoteEngine(edges, cfg)):
        v = engine.votes(cands)
        v2, lines = engine.votes(cands, with_lines=True)
        assert v.shape == (2,) and np.allclose(v, v2) and len(lines) == 2 and v[0] > v[1]
        assert engine.shape == (150, 200) and engine.truncated == 0
        r = search(engine, centre="fixed")
        assert r.model.k1 < 0


def test_truncated_hot_bins_are_reported(edges, monkeypatch):
    import zoomcorr.calib.vote_engine as engine_mod

    monkeypatch.setattr(engine_mod, "KERNEL_CONSTANTS", dict(hough.KERNEL_CONSTANTS, MAX_HOT=4))
    eng = OpenCLVoteEngine(edges, SearchConfig(top_n=16))
    with pytest.warns(RuntimeWarning, match="more hot Hough bins or peaks than the vote kernel holds"):
        eng.votes(np.array([[-6e-6, 102.0, 73.0]] * 3))
    assert eng.truncated == 3
