"""Video pipelines end to end: streaming, PyAV in and out, pipe mode, frame sizes, the traps."""

import os
import shutil
import subprocess
import sys
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.imageio import read_image
from zoomcorr.host.stream.runner import Frame, run_pipeline
from zoomcorr.host.stream.stage import FrameCorrection, correct_stream
from zoomcorr.host.stream.av import VideoSource
from zoomcorr.perf.clips import write_video

from zoomcorr import Corrector, DivisionModel, InputError
from zoomcorr.demo import sample_path

av = pytest.importorskip("av")
EXE = shutil.which("zoomcorr", path=str(Path(sys.executable).parent))
W, H, N = 320, 256, 40          # the paper camera's 720x576 frame at 4/9 scale


def ffmpeg():
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        exe = shutil.which("ffmpeg")
        if exe is None:
            pytest.skip("no FFmpeg binary (pip install imageio-ffmpeg, or apt-get install ffmpeg)")
        return exe


def run(*args, stdin=None, umask=None):
    def pre():
        if umask is not None:
            os.umask(umask)
    return subprocess.run([EXE, *map(str, args)], capture_output=True, stdin=stdin, timeout=300, check=False,
                          preexec_fn=pre)


def views(n=N, w=W, h=H):
    """``n`` frames panning over the real aerial photo."""
    photo = read_image(sample_path())
    return [np.ascontiguousarray(photo[10 + 3 * i:10 + 3 * i + h, 20 + 5 * i:20 + 5 * i + w]) for i in range(n)]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    d = tmp_path_factory.mktemp("clip")
    write_video(d / "clip.mp4", views(), fps=20, audio_hz=440, metadata={"title": "test flight"})
    Calibration.paper_camera().save(d / "lens.json")
    (d / "log.csv").write_text("time_s,focal_mm\n0,4\n1.95,40\n")
    return d


def probe(path):
    with av.open(str(path)) as c:
        v = c.streams.video[0]
        pts = [f.pts for f in c.decode(v)]
    with av.open(str(path)) as c:
        kinds = [(s.type, s.codec_context.name if s.codec_context is not None else s.name) for s in c.streams]
        meta = dict(c.metadata)
        audio = sum(p.size for p in c.demux(c.streams.audio[0])) if c.streams.audio else 0
        duration = c.duration
    return {"pts": pts, "kinds": kinds, "meta": meta, "audio_bytes": audio, "duration": duration}


def decoded(path):
    src = VideoSource(path)
    try:
        return [f.image for f in src if isinstance(f, Frame)]
    finally:
        src.close()


def test_h264_aac_in_h264_aac_out(clip, tmp_path):
    out = tmp_path / "out.mp4"
    r = run("correct", clip / "clip.mp4", "-o", out, "--calib", clip / "lens.json", "--focal-log",
            clip / "log.csv", umask=0o022)
    assert r.returncode == 0, r.stderr
    a, b = probe(clip / "clip.mp4"), probe(out)
    assert b["kinds"] == a["kinds"] == [("video", "h264"), ("audio", "aac")]
    assert b["pts"] == a["pts"] and len(b["pts"]) == N
    assert abs(b["duration"] - a["duration"]) < 1e6 / 20
    assert b["audio_bytes"] == a["audio_bytes"] > 0          # copied, not re-encoded
    assert b["meta"].get("title") == "test flight"
    assert (out.stat().st_mode & 0o777) == 0o644
    assert not [p for p in tmp_path.iterdir() if ".part" in p.name]
    # the pixels are the API's on the decoded frames, up to the encoder's loss
    cal = Calibration.paper_camera()
    frames = decoded(clip / "clip.mp4")
    corr = Corrector(frames[0].shape, np.uint8)
    want = [corr(f, cal.model_at(4 + (40 - 4) * (i / 20) / 1.95, (W, H))[0]) for i, f in enumerate(frames)]
    got = decoded(out)
    err = [np.abs(g.astype(int) - w_).mean() for g, w_ in zip(got, want)]
    raw = [np.abs(f.astype(int) - w_).mean() for f, w_ in zip(frames, want)]
    # x264 at its default rate factor loses ~2 grey levels on this texture; where the
    # distortion is strong, the uncorrected frames are several times further off
    strong = [i for i, v in enumerate(raw) if v > 5]
    assert max(err) < 3.0 and len(strong) >= 4 and all(raw[i] > 2 * err[i] for i in strong), (err, raw)


def test_variable_frame_rate_keeps_its_timestamps(tmp_path):
    src = tmp_path / "vfr.mkv"
    pts = [0, 1, 2, 5, 6, 10, 11, 12, 20, 21]                 # in 1/30 s
    with av.open(str(src), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.codec_context.time_base = Fraction(1, 30)
        for p, img in zip(pts, views(len(pts))):
            f = av.VideoFrame.from_ndarray(img, format="bgr24")
            f.pts, f.time_base = p, Fraction(1, 30)
            for pk in s.encode(f):
                c.mux(pk)
        for pk in s.encode(None):
            c.mux(pk)
    out = tmp_path / "out.mkv"
    r = run("correct", src, "-o", out, "--k1", "-2e-6")
    assert r.returncode == 0, r.stderr
    assert probe(out)["pts"] == probe(src)["pts"]


def test_data_streams_are_copied_into_mpegts(clip, tmp_path):
    klv = tmp_path / "klv.bin"
    klv.write_bytes(np.random.default_rng(1).bytes(1500))
    ts = tmp_path / "with_data.ts"
    subprocess.run([ffmpeg(), "-v", "error", "-y", "-i", clip / "clip.mp4", "-f", "data", "-i", klv, "-map", "0",
                    "-map", "1", "-c", "copy", "-f", "mpegts", ts], check=True, timeout=120)
    out = tmp_path / "out.ts"
    r = run("correct", ts, "-o", out, "--k1", "-2e-6")
    assert r.returncode == 0, r.stderr
    with av.open(str(out)) as c:
        assert [s.type for s in c.streams] == ["video", "audio", "data"]
        data = b"".join(bytes(p) for p in c.demux(c.streams.data[0]))
    assert data == klv.read_bytes()
    # a container that cannot hold the data stream: one warning line, the rest copied
    r = run("correct", ts, "-o", tmp_path / "out.mp4", "--k1", "-2e-6")
    assert r.returncode == 0
    assert "cannot hold stream(s) #2 data" in r.stderr.decode()


def test_input_kind_by_content_not_name(clip, tmp_path):
    odd = tmp_path / "flight.data"
    shutil.copy(clip / "clip.mp4", odd)
    r = run("correct", odd, "-o", tmp_path / "out.mkv", "--k1", "-2e-6")
    assert r.returncode == 0, r.stderr
    photo = tmp_path / "photo.bin"
    shutil.copy(sample_path(), photo)
    r = run("correct", photo, "-o", tmp_path / "photo.png", "--k1", "-1e-7")
    assert r.returncode == 0, r.stderr
    assert read_image(tmp_path / "photo.png").shape == read_image(sample_path()).shape
    r = run("correct", clip / "clip.mp4", "-o", tmp_path / "x.notacontainer", "--k1", "-2e-6")
    assert r.returncode == 2 and "no container for '.notacontainer'" in r.stderr.decode()
    (tmp_path / "junk.dat").write_bytes(b"\x00" * 5000)
    r = run("correct", tmp_path / "junk.dat", "-o", tmp_path / "y.mp4", "--k1", "-2e-6")
    err = r.stderr.decode().strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "could not be opened as a video" in err[0]


def test_codec_and_quality_options(clip, tmp_path):
    r = run("correct", clip / "clip.mp4", "-o", tmp_path / "h.mkv", "--k1", "-2e-6", "--codec", "hevc",
            "--crf", "30", "--preset", "ultrafast")
    assert r.returncode == 0, r.stderr
    assert probe(tmp_path / "h.mkv")["kinds"][0] == ("video", "hevc")
    r = run("correct", clip / "clip.mp4", "-o", tmp_path / "m.avi", "--k1", "-2e-6", "--codec", "mpeg4",
            "--bitrate", "2M")
    assert r.returncode == 0, r.stderr
    assert probe(tmp_path / "m.avi")["kinds"][0] == ("video", "mpeg4")
    r = run("correct", clip / "clip.mp4", "-o", tmp_path / "x.mp4", "--k1", "-2e-6", "--codec", "nosuch")
    assert r.returncode == 2 and "no encoder 'nosuch'" in r.stderr.decode()
    r = run("correct", clip / "clip.mp4", "-o", tmp_path / "x.mp4", "--k1", "-2e-6", "--codec", "mpeg4",
            "--crf", "20")
    assert r.returncode == 2 and "takes --bitrate" in r.stderr.decode()


def test_focal_outside_range_and_log_is_one_warning_line(clip, tmp_path):
    log = tmp_path / "short.csv"
    log.write_text("frame,focal_mm\n0,2\n20,60\n")           # half the video, beyond 3-50 mm
    r = run("correct", clip / "clip.mp4", "-o", tmp_path / "o.mp4", "--calib", clip / "lens.json",
            "--focal-log", log, "-q")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.decode().strip().splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("zoomcorr: warning: ") and "outside the calibrated range 3-50 mm" in lines[0]
    assert "19 frame(s) lie outside focal log short.csv" in lines[1] and "frames 21-39" in lines[1]
    r = run("correct", clip / "clip.mp4", "-o", tmp_path / "s.mp4", "--calib", clip / "lens.json",
            "--focal-log", log, "--strict")
    assert r.returncode == 2 and "strict" in r.stderr.decode()
    assert not (tmp_path / "s.mp4").exists()
    # an image: one clean line, no Python warning format
    img = tmp_path / "f.png"
    import cv2
    cv2.imwrite(str(img), views(1, 720, 576)[0])
    r = run("correct", img, "-o", tmp_path / "g.png", "--calib", clip / "lens.json", "--focal", "100")
    lines = r.stderr.decode().strip().splitlines()
    assert r.returncode == 0 and len(lines) == 1, lines
    assert lines[0] == ("zoomcorr: warning: focal length 100 mm is outside the calibrated range 3-50 mm; "
                        "using the nearest end")


def test_pipe_gives_the_api_frames(clip, tmp_path):
    raw = subprocess.run([ffmpeg(), "-v", "error", "-i", clip / "clip.mp4", "-f", "rawvideo", "-pix_fmt", "bgr24",
                          "-"], capture_output=True, check=True, timeout=120).stdout
    frames = np.frombuffer(raw, np.uint8).reshape(-1, H, W, 3)
    assert len(frames) == N
    r = subprocess.run([EXE, "pipe", "--size", f"{W}x{H}", "--calib", str(clip / "lens.json"), "--focal", "6.5",
                        "-q"], input=raw, capture_output=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    model = Calibration.paper_camera().model_at(6.5, (W, H))[0]
    corr = Corrector((H, W, 3), np.uint8)
    want = b"".join(corr(f.copy(), model).tobytes() for f in frames)
    assert r.stdout == want and r.stderr == b""
    # gray, fixed parameters
    gray = np.ascontiguousarray(frames[:3, :, :, 1])
    r = subprocess.run([EXE, "pipe", "--size", f"{W}x{H}", "--pix-fmt", "gray", "--k1", "-3e-6", "-q"],
                       input=gray.tobytes(), capture_output=True, timeout=300, check=False)
    g = Corrector((H, W), np.uint8)
    m = DivisionModel(-3e-6, (W - 1) / 2, (H - 1) / 2)
    assert r.returncode == 0 and r.stdout == b"".join(g(f, m).tobytes() for f in gray)
    # 4:2:0 planes, as FFmpeg's yuv420p raw output
    raw = subprocess.run([ffmpeg(), "-v", "error", "-i", clip / "clip.mp4", "-frames:v", "3", "-f", "rawvideo",
                          "-pix_fmt", "yuv420p", "-"], capture_output=True, check=True, timeout=120).stdout
    r = subprocess.run([EXE, "pipe", "--size", f"{W}x{H}", "--pix-fmt", "yuv420p", "--k1", "-3e-6", "-q"],
                       input=raw, capture_output=True, timeout=300, check=False)
    stage = FrameCorrection(m, frame_size=(W, H), pix_fmt="yuv420p")
    planes = np.frombuffer(raw, np.uint8).reshape(3, H * 3 // 2, W)
    assert r.returncode == 0, r.stderr
    assert r.stdout == b"".join(stage(Frame(i, 0.0, p)).tobytes() for i, p in enumerate(planes))


def test_pipe_between_two_ffmpeg_processes(clip, tmp_path):
    """The README's command line: FFmpeg decodes, zoomcorr corrects, FFmpeg encodes."""
    ff = ffmpeg()
    out = tmp_path / "piped.mp4"
    cmd = (f"'{ff}' -v error -i '{clip / 'clip.mp4'}' -f rawvideo -pix_fmt bgr24 - | "
           f"'{EXE}' pipe --size {W}x{H} --calib '{clip / 'lens.json'}' --focal-log '{clip / 'log.csv'}' --fps 20 | "
           f"'{ff}' -v error -f rawvideo -pix_fmt bgr24 -s {W}x{H} -r 20 -i - -c:v libx264 -pix_fmt yuv420p '{out}'")
    r = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert len(probe(out)["pts"]) == N
    assert f"{N} frames" in r.stderr.decode()


@pytest.mark.parametrize("args, data, match", [
    (["--k1", "-1e-6"], b"\x00" * (W * H * 3 + 10), "ended inside frame 1"),
    (["--k1", "-1e-6", "--pix-fmt", "yuv"], b"", "invalid choice"),
    (["--calib", "{lens}", "--focal-log", "{log}"], b"", "keyed by time: give --fps"),
    (["--calib", "{lens}"], b"", "exactly one of"),
    (["--k1", "-1e-6", "--calib", "{lens}", "--focal", "5"], b"", "--k1 and --calib both"),
    (["--k1", "-1e-6", "--focal", "5"], b"", "--focal needs --calib"),
])
def test_pipe_errors(clip, args, data, match):
    subs = {"lens": clip / "lens.json", "log": clip / "log.csv"}
    r = subprocess.run([EXE, "pipe", "--size", f"{W}x{H}", *[a.format(**subs) for a in args]], input=data,
                       capture_output=True, timeout=120, check=False)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.decode().strip().splitlines()
    assert match in lines[-1] and "Traceback" not in r.stderr.decode()


class _CountingSink:
    def __init__(self, source):
        self.source, self.in_flight = source, 0

    def write(self, frame, image):
        self.in_flight = max(self.in_flight, self.source.made - frame.index)

    def passthrough(self, item):
        pass


class _Source:
    def __init__(self, n):
        self.n, self.made = n, 0

    def __iter__(self):
        for i in range(self.n):
            self.made = i + 1
            yield Frame(i, i / 25, np.full((24, 32), i % 251, np.uint8))


@pytest.mark.parametrize("n", [300, 3000])
def test_streaming_holds_a_bounded_number_of_frames(n):
    src = _Source(n)
    sink = _CountingSink(src)
    stage = FrameCorrection(DivisionModel(-1e-4, 15.5, 11.5), frame_size=(32, 24))
    assert run_pipeline(src, stage, sink, depth=4) == n
    assert sink.in_flight <= 2 * 4 + 3


def test_a_failing_stage_stops_the_pipeline():
    class Boom(Exception):
        pass

    class Sink(_CountingSink):
        def write(self, frame, image):
            if frame.index == 7:
                raise Boom("sink")

    src = _Source(10_000)
    before = threading.active_count()
    with pytest.raises(Boom):
        run_pipeline(src, FrameCorrection(DivisionModel(0, 15.5, 11.5), frame_size=(32, 24)), Sink(src))
    assert src.made < 100 and threading.active_count() == before

    def bad_correct(frame):
        raise Boom("correct")

    with pytest.raises(Boom, match="correct"):
        run_pipeline(_Source(50), bad_correct, _CountingSink(src))


def test_correct_stream_api():
    cal = Calibration.paper_camera()
    frames = views(6, 720, 576)
    out = list(correct_stream(frames, [4.0, 8.0, 12.0, 20.0, 35.0, 50.0], cal, fit="crop"))
    assert len(out) == 6 and {o.shape for o in out} == {(576, 720, 3)}
    out = list(correct_stream(frames[:2], [4.0, 8.0], cal, fit="full", size=(400, 300)))
    assert out[0].shape == (300, 400, 3)


def test_other_resolutions_and_crops():
    cal = Calibration.paper_camera()
    m = cal.at(10)
    half, size = cal.model_at(10, (360, 288))
    assert size == (360, 288) and half == m.scaled(0.5)
    # 16:9 frames from the 5:4 calibrated sensor: the centred band
    band, _ = cal.model_at(10, (720, 405), crop="center")
    assert band.k1 == m.k1 and band.xc == m.xc and band.yc == pytest.approx(m.yc - (576 - 405) / 2)
    part, _ = cal.model_at(10, (200, 100), crop=(100, 50, 400, 200))
    assert part == m.cropped(100, 50).scaled(0.5)
    with pytest.raises(InputError, match="--crop X,Y,W,H or --crop center"):
        cal.model_at(10, (720, 405))
    with pytest.raises(InputError, match="does not lie inside"):
        cal.model_at(10, (200, 100), crop=(600, 50, 400, 200))
    with pytest.raises(InputError, match="aspect"):
        cal.model_at(10, (200, 200), crop=(100, 50, 400, 200))
    # the corrector at half size gives the full-size correction, halved
    full = views(1, 720, 576)[0]
    import cv2
    small = cv2.resize(full, (360, 288), interpolation=cv2.INTER_AREA)
    a = cv2.resize(Corrector(full.shape)(full, m), (360, 288), interpolation=cv2.INTER_AREA)
    b = Corrector(small.shape)(small, half)
    assert np.abs(a.astype(int) - b)[8:-8, 8:-8].mean() < 3


def test_cli_scales_and_crops_a_calibration(clip, tmp_path):
    import cv2
    img = views(1, 720, 405)[0]
    cv2.imwrite(str(tmp_path / "wide.png"), img)
    r = run("correct", tmp_path / "wide.png", "-o", tmp_path / "a.png", "--calib", clip / "lens.json",
            "--focal", "5")
    assert r.returncode == 2 and "--crop" in r.stderr.decode()
    r = run("correct", tmp_path / "wide.png", "-o", tmp_path / "a.png", "--calib", clip / "lens.json",
            "--focal", "5", "--crop", "center")
    assert r.returncode == 0, r.stderr
    model = Calibration.paper_camera().model_at(5, (720, 405), crop="center")[0]
    np.testing.assert_array_equal(read_image(tmp_path / "a.png"), Corrector(img.shape)(img, model))


def test_size_for_fit_full_and_crop(tmp_path):
    img = tmp_path / "p.png"
    shutil.copy(sample_path(), tmp_path / "p.jpg")
    import cv2
    cv2.imwrite(str(img), read_image(tmp_path / "p.jpg"))
    for fit in ("full", "crop"):
        r = run("correct", img, "-o", tmp_path / f"{fit}.png", "--k1", "-2e-7", "--fit", fit, "--size", "400x300")
        assert r.returncode == 0, r.stderr
        assert read_image(tmp_path / f"{fit}.png").shape[:2] == (300, 400)
    r = run("correct", img, "-o", tmp_path / "s.png", "--k1", "-2e-7", "--size", "400x300")
    assert r.returncode == 2 and "an output size needs fit 'full' or 'crop'" in r.stderr.decode()


def test_outputs_get_the_umask_mode(tmp_path):
    img = tmp_path / "p.png"
    import cv2
    cv2.imwrite(str(img), views(1)[0])
    r = run("correct", img, "-o", tmp_path / "q.png", "--k1", "-1e-6", umask=0o027)
    assert r.returncode == 0
    assert (tmp_path / "q.png").stat().st_mode & 0o777 == 0o640


def test_estimate_takes_a_path(tmp_path):
    from zoomcorr.calib.synth import chessboard, render_distorted
    from zoomcorr.host.zoomlaw import PAPER_LAW

    from zoomcorr import estimate

    def board(x, y):
        return chessboard(x, y, square=32, origin=(7, 5), angle_deg=2)

    import cv2
    cv2.imwrite(str(tmp_path / "b.png"), render_distorted(board, PAPER_LAW.at(8), 720, 576, noise=1.0))
    est = estimate(tmp_path / "b.png")
    assert abs(est.k1 - PAPER_LAW.at(8).k1) < 0.1 * abs(PAPER_LAW.at(8).k1)
    with pytest.raises(InputError, match="does not exist"):
        estimate(str(tmp_path / "none.png"))


def test_video_bench_quick_writes_into_the_folder_given(tmp_path):
    r = subprocess.run([EXE, "bench", "--video", "--quick", "-o", str(tmp_path / "res")], capture_output=True,
                       text=True, timeout=600, cwd=tmp_path, check=False)
    assert r.returncode == 0, r.stderr
    import json
    data = json.loads((tmp_path / "res" / "video.json").read_text())
    assert {"decode", "decode_encode", "zoomcorr"} <= set(data["loops"])
    assert all(v["fps"] > 0 for v in data["loops"].values())
    assert [m["frames"] for m in data["memory"]] == [100, 1000]
    assert (tmp_path / "res" / "video.png").stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]      # nothing else in the current folder


@pytest.mark.parametrize("fit", ["same", "crop"])
def test_planar_420_is_corrected_plane_by_plane(fit):
    import cv2
    from zoomcorr.host.stream.stage import ycbcr_fill

    bgr = views(1, 720, 576)[0]
    w, h = 720, 576
    yuv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420)          # Y, then U, then V: PyAV's layout
    model = DivisionModel(2.2e-7, 351.0, 290.0)              # pincushion: the corners have no source
    stage = FrameCorrection(model, frame_size=(w, h), fit=fit, pix_fmt="yuv420p")
    out = stage(Frame(0, 0.0, yuv))
    assert out.shape == yuv.shape and out.dtype == np.uint8
    if fit == "same":
        np.testing.assert_array_equal(out[:h], Corrector((h, w), fill=16)(np.ascontiguousarray(yuv[:h]), model))
        u = np.ascontiguousarray(yuv.reshape(-1)[h * w:h * w * 5 // 4].reshape(h // 2, w // 2))
        got_u = out.reshape(-1)[h * w:h * w * 5 // 4].reshape(h // 2, w // 2)
        np.testing.assert_array_equal(got_u, Corrector((h // 2, w // 2), fill=128)(u, model.scaled(0.5)))
        assert tuple(out[0, 0:1]) == (16,) and out.reshape(-1)[h * w] == 128     # black, in limited range
    # the planes agree with the packed BGR path, up to chroma resampling
    want = Corrector(bgr.shape, fit=stage.geometry or "same")(bgr, model)
    got = cv2.cvtColor(out, cv2.COLOR_YUV2BGR_I420)
    assert np.abs(got.astype(int) - want)[16:-16, 16:-16].mean() < 2.5
    assert ycbcr_fill(0) == (16, 128, 128) and ycbcr_fill(255) == (235, 128, 128)
    assert ycbcr_fill(0, "full") == (0, 128, 128) and ycbcr_fill([0, 0, 0], bits=10) == (64, 512, 512)
    with pytest.raises(InputError, match="even"):
        FrameCorrection(model, frame_size=(721, 576), pix_fmt="yuv420p")


def test_progress_bar_only_on_a_terminal():
    import io
    from zoomcorr.host.stream.runner import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for stream, shown in ((Terminal(), True), (io.StringIO(), False)):
        bar = Progress(total=50, file=stream)
        for i in range(1, 51):
            bar(i)
        bar.close()
        text = stream.getvalue()
        assert ("50/50" in text and "frame/s" in text) == shown, text


def test_network_input_over_http(clip, tmp_path):
    """A URL goes to FFmpeg's network stack: an MPEG-TS stream served over HTTP."""
    import functools
    import http.server

    ts = tmp_path / "live.ts"
    subprocess.run([ffmpeg(), "-v", "error", "-y", "-i", clip / "clip.mp4", "-c", "copy", "-f", "mpegts", ts],
                   check=True, timeout=120)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    handler.log_message = lambda *a: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/live.ts"
        r = run("correct", url, "-o", tmp_path / "out.mkv", "--calib", clip / "lens.json", "--focal", "9")
        assert r.returncode == 0, r.stderr
        r2 = run("correct", url.replace("live.ts", "missing.ts"), "-o", tmp_path / "x.mkv", "--k1", "-1e-6",
                 "--center", "100,100")
    finally:
        server.shutdown()
    got = probe(tmp_path / "out.mkv")
    assert len(got["pts"]) == N and got["kinds"] == [("video", "h264"), ("audio", "aac")]
    assert r2.returncode == 2 and "could not be opened as a video" in r2.stderr.decode()
