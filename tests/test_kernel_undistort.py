"""kernels/undistort.cl against its NumPy twin (zoomcorr.host.reference)."""

import numpy as np
import pyopencl.array as cla
import pytest
from conftest import assert_close, textured
from zoomcorr.host.device import default_context
from zoomcorr.host.kernelconfig import KernelConfig
from zoomcorr.host.reference import undistort_reference

from zoomcorr import Corrector, DivisionModel, Geometry

DTYPES = [np.uint8, np.uint16, np.float32]
# Odd sizes, none a multiple of the work-group size (32, 4).
SHAPES = [(37, 53), (37, 53, 3), (29, 61, 4), (31, 33, 1), (5, 3)]


def model_for(shape, frac, centre_shift=(0.0, 0.0)):
    h, w = shape[:2]
    c = ((w - 1) / 2 + centre_shift[0], (h - 1) / 2 + centre_shift[1])
    kmax = DivisionModel(0, *c).k1_limit(w, h)
    return DivisionModel(frac * kmax, *c)


def model_k1k2(shape, a, b, centre_shift=(0.0, 0.0)):
    """k1 = a / R^2, k2 = b / R^4 with R the frame's largest radius (checked against the domain)."""
    h, w = shape[:2]
    c = ((w - 1) / 2 + centre_shift[0], (h - 1) / 2 + centre_shift[1])
    r = DivisionModel(0, *c).r_max(w, h)
    return DivisionModel(a / r ** 2, *c, k2=b / r ** 4).check_domain(w, h)


STRATEGIES = ["tuned", "portable"]


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("ab", [(-0.5, 0.2), (-0.3, -0.2), (0.4, -0.3), (0.1, 0.15)],
                         ids=["barrel+k2", "barrel-k2", "pin-k2", "pin+k2"])
def test_kernel_matches_twin_k2(strategy, dtype, shape, ab):
    """k2 != 0: the radial table and its Newton step, both kernels against the twin."""
    frame = textured(shape, dtype, seed=7)
    m = model_k1k2(shape, *ab, (0.7, -0.4))
    _, queue = default_context()
    corr = Corrector(shape, dtype, fill=3, config=KernelConfig.for_device(queue.device, dtype, strategy))
    assert_close(corr(frame, m), undistort_reference(frame, m, fill=3, nodes=corr.nodes), dtype,
                 f"{strategy} {dtype.__name__} {shape} {m}")


@pytest.mark.parametrize("fit", ["full", "crop"])
@pytest.mark.parametrize("ab", [(-0.4, -0.2), (0.3, -0.2)])
def test_kernel_matches_twin_k2_full_crop(fit, ab):
    shape = (45, 67, 3)
    frame = textured(shape, np.uint16, seed=3)
    m = model_k1k2(shape, *ab, (2.0, 1.5))
    corr = Corrector(shape, np.uint16, fit=fit, fill=[1, 2, 3])
    got = corr(frame, m)
    g = Geometry.full(m, 67, 45) if fit == "full" else Geometry.crop(m, 67, 45)
    assert got.shape[:2] == g.shape
    assert_close(got, undistort_reference(frame, m, g, fill=[1, 2, 3], nodes=corr.nodes), np.uint16, f"{fit} k2")


def test_batch_mixes_k2_and_k1_only_frames():
    shape = (40, 90, 3)
    frames = [textured(shape, np.uint8, seed=s) for s in range(4)]
    models = [model_k1k2(shape, -0.4, 0.0), model_k1k2(shape, -0.4, 0.2), model_k1k2(shape, 0.2, -0.2),
              model_k1k2(shape, 0.0, 0.1, (2, 1))]
    corr = Corrector(shape, np.uint8)
    batch = corr.correct_batch(frames, models)   # a list of frames is taken too
    for i, m in enumerate(models):
        np.testing.assert_array_equal(batch[i], corr(frames[i], m))
        assert_close(batch[i], undistort_reference(frames[i], m, nodes=corr.nodes), np.uint8, f"batch {m}")


def real_lens_models(w, h, count, seed):
    """``count`` random k1 + k2 models of real lenses' strength for a w x h frame (|k1 R^2|,
    |k2 R^4| <= 0.6, the centre within 5 % of the frame's, the map's magnification <= 2 and
    radial stretch >= 0.5 over the frame), each with 3000 distorted radii out to the corner."""
    rng = np.random.default_rng(seed)
    n = 0
    while n < count:
        a, b = rng.uniform(-0.6, 0.6, 2)
        c = ((w - 1) / 2 + rng.uniform(-0.05, 0.05) * w, (h - 1) / 2 + rng.uniform(-0.05, 0.05) * h)
        r = DivisionModel(0, *c).r_max(w, h)
        m = DivisionModel(a / r ** 2, *c, k2=b / r ** 4)
        rd = np.linspace(0, r, 3000)
        if m.denominator(rd * rd).min() < 0.5 or m.radial_stretch(rd * rd).min() < 0.5:
            continue  # a magnification over 2 or a stretch under 0.5: no real lens
        n += 1
        yield m, rd


@pytest.mark.parametrize("size", [(720, 576), (1920, 1080), (3840, 2160)])
def test_kernel_inverse_accuracy(size):
    """The kernels' inverse with k2 (the twin's float32 table + Newton step, which the kernels
    match) against the float64 inverse, at the same float32 undistorted radius: <= 1e-3 px
    over the parameters of real lenses (|k1 R^2|, |k2 R^4| <= 0.6, the map's magnification
    <= 2 and radial stretch >= 0.5 over the frame) from the centre to the frame's corner."""
    from zoomcorr.host.reference import displacement

    w, h = size
    worst = 0.0
    for m, rd in real_lens_models(w, h, 150, seed=3):
        ru = (rd / m.denominator(rd * rd)).astype(np.float32)
        t = displacement(m, ru * ru, m.radial_table(w, h))
        rd_kernel = ru.astype(np.float64) * (1 + t.astype(np.float64))
        rd_exact = ru.astype(np.float64) * m.inverse_scale(ru.astype(np.float64) ** 2)
        worst = max(worst, float(np.abs(rd_kernel - rd_exact).max()))
    assert worst <= 1e-3, f"worst inverse error {worst:.3g} px at {w}x{h}"


@pytest.mark.parametrize("size", [(360, 288), (720, 576), (1920, 1080)])
def test_node_map_accuracy(size):
    """With k2, the tuned kernel's map (exact at nodes every 8 columns, quadratics between where
    the test at an interval's middle passes) against the map exact at every pixel, the twin's
    two ways: within 1/200 px wherever both have a source in the frame, and the same pixels
    with a source but for a few at its edge, over the same real-lens parameters."""
    from zoomcorr.host.reference import source_positions

    w, h = size
    worst, edge = 0.0, 0
    for n, (m, _) in enumerate(real_lens_models(w, h, 25, seed=11)):
        g = Geometry.full(m, w, h) if n % 2 else Geometry.same(w, h)
        x0, y0, v0 = source_positions(m, g, w, h)
        x1, y1, v1 = source_positions(m, g, w, h, nodes=True)
        both = v0 & v1
        worst = max(worst, float(np.hypot(x1 - x0, y1 - y0)[both].max()))
        edge = max(edge, int((v0 != v1).sum()))
    assert worst <= 1 / 200, f"the node map {worst:.4f} px from the exact one at {w}x{h}"
    assert edge <= 2e-5 * w * h + 2, f"{edge} pixels with a source in one map only at {w}x{h}"


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", [(70, 203, 3), (41, 150, 1), (45, 97, 4)])
def test_nodes_checked_and_exact_intervals_match_twin(dtype, shape):
    """A strong pincushion with k2: near its pole, intervals fail the test and take the exact
    map, the others the quadratics, in the same work-items; every shape the tuner may time
    against the twin. The twin itself is checked to have taken both ways."""
    from zoomcorr.host.reference import displacement, node_displacement

    h, w = shape[:2]
    m = model_k1k2(shape, 0.45, 0.12, (0.4, -0.3))
    frame = textured(shape, dtype, seed=8)
    g = Geometry.same(w, h)
    t_ = np.float32
    X = np.arange(w)[None, :].astype(t_)
    dx = t_(g.x0) + t_(g.sx) * X - t_(m.xc)
    dy = t_(g.y0) + t_(g.sy) * np.arange(h, dtype=t_)[:, None] - t_(m.yc)
    nodes = node_displacement(m, g, dx, dy * dy, m.radial_table(w, h))
    exact = displacement(m, dx * dx + dy * dy, m.radial_table(w, h))
    off_node = np.arange(w) % 8 != 0
    same = (nodes == exact)[:, off_node]
    assert same.any() and not same.all(), "the model should take both ways"
    _, queue = default_context()
    for cfg in KernelConfig.candidates(queue.device, dtype):
        corr = Corrector(shape, dtype, fill=3, config=cfg)
        assert corr.nodes
        assert_close(corr(frame, m), undistort_reference(frame, m, fill=3, nodes=True), dtype,
                     f"{cfg.short()} {shape}")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("frac", [-0.7, -0.2, 0.3, 0.8], ids=["barrel", "mild-barrel", "pin", "strong-pin"])
def test_kernel_matches_twin_same(dtype, shape, frac):
    frame = textured(shape, dtype)
    m = model_for(shape, frac, (0.7, -0.4))
    fill = 3
    corr = Corrector(shape, dtype, fill=fill)
    assert_close(corr(frame, m), undistort_reference(frame, m, fill=fill, nodes=corr.nodes), dtype,
                 f"{dtype.__name__} {shape} k1={m.k1:.3g}")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("fit", ["full", "crop"])
@pytest.mark.parametrize("frac", [-0.5, 0.5])
def test_kernel_matches_twin_full_crop(dtype, fit, frac):
    shape = (45, 67, 3)
    frame = textured(shape, dtype, seed=3)
    m = model_for(shape, frac, (2.0, 1.5))
    corr = Corrector(shape, dtype, fit=fit, fill=[1, 2, 3])
    got = corr(frame, m)
    g = Geometry.full(m, 67, 45) if fit == "full" else Geometry.crop(m, 67, 45)
    assert got.shape[:2] == g.shape
    assert_close(got, undistort_reference(frame, m, g, fill=[1, 2, 3], nodes=corr.nodes), dtype,
                 f"{fit} {dtype.__name__}")


def test_identity_when_k1_zero():
    frame = textured((40, 50, 3), np.uint8)
    got = Corrector(frame.shape, np.uint8)(frame, DivisionModel(0.0, 20.0, 20.0))
    np.testing.assert_array_equal(got, frame)


def test_fill_where_no_source():
    shape = (64, 80)
    frame = np.full(shape, 200, np.uint8)
    m = model_for(shape, 0.9)  # pincushion: corners of `same` have no source
    got = Corrector(shape, np.uint8, fill=17)(frame, m)
    assert got[0, 0] == 17 and got[-1, -1] == 17
    assert got[32, 40] == 200


@pytest.mark.parametrize("dtype", DTYPES)
def test_batch_matches_single_frames(dtype):
    shape = (33, 47, 3)
    n = 5
    frames = np.stack([textured(shape, dtype, seed=s) for s in range(n)])
    models = [model_for(shape, f, (s * 0.5, -s * 0.3)) for s, f in enumerate(np.linspace(-0.6, 0.6, n))]
    corr = Corrector(shape, dtype)
    batch = corr.correct_batch(frames, models)
    for i in range(n):
        assert_close(batch[i], undistort_reference(frames[i], models[i], nodes=corr.nodes), dtype, f"batch frame {i}")
        np.testing.assert_array_equal(batch[i], corr(frames[i], models[i]))


def test_batch_full_geometry_is_shared():
    shape = (33, 47)
    frames = np.stack([textured(shape, np.uint8, seed=s) for s in range(3)])
    models = [model_for(shape, f) for f in (-0.5, 0.0, 0.5)]
    corr = Corrector(shape, np.uint8, fit="full")
    out = corr.correct_batch(frames, models)
    g = Geometry.full(models, 47, 33)
    assert out.shape == (3,) + g.shape
    for i in range(3):
        assert_close(out[i], undistort_reference(frames[i], models[i], g, nodes=corr.nodes), np.uint8, f"frame {i}")


def test_device_arrays_stay_on_device():
    shape = (41, 43, 4)
    frame = textured(shape, np.uint8)
    m = model_for(shape, -0.4)
    corr = Corrector(shape, np.uint8)
    dev = cla.to_device(corr.queue, frame)
    res = corr(dev, m)
    assert isinstance(res, cla.Array)
    np.testing.assert_array_equal(res.get(), corr(frame, m))
    out = cla.empty(corr.queue, shape, np.uint8)
    assert corr(dev, m, out=out) is out
    stack = cla.to_device(corr.queue, np.stack([frame, frame]))
    res2 = corr.correct_batch(stack, [m, m])
    np.testing.assert_array_equal(res2.get()[1], corr(frame, m))


def test_out_argument_numpy():
    shape = (20, 30)
    frame = textured(shape, np.float32)
    corr = Corrector(shape, np.float32)
    out = np.empty(shape, np.float32)
    m = model_for(shape, 0.2)
    assert corr(frame, m, out=out) is out
    assert_close(out, undistort_reference(frame, m, nodes=corr.nodes), np.float32, "out=")


def test_plan_reused_across_changing_parameters():
    """The zoom changes every frame: one plan, no rebuild, results follow the parameters."""
    shape = (48, 64, 3)
    frame = textured(shape, np.uint8)
    corr = Corrector(shape, np.uint8)
    prg = corr._backend.program
    for frac in np.linspace(-0.8, 0.8, 9):
        m = model_for(shape, frac)
        assert_close(corr(frame, m), undistort_reference(frame, m, nodes=corr.nodes), np.uint8, f"frac {frac}")
    assert corr._backend.program is prg


def test_read_only_frame_and_copy_path_agree(monkeypatch):
    """Zero-copy (CPU devices) and copying paths give the same frames; read-only input is fine."""
    shape = (37, 53, 3)
    frame = textured(shape, np.uint8)
    frame.setflags(write=False)
    m = model_for(shape, -0.5)
    stack = np.stack([frame, frame[::-1].copy()])
    stack.setflags(write=False)
    models = [m, model_for(shape, 0.4)]
    corr = Corrector(shape, np.uint8)
    a = corr(frame, m)
    a_batch = Corrector(shape, np.uint8).correct_batch(stack, models)
    monkeypatch.setenv("ZOOMCORR_ZERO_COPY", "0")
    b = Corrector(shape, np.uint8)(frame, m)
    b_batch = Corrector(shape, np.uint8).correct_batch(stack, models)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a_batch, b_batch)
    np.testing.assert_array_equal(a_batch[0], a)
    assert_close(a, undistort_reference(frame, m, nodes=corr.nodes), np.uint8, "read-only frame")


# -- the kernel's three paths (fill, interior, border) and its two ways of loading ------------

@pytest.fixture(params=["1", "0"], ids=["gather", "plain-loads"])
def load_mode(request, monkeypatch):
    """AVX-512 gathers where PoCL targets them (the default on CPU devices), and plain loads."""
    monkeypatch.setenv("ZOOMCORR_GATHER", request.param)
    return request.param


# Wide enough that a row holds several work-items (64 pixels each on a CPU) and a ragged tail.
WIDE_SHAPES = [(70, 203, 3), (67, 131), (45, 97, 4), (41, 150, 1)]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", WIDE_SHAPES)
@pytest.mark.parametrize("fit", ["same", "full"])
def test_paths_match_twin(load_mode, dtype, shape, fit):
    """Barrel (all interior but the border), pincushion (runs with no source), and an
    off-centre model: every path of the kernel agrees with the one path of the twin."""
    frame = textured(shape, dtype, seed=5)
    h, w = shape[:2]
    corr = Corrector(shape, dtype, fit=fit, fill=[9, 8, 7, 6][:shape[2] if len(shape) == 3 else 1])
    for frac, shift in [(-0.6, (0.3, -0.2)), (0.85, (0.0, 0.0)), (-0.2, (w / 5, -h / 6))]:
        m = model_for(shape, frac, shift)
        g = corr.geometry(m)
        want = undistort_reference(frame, m, g, fill=corr.fill, nodes=corr.nodes)
        assert_close(corr(frame, m), want, dtype, f"{load_mode} {fit} {shape} frac {frac}")


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", [(70, 203, 3), (41, 150, 1), (45, 97, 4), (5, 3)])
def test_portable_kernel_matches_twin(dtype, shape):
    """The portable kernel (the GPU build: standard OpenCL C, one pixel per work-item),
    compiled and run on PoCL, k2 = 0 and k2 of both signs."""
    frame = textured(shape, dtype, seed=4)
    _, queue = default_context()
    config = KernelConfig.for_device(queue.device, dtype, "portable")
    corr = Corrector(shape, dtype, fill=2, config=config)
    assert corr.config.source == "undistort_portable.cl" and corr.config.item_pixels == 1
    for a, b in [(-0.6, 0.0), (0.7, 0.0), (-0.5, 0.2), (0.3, -0.25)]:
        m = model_k1k2(shape, a, b, (0.3, -0.2))
        assert_close(corr(frame, m), undistort_reference(frame, m, fill=2, nodes=corr.nodes), dtype, f"portable {m}")


def test_paths_agree_exactly_between_load_modes(monkeypatch):
    """Gathers and plain loads read the same bytes: identical frames."""
    shape = (70, 203, 3)
    frame = textured(shape, np.uint8, seed=2)
    m = model_for(shape, -0.5, (3.0, 2.0))
    corr = Corrector(shape, np.uint8)
    a = corr(frame, m)
    monkeypatch.setenv("ZOOMCORR_GATHER", "0")
    b = Corrector(shape, np.uint8)(frame, m)
    np.testing.assert_array_equal(a, b)



@pytest.mark.parametrize("shape", [(120, 160, 3), (120, 160), (120, 160, 4)], ids=["bgr", "gray", "bgra"])
def test_fixed_point_blend_rounds_as_the_twin(shape):
    """uint8 on x86 blends in 16-bit fixed point (weights to 2^-14): within 1/32 of a grey level of
    the float blend before rounding, so its result may differ from the twin's by one where the
    blend lies that close to a half; here on at most 1 % of the values, while a
    blend truncated instead of rounded, or with weights a unit off, differs on far more."""
    frame = textured(shape, np.uint8, seed=11)
    corr = Corrector(shape, np.uint8, fill=9)
    for frac, shift in [(-0.8, (0.4, 0.3)), (-0.2, (0.0, 0.0)), (0.6, (1.0, -2.0))]:
        m = model_for(shape, frac, shift)
        got = corr(frame, m).astype(int)
        want = undistort_reference(frame, m, fill=9, nodes=corr.nodes).astype(int)
        diff = np.abs(got - want)
        assert diff.max() <= 1 and np.mean(diff > 0) <= 0.01, \
            f"frac {frac}: {np.mean(diff > 0):.2%} of the values differ from the twin, by up to {diff.max()}"


@pytest.mark.parametrize("shape", [(64, 5, 3), (40, 33, 3), (40, 33), (96, 203, 3), (96, 203), (96, 203, 4)],
                         ids=["5-wide", "33-wide-bgr", "33-wide-gray", "bgr", "gray", "bgra"])
@pytest.mark.parametrize("fit", ["same", "full"])
def test_row_segments_match_twin(shape, fit):
    """uint8 on AVX2 cuts a run's neighbour words out of 16-byte row segments, one per half run,
    where each half's lanes lie on one row pair or two and within 12 bytes of its first lane, and
    gathers elsewhere: rows that curve across source rows (strong barrel, off centre), halves
    wider than that (a pincushion's magnified edges), frames just wide enough for one whole
    work-item of 32 pixels (33 px: its segments read up to the row's end and into the next row),
    and one narrower than any work-item (5 px: run by run, no segments). Every shape the tuner may
    time agrees with the twin."""
    frame = textured(shape, np.uint8, seed=7)
    fill = [4, 5, 6, 7][:shape[2] if len(shape) == 3 else 1]
    _, queue = default_context()
    for config in KernelConfig.candidates(queue.device, np.uint8):
        corr = Corrector(shape, np.uint8, fit=fit, fill=fill, config=config)
        for frac, shift in [(-0.9 if fit == "same" else -0.5, (0.4, 0.3)), (-0.3, (0.0, 0.0)), (0.8, (1.0, -2.0))]:
            m = model_for(shape, frac, shift)
            want = undistort_reference(frame, m, corr.geometry(m), fill=corr.fill, nodes=corr.nodes)
            assert_close(corr(frame, m), want, np.uint8, f"{config.short()} {fit} frac {frac}")


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
@pytest.mark.parametrize("shape", [(288, 720, 3), (576, 720)], ids=["bgr", "gray"])
def test_k2_table_read_in_segments_matches_twin(shape, dtype):
    """With k2, where a run's radial-table indices lie within 6 of each other (frames of a few
    hundred pixels and more: the squared radius changes little along 8 pixels) the tuned kernel
    reads the table once per run and permutes it (AVX2), elsewhere it gathers: both agree with the
    twin, for every shape the tuner may time, barrel and pincushion, the centre off the middle."""
    frame = textured(shape, dtype, seed=11)
    _, queue = default_context()
    for config in KernelConfig.candidates(queue.device, dtype):
        corr = Corrector(shape, dtype, fill=3, config=config)
        for a, b in [(-0.5, 0.2), (0.4, -0.3)]:
            m = model_k1k2(shape, a, b, (7.0, -5.0))
            assert_close(corr(frame, m), undistort_reference(frame, m, fill=3, nodes=corr.nodes), dtype,
                         f"{config.short()} k2 {m}")

GUARDED = r'''
import ctypes, mmap, sys
import numpy as np
from zoomcorr import Corrector, DivisionModel
from zoomcorr.host.reference import undistort_reference

PAGE = mmap.PAGESIZE
libc = ctypes.CDLL(None)
keep = []

def guarded(shape, at_end):
    """An array between two inaccessible pages, touching the one after (or before) it."""
    n = int(np.prod(shape))
    pages = -(-n // PAGE)
    buf = mmap.mmap(-1, (pages + 2) * PAGE)
    base = ctypes.addressof(ctypes.c_char.from_buffer(buf))
    for addr in (base, base + (pages + 1) * PAGE):
        assert libc.mprotect(ctypes.c_void_p(addr), ctypes.c_size_t(PAGE), 0) == 0
    keep.append(buf)
    start = PAGE + (pages * PAGE - n if at_end else 0)
    return np.frombuffer(buf, np.uint8, count=n, offset=start).reshape(shape)

rng = np.random.default_rng(1)
for shape in [(61, 97, 3), (50, 130), (33, 71, 4), (2, 5, 3), (3, 2)]:
    h, w = shape[:2]
    for at_end in (True, False):
        src = guarded(shape, at_end)
        src[...] = rng.integers(0, 256, shape, dtype=np.uint8)
        corr = Corrector(shape, np.uint8, fill=5)
        for frac, dx, dy in [(0.0, 0, 0), (-0.5, 0.4, 0.3), (0.6, -0.3, 0.2), (-0.05, 0.5, 0.5)]:
            c = ((w - 1) / 2 + dx, (h - 1) / 2 + dy)
            m = DivisionModel(frac * DivisionModel(0, *c).k1_limit(w, h), *c)
            out = guarded(shape, not at_end)
            corr(src, m, out=out)
            want = undistort_reference(src, m, fill=5, nodes=corr.nodes)
            diff = np.abs(out.astype(int) - want.astype(int)).max()
            assert diff <= 1, (shape, at_end, frac, diff)
print("ok")
'''


@pytest.mark.parametrize("gather", ["1", "0"], ids=["gather", "plain-loads"])
def test_no_access_outside_the_frames(gather, tmp_path):
    """Frames that end (or start) at an inaccessible page: the kernel reads and writes only
    inside them (a stray access would kill the process). Zero-copy, so the kernel works
    on the arrays themselves."""
    import os
    import subprocess
    import sys

    script = tmp_path / "guarded.py"
    script.write_text(GUARDED)
    env = dict(os.environ, ZOOMCORR_GATHER=gather)
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env,
                         timeout=600)
    assert res.returncode == 0 and "ok" in res.stdout, \
        f"exit {res.returncode}: {res.stdout[-500:]} {res.stderr[-2000:]}"


def test_kernel_config_for_device(monkeypatch):
    import dataclasses

    from zoomcorr.host.kernelconfig import FRAME_PARAMS

    from zoomcorr import InputError

    _, queue = default_context()
    from zoomcorr.host.kernelconfig import vector_width

    cfg = KernelConfig.for_device(queue.device, np.uint8)
    # a CPU device (PoCL): runs as wide as its native float vectors, never wider
    assert cfg.strategy == "tuned" and cfg.run == vector_width(queue.device) and cfg.gather
    assert cfg.run <= max(4, queue.device.native_vector_width_float) and cfg.item_pixels == 4 * cfg.run
    assert KernelConfig.for_device(queue.device, np.float32).runs == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.run = 8
    monkeypatch.setenv("ZOOMCORR_KERNEL", "portable")
    assert KernelConfig.for_device(queue.device, np.uint8).strategy == "portable"
    monkeypatch.setenv("ZOOMCORR_KERNEL", "fast")
    with pytest.raises(InputError, match="portable or tuned"):
        KernelConfig.for_device(queue.device, np.uint8)
    d = cfg.defines(np.uint8, 3)
    assert d["ZC_NPARAMS"] == len(FRAME_PARAMS) == 9 and d["RADIAL_N"] > 2
    corr = Corrector((20, 30, 3), np.uint8, config=dataclasses.replace(cfg, gather=False))
    assert corr.build_info()["gathers"] is False


def test_frame_params_order_matches_the_kernel():
    """The host's parameter rows and the kernels' argument order are one list (frame.h)."""
    from zoomcorr.host.device import kernel_source
    from zoomcorr.host.kernelconfig import FRAME_PARAMS

    text = kernel_source("frame.h")
    assert ", ".join(FRAME_PARAMS) in text
    for name in ("undistort.cl", "undistort_portable.cl"):
        src = kernel_source(name)
        sig = src[src.index("__kernel void undistort("):src.index("{", src.index("__kernel void undistort("))]
        args = [a.split()[-1] for a in sig.split("radial,")[1].split(",") if a.strip().startswith("real_t")]
        assert tuple(args) == FRAME_PARAMS, (name, args)


def test_k2_frames_queued_back_to_back_each_read_their_own_table():
    """Device frames return without waiting, and each k2 frame's radial table is copied into one reused
    buffer without waiting: in the in-order queue each launch still reads its own frame's table."""
    shape = (48, 80, 3)
    frame = textured(shape, np.uint8, seed=3)
    ctx, queue = default_context()
    corr = Corrector(shape, np.uint8, context=ctx, queue=queue)
    models = [model_k1k2(shape, a, b, (1.5, -0.5)) for a, b in [(-0.5, 0.2), (0.4, -0.3), (-0.3, -0.2),
                                                               (0.1, 0.15), (-0.5, 0.2), (0.4, -0.3)]]
    dev = cla.to_device(queue, frame)
    outs = [corr(dev, m) for m in models]        # no wait between them
    for m, out in zip(models, outs):
        assert_close(out.get(), undistort_reference(frame, m, nodes=corr.nodes), np.uint8, f"queued {m}")


def test_out_of_order_queue_is_refused():
    import pyopencl as cl

    from zoomcorr import InputError

    ctx, _ = default_context()
    try:
        queue = cl.CommandQueue(ctx, properties=cl.command_queue_properties.OUT_OF_ORDER_EXEC_MODE_ENABLE)
    except cl.Error as exc:
        pytest.skip(f"the device has no out-of-order queues: {exc}")
    with pytest.raises(InputError, match="in order"):
        Corrector((20, 30), np.uint8, context=ctx, queue=queue)
