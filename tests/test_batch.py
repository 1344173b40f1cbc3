"""Batch correction on Ray: many videos, a bad one, reruns, a killed worker, parts, a cluster by address."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from zoomcorr.host.calibration import Calibration
from zoomcorr.host.stream.runner import Frame
from zoomcorr.host.stream.av import VideoSource
from zoomcorr.perf.clips import write_video
from zoomcorr.perf.video_bench import flight_frames

ray = pytest.importorskip("ray", reason="Ray is the optional extra zoomcorr[cluster] (pip install ray)")
pytestmark = pytest.mark.usefixtures("ray_alone")
EXE = shutil.which("zoomcorr", path=str(Path(sys.executable).parent))
W, H = 320, 256


def run(*args, env=None):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, timeout=600, check=False,
                          env=dict(os.environ, **(env or {})))


def frames_of(path):
    src = VideoSource(path)
    try:
        return [(f.pts, f.image) for f in src if isinstance(f, Frame)]
    finally:
        src.close()


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Three short flights with sidecar focal logs, a corrupt file, a calibration."""
    d = tmp_path_factory.mktemp("flights")
    for i, n in enumerate((30, 40, 50)):
        write_video(d / f"flight{i}.mp4", flight_frames(W, H, n, seed=i), fps=25, audio_hz=330 + 110 * i)
        (d / f"flight{i}.csv").write_text(f"frame,focal_mm\n0,{4 + i}\n{n - 1},{30 + i}\n")
    (d / "broken.mp4").write_bytes(b"\x00" * 4000)
    (d / "broken.csv").write_text("frame,focal_mm\n0,5\n")
    Calibration.paper_camera().save(d / "lens.json")
    return d


def test_batch_equals_correct_skips_on_rerun_and_redoes_what_changed(flights, tmp_path):
    out = tmp_path / "out"
    # --crf 0: lossless H.264, so the decoded frames are the corrector's, whatever the encoder's threads
    r = run("batch", flights, "-o", out, "--calib", flights / "lens.json", "--crf", "0", "-q")
    assert r.returncode == 3, r.stderr                       # one input failed
    summary = json.loads((out / "zoomcorr-batch.json").read_text())
    status = {Path(k).name: v["status"] for k, v in summary["inputs"].items()}
    assert status == {"flight0.mp4": "done", "flight1.mp4": "done", "flight2.mp4": "done", "broken.mp4": "failed"}
    broken = summary["inputs"][str(flights / "broken.mp4")]
    assert "could not be opened as a video" in broken["reason"] and "Errno" not in broken["reason"]
    assert "output" not in broken                            # nothing was written for it
    assert "broken.mp4: failed" in r.stderr
    for i in range(3):                                       # as `zoomcorr correct` gives
        single = tmp_path / f"single{i}.mp4"
        assert run("correct", flights / f"flight{i}.mp4", "-o", single, "--calib", flights / "lens.json",
                   "--focal-log", flights / f"flight{i}.csv", "--crf", "0", "-q").returncode == 0
        a, b = frames_of(out / f"flight{i}.mp4"), frames_of(single)
        assert [p for p, _ in a] == [p for p, _ in b]
        assert all(np.array_equal(x, y) for (_, x), (_, y) in zip(a, b))
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.mp4")}
    r = run("batch", flights, "-o", out, "--calib", flights / "lens.json", "--crf", "0", "-q")
    summary = json.loads((out / "zoomcorr-batch.json").read_text())
    assert (summary["done"], summary["skipped"], summary["failed"]) == (0, 3, 1)
    assert not (out / ".zoomcorr-parts").exists()
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.mp4")} == stamps
    (flights / "flight1.csv").write_text("frame,focal_mm\n0,9\n39,12\n")   # a changed focal log: redone
    r = run("batch", flights / "flight0.mp4", flights / "flight1.mp4", "-o", out, "--calib",
            flights / "lens.json", "--crf", "0", "-q")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "zoomcorr-batch.json").read_text())
    assert {Path(k).name: v["status"] for k, v in summary["inputs"].items()} == \
        {"flight0.mp4": "skipped", "flight1.mp4": "done"}
    r = run("batch", flights / "flight0.mp4", "-o", out, "--calib", flights / "lens.json", "--crf", "0", "-q")
    summary = json.loads((out / "zoomcorr-batch.json").read_text())
    assert r.returncode == 0 and summary["skipped"] == 1 and "workers" not in summary   # nothing to do: no Ray


def _descendants(pid):
    """``pid`` and every process below it (Ray's GCS, raylet and workers are started by the driver)."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                parents.setdefault(int(fields[1]), []).append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        out.add(p)
        todo.extend(parents.get(p, []))
    return out


def _worker_pids(driver):
    """The processes of zoomcorr's batch actor that the batch ``driver`` (a pid) started."""
    r = subprocess.run(["pgrep", "-f", "ray::_Worker"], capture_output=True, text=True, check=False)
    return [int(p) for p in r.stdout.split() if int(p) in _descendants(driver)]


def test_a_killed_worker_loses_nothing(flights, tmp_path):
    """A worker killed from outside while it writes a video: Ray restarts it, the job is redone, and no
    partial file is left under any name."""
    import signal
    import time

    if shutil.which("pgrep") is None:
        pytest.skip("pgrep (procps) is needed to find Ray's worker processes")
    long = tmp_path / "long.mp4"
    write_video(long, flight_frames(W, H, 300, seed=7), fps=25)
    out = tmp_path / "out"
    proc = subprocess.Popen([EXE, "batch", str(long), str(flights / "flight0.mp4"), "-o", str(out), "--calib",
                             str(flights / "lens.json"), "--focal", "8", "-q", "--segment-seconds", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 300
    while killed is None and proc.poll() is None and time.monotonic() < deadline:
        if out.is_dir() and any(p.name.startswith(".long.") for p in out.iterdir()):   # long.mp4 being written
            pids = _worker_pids(proc.pid)
            if pids:
                killed = max(pids)
                os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    stdout, stderr = proc.communicate(timeout=600)
    assert killed is not None, "no worker was seen writing"
    assert proc.returncode == 0, stderr
    summary = json.loads((out / "zoomcorr-batch.json").read_text())
    assert summary["done"] == 2
    assert len(frames_of(out / "long.mp4")) == 300 and len(frames_of(out / "flight0.mp4")) == 30
    assert not [p for p in out.rglob("*") if ".part" in p.name]
    assert not [p.name for p in out.rglob("*") if ".part" in p.name]


def test_a_long_video_is_corrected_in_parts_and_joined_by_stream_copy(flights, tmp_path):
    long = tmp_path / "long.mp4"
    write_video(long, flight_frames(W, H, 100), fps=25, audio_hz=440, gop=12)
    out = tmp_path / "out"
    r = run("batch", long, "-o", out, "--calib", flights / "lens.json", "--focal", "6", "--segment-seconds", "1",
            "-q")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "zoomcorr-batch.json").read_text())["inputs"][str(long)]
    assert res["parts"] == 4
    a, b = frames_of(long), frames_of(out / "long.mp4")
    assert [p for p, _ in a] == [p for p, _ in b]            # every frame, its timestamp
    import av
    with av.open(str(long)) as x, av.open(str(out / "long.mp4")) as y:
        assert x.duration == y.duration
        audio = [bytes(p) for p in x.demux(x.streams.audio[0])], [bytes(p) for p in y.demux(y.streams.audio[0])]
    assert audio[0] == audio[1]                              # copied untouched
    from zoomcorr import Corrector
    cal = Calibration.paper_camera()
    corr = Corrector((H, W, 3), np.uint8)
    want = [corr(img, cal.model_at(6, (W, H))[0]) for _, img in a]
    assert max(np.abs(img.astype(int) - w).mean() for (_, img), w in zip(b, want)) < 3.0
    assert not (out / ".zoomcorr-parts").exists()             # the parts gone, and their folder


def test_calibration_map_and_missing_focal_logs(flights, tmp_path):
    other = tmp_path / "other.json"
    shutil.copy(flights / "lens.json", other)
    (tmp_path / "map.csv").write_text(f"video,calib\nflight0.mp4,{flights / 'lens.json'}\nflight1.mp4,other.json\n")
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "flight0.csv").write_text("frame,focal_mm\n0,5\n")
    r = run("batch", flights / "flight0.mp4", flights / "flight1.mp4", flights / "flight2.mp4", "-o",
            tmp_path / "out", "--calib-map", tmp_path / "map.csv", "--focal-logs", logs, "-q")
    assert r.returncode == 3
    res = {Path(k).name: v for k, v in json.loads((tmp_path / "out" / "zoomcorr-batch.json").read_text())
           ["inputs"].items()}
    assert res["flight0.mp4"]["status"] == "done"
    assert "has no focal log" in res["flight1.mp4"]["reason"]
    assert "no row in the calibration map" in res["flight2.mp4"]["reason"]


@pytest.mark.parametrize("args, message", [
    (["--calib", "{lens}", "--calib-map", "{lens}"], "exactly one of --calib"),
    (["--calib", "{lens}", "--focal", "5", "--focal-logs", "{dir}"], "at most one of --focal"),
    (["--calib", "{lens}", "--address", "127.0.0.1:1"], "cannot start or join Ray at 127.0.0.1:1"),
])
def test_bad_arguments_are_one_line(flights, tmp_path, args, message):
    subs = {"lens": flights / "lens.json", "dir": tmp_path}
    r = run("batch", flights / "flight0.mp4", "-o", tmp_path / "out", *[a.format(**subs) for a in args])
    assert r.returncode == 2, r.stderr
    assert message in r.stderr.strip().splitlines()[-1] and "Traceback" not in r.stderr


def test_a_cluster_started_with_ray_start_works_the_same(flights, tmp_path):
    """``--address`` joins it; a batch without ``--address`` starts a Ray of its own beside it."""
    ray_exe = str(Path(sys.executable).parent / "ray")
    port = 6390 + os.getpid() % 100
    start = subprocess.run([ray_exe, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                            "--disable-usage-stats"], capture_output=True, text=True, timeout=120, check=False)
    assert start.returncode == 0, start.stderr
    try:
        r = run("batch", flights / "flight0.mp4", flights / "flight2.mp4", "-o", tmp_path / "out", "--calib",
                flights / "lens.json", "--address", f"127.0.0.1:{port}", "-q")
        # without --address, a Ray of its own beside the running one, whatever RAY_ADDRESS says
        alone = run("batch", flights / "flight0.mp4", "-o", tmp_path / "alone", "--calib", flights / "lens.json",
                    "-q", "--workers", "1", env={"RAY_ADDRESS": f"127.0.0.1:{port}"})
    finally:
        subprocess.run([ray_exe, "stop", "--force"], capture_output=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "out" / "zoomcorr-batch.json").read_text())
    assert summary["done"] == 2 and summary["frames"] == 80
    assert alone.returncode == 0, alone.stderr
    assert json.loads((tmp_path / "alone" / "zoomcorr-batch.json").read_text())["done"] == 1


def test_a_local_batch_listens_on_loopback_only(flights, tmp_path):
    """Nothing a local batch starts (Ray's GCS, raylet, workers) listens beyond 127.0.0.1 / ::1."""
    import re
    import time

    if shutil.which("ss") is None or not Path("/proc").is_dir():
        pytest.skip("needs ss (iproute2) and /proc to list the sockets")
    long = tmp_path / "long.mp4"
    write_video(long, flight_frames(W, H, 200, seed=3), fps=25)
    proc = subprocess.Popen([EXE, "batch", str(long), "-o", str(tmp_path / "out"), "--calib",
                             str(flights / "lens.json"), "--focal", "8", "-q", "--segment-seconds", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = {}
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        ours = _descendants(proc.pid)
        for line in subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout.splitlines():
            pids = {int(p) for p in re.findall(r"pid=(\d+)", line)}
            if pids & ours:
                seen[line.split()[3]] = line.split()[-1]
        time.sleep(0.2)
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr
    assert len(seen) >= 3, seen                                  # the GCS, a raylet, a worker at least
    beyond = {a: who for a, who in seen.items()
              if not re.match(r"^(127\.\d+\.\d+\.\d+|\[::1\]|\[::ffff:127\.\d+\.\d+\.\d+\]):\d+$", a)}
    assert not beyond, f"listening beyond loopback: {beyond}"
