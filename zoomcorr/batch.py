"""Batch correction of many videos on Ray, on this machine or on a cluster.

:func:`correct_many` plans one job per input video: its output in the output
folder, its calibration, and its focal source. The focal source is a
constant, a log in a folder, or a sidecar log beside the video. Ray runs the
jobs, one at a time per worker. A worker is an actor: a process with its
OpenCL context and built programs kept from job to job, and its decoder,
encoder and OpenCL threads pinned (``threads`` each), so that N workers on N
cores do not oversubscribe them.

Nothing is lost and nothing is done twice:

- every output is written to a temporary file and renamed when complete, and
  stale temporary files of a killed worker are removed;
- the manifest (``zoomcorr-manifest.json`` in the output folder) records each
  finished output with its input's size and modification time, the hash of
  its calibration and focal log, and the options. A rerun skips what matches
  and redoes what changed;
- a bad input fails alone, with its reason, and a worker that dies is
  restarted and its job retried (Ray's ``max_restarts`` / ``max_task_retries``);
- ``zoomcorr-batch.json`` lists every input's outcome.

Ray is an optional extra: ``pip install zoomcorr[cluster]``.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .host.errors import InputError

MANIFEST = "zoomcorr-manifest.json"
SUMMARY = "zoomcorr-batch.json"
LOG_SUFFIXES = (".SRT", ".srt", ".csv")
#: exit code of ``zoomcorr batch`` when some inputs failed (0: all done or skipped)
SOME_FAILED = 3


@dataclass
class Job:
    """One video to correct: where it is, where it goes, with what."""

    input: str
    output: str
    calib: str
    focal: float = None
    focal_log: str = None
    options: dict = field(default_factory=dict)
    key: dict = field(default_factory=dict)     # what the manifest compares
    segment: tuple = None                       # a part: (start_pts, end_pts, index0, origin_pts)
    parts: list = None                          # a long video: its parts' jobs, joined into ``output``

    def units(self):
        """The jobs a worker runs for this video: itself, or its parts."""
        return self.parts or [self]


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


#: files a folder of flights holds beside its videos, not taken as inputs
NOT_VIDEO = {".srt", ".csv", ".json", ".txt", ".md", ".yaml", ".yml", ".xml", ".png", ".jpg", ".jpeg", ".tif",
             ".tiff", ".bmp", ".log"}


def _inputs(items):
    """Files from INPUT arguments: files as given; folders by their files, less hidden ones and logs."""
    out = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.is_file() and not q.name.startswith(".")
                          and q.suffix.lower() not in NOT_VIDEO)
        else:
            out.append(p)
    return out


def _calib_map(path):
    """video name -> calibration path, from a CSV with columns ``video`` and ``calib``."""
    p = Path(path)
    try:
        rows = list(csv.DictReader(p.read_text().splitlines()))
    except OSError as exc:
        raise InputError(f"cannot read calibration map {str(p)!r}: {exc.strerror or exc}") from None
    table = {}
    for n, row in enumerate(rows, start=2):
        try:
            video, cal = row["video"].strip(), row["calib"].strip()
        except (KeyError, AttributeError):
            raise InputError(f"calibration map {p.name} line {n}: expected columns video, calib; got {row}") from None
        table[video] = str((p.parent / cal).resolve())
    return table


def _log_base(video, focal_logs):
    return Path(focal_logs) / Path(video).stem if focal_logs else Path(video).with_suffix("")


def log_places(video, focal_logs):
    """Where the focal log of ``video`` is looked for, as a message names it (``DIR/flight1.SRT|.srt|.csv``)."""
    return f"{_log_base(video, focal_logs)}{'|'.join(LOG_SUFFIXES)}"


def focal_log_for(video, focal_logs):
    """The focal log of ``video``: in ``focal_logs`` by its stem, or beside it; None if none."""
    base = _log_base(video, focal_logs)
    for suffix in LOG_SUFFIXES:
        cand = base.with_name(base.name + suffix)
        if cand.is_file():
            return cand
    return None


def split(job, seconds, folder):
    """Give ``job`` keyframe-aligned parts of about ``seconds`` each, if it is at least two parts long."""
    from .host.stream.segments import keyframe_segments

    try:
        parts = keyframe_segments(job.input, seconds)
    except Exception:  # noqa: BLE001 - unreadable here: left whole, its worker reports why
        return job
    if len(parts) < 2:
        return job
    out = Path(job.output)
    job.parts = [Job(job.input, str(Path(folder) / f"{out.stem}.{k:04d}{out.suffix}"), job.calib, job.focal,
                     job.focal_log, job.options, job.key, seg)
                 for k, seg in enumerate(parts)]
    return job


def plan(inputs, outdir, calib=None, calib_map=None, focal=None, focal_logs=None, options=None, focal_from=None):
    """Jobs and up-front failures (``{input: reason}``) for ``inputs``."""
    from .host.calibration import Calibration
    from .host.focal import ConstantFocal, check_source

    if (calib is None) == (calib_map is None):
        raise InputError("give exactly one of --calib lens.json and --calib-map MAP.csv")
    if sum(v is not None for v in (focal, focal_logs, focal_from)) > 1:
        raise InputError("give at most one of --focal F, --focal-logs DIR and --focal-source klv|telemetry "
                         "(default: a log beside each video)")
    if focal is not None:
        ConstantFocal(focal)                 # a bad value is refused before anything runs
    if check_source(focal_from) is not None:
        options = dict(options or {}, focal_from=focal_from)    # each video's own metadata
    outdir = Path(outdir).resolve()
    table = _calib_map(calib_map) if calib_map else None
    jobs, failed, names, hashes, checked = [], {}, {}, {}, {}
    for video in _inputs(inputs):
        name = str(video)
        video = video.resolve()
        if not video.is_file():
            failed[name] = "does not exist or is not a file"
            continue
        out = outdir / video.name
        if out.name in names:
            failed[name] = f"has the same name as {names[out.name]}; outputs would collide in {outdir}"
            continue
        if out.resolve() == video.resolve():
            failed[name] = "is inside the output folder: choose another output folder"
            continue
        names[out.name] = name
        cal = str(Path(calib).resolve()) if calib else table.get(video.name)
        if cal is None:
            failed[name] = f"has no row in the calibration map {Path(calib_map).name}"
            continue
        if cal not in checked:
            try:
                Calibration.load(cal)
                checked[cal] = None
            except InputError as exc:
                checked[cal] = str(exc).splitlines()[0]
        if checked[cal]:
            failed[name] = checked[cal]
            continue
        log = None
        if focal is None and focal_from is None:
            log = focal_log_for(video, focal_logs)
            if log is None:
                failed[name] = f"has no focal log ({log_places(video, focal_logs)}) and no --focal was given"
                continue
        st = video.stat()
        for f in (cal, log):
            if f is not None and str(f) not in hashes:
                hashes[str(f)] = _sha256(f)
        key = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "calib_sha256": hashes[cal],
               "focal": focal if log is None else hashes[str(log)], "options": dict(options or {})}
        jobs.append(Job(str(video.resolve()), str(out), cal, focal, str(log) if log else None,
                        dict(options or {}), key))
    return jobs, failed


def _read_manifest(outdir):
    p = Path(outdir) / MANIFEST
    if not p.exists():
        return {}
    try:
        data = json.loads(p.read_text())
        if not isinstance(data, dict) or not isinstance(data.get("outputs"), dict):
            raise ValueError("no 'outputs' object")  # noqa: TRY004 - reported as the file's content
    except (ValueError, OSError) as exc:
        raise InputError(f"manifest {p} is unreadable ({exc}); move it away to redo everything") from None
    return data["outputs"]


def _write_json(path, data):
    from .host.imageio import output_file

    with output_file(path, suffixes=(".json",)) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")


def _remove_stale_parts(jobs):
    """Temporary files a killed worker left beside the outputs (never under the final names), and parts."""
    for job in jobs:
        for unit in [job, *(job.parts or [])]:
            out = Path(unit.output)
            for p in out.parent.glob(f".{out.stem}.*.part{out.suffix}"):
                p.unlink(missing_ok=True)
            if unit is not job:
                out.unlink(missing_ok=True)


class _Actor:
    """A Ray actor: one process, its threads pinned (before OpenCL and OpenCV start in it)."""

    def __init__(self, threads):
        os.environ["POCL_MAX_PTHREAD_COUNT"] = str(threads)
        os.environ["OMP_NUM_THREADS"] = str(threads)
        import cv2

        cv2.setNumThreads(threads)
        self.threads = threads

    def pid(self):
        return os.getpid()


class _Reporter:
    """Frames done, sent to the _Progress actor ``progress`` in steps of at least ``step``."""

    def __init__(self, progress, step):
        self.progress, self.step, self.sent = progress, step, 0

    def __call__(self, n):
        if n - self.sent >= self.step:
            self.progress.add.remote(n - self.sent)
            self.sent = n

    def finish(self, n):
        self.progress.add.remote(n - self.sent)


def _failure(exc):
    """One line for a failed input: the message (with its type where it is not bad input)."""
    kind = "" if isinstance(exc, InputError) else f"{type(exc).__name__}: "
    return kind + str(exc).splitlines()[0] if str(exc) else kind


class _Worker(_Actor):
    """A batch worker: its OpenCL context and programs kept."""

    def __init__(self, threads):
        super().__init__(threads)
        import numpy as np

        from .host.corrector import Corrector

        Corrector((16, 16), np.uint8)       # the context and the program, built once per worker

    def run(self, job, progress):
        import io

        from .host.calibration import Calibration
        from .host.stream.av import correct_video

        t0 = time.perf_counter()
        log = io.StringIO()
        report = _Reporter(progress, 25)
        try:
            stats = correct_video(job.input, job.output, Calibration.load(job.calib), focal=job.focal,
                                  focal_log=job.focal_log, progress=False, threads=self.threads,
                                  on_frame=report, segment=job.segment, log=log, **job.options)
        except Exception as exc:  # noqa: BLE001 - any failure is this input's, reported by name
            report.finish(0)
            return {"status": "failed", "reason": _failure(exc), "seconds": time.perf_counter() - t0}
        report.finish(stats["frames"])
        return {"status": "done", "frames": stats["frames"], "seconds": time.perf_counter() - t0,
                "codec": stats["codec"], "warnings": [line for line in log.getvalue().splitlines() if line],
                "worker_pid": os.getpid()}


class _Progress:
    """A Ray actor counting frames done over all workers."""

    def __init__(self):
        self.frames = 0

    def add(self, n):
        self.frames += n

    def get(self):
        return self.frames


def _check_reachable(address, timeout=5.0):
    """Fail fast, with one line, on a cluster address that nothing answers (Ray would retry for minutes)."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise InputError(f"--address must be HOST:PORT (the Ray head's GCS port, e.g. 10.0.0.5:6379), got {address!r}")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise InputError(f"cannot start or join Ray at {address}: nothing answers there ({exc.strerror or exc}); "
                         "start the head with 'ray start --head'") from None


#: Ray's own switch for one-machine use (as on macOS and Windows): the node's address is the loopback
#: address, and its services (GCS, raylet, workers) listen there only.
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def _start_ray(address, cpus, workdir):
    if not address:
        # a local batch needs nothing beyond loopback: set before Ray is imported (it reads it then) and
        # for the processes it starts
        os.environ[LOCAL_ONLY_ENV] = "0"
    try:
        import ray
    except ImportError:
        raise InputError("batch correction needs Ray: pip install 'zoomcorr[cluster]' (or pip install ray)") \
            from None
    if address and address != "auto":
        _check_reachable(address)
    if not ray.is_initialized():
        kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        # Ray puts the driver's current folder first on its workers' path: from a checkout of
        # zoomcorr they would import its source folders instead of the package
        here = os.getcwd()
        os.chdir(workdir)
        try:
            if address:
                ray.init(address=address, **kwargs)
            else:
                _loopback_only()
                # "local": a Ray of its own, never one that RAY_ADDRESS, a `ray start` on this machine or
                # another local batch has running (Ray's default would join it)
                ray.init(address="local", num_cpus=cpus, _node_ip_address="127.0.0.1", **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise InputError(f"cannot start or join Ray{f' at {address}' if address else ''}: "
                             f"{str(exc).splitlines()[0]}") from None
        finally:
            os.chdir(here)
    return ray


def _loopback_only():
    """Where Ray was imported before the switch was set (the API in a process that uses Ray already)."""
    try:
        from ray._private import ray_constants
    except ImportError:  # pragma: no cover - another Ray layout: the environment variable still holds
        return
    ray_constants.ENABLE_RAY_CLUSTER = False


def correct_many(inputs, outdir, *, calib=None, calib_map=None, focal=None, focal_logs=None, focal_from=None,
                 address=None, workers=None, threads=1, options=None, segment_s=60.0, retries=2, progress=True,
                 log=sys.stderr):
    """Correct many videos with Ray; returns the summary written to ``outdir/zoomcorr-batch.json``.

    Parameters
    ----------
    inputs : sequence of paths
        Video files, or folders of them.
    outdir : path
        The output folder (created); each output keeps its input's name.
    calib, calib_map :
        Exactly one: a calibration for every video, or a CSV with columns
        ``video`` (the file name) and ``calib`` (a path, relative to the CSV).
    focal, focal_logs :
        A focal length for every frame, or a folder of logs named after the
        videos (``flight1.SRT`` / ``.csv`` for ``flight1.mp4``); by default
        a log beside each video with its name.
    focal_from : {"klv", "telemetry"}, optional
        Instead, each video's own metadata (see
        :func:`~zoomcorr.host.stream.av.correct_video`).
    address : str, optional
        ``HOST:PORT`` of a running Ray cluster; by default a local Ray on
        this machine's cores.
    workers, threads : int
        Worker processes (default: the cluster's CPUs / ``threads``) and the
        threads of each (default 1).
    options : dict
        :func:`~zoomcorr.host.stream.av.correct_video` options (fit, crop, codec,
        crf, preset, strict, ...).
    segment_s : float or None
        Videos at least twice this long (s) are split at keyframes into parts
        of about this length, corrected in parallel and joined by stream copy
        (the other streams copied from the input); None: one job per video.
    retries : int
        Restarts of a dead worker, and retries of its job.

    Returns
    -------
    dict
        ``inputs``: every input's outcome (done, skipped, failed with its
        reason), frames, seconds; totals; ``ok`` (no input failed).
    """
    t0 = time.perf_counter()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    jobs, failed = plan(inputs, outdir, calib, calib_map, focal, focal_logs, options, focal_from)
    if not jobs and not failed:
        raise InputError("no input videos")
    manifest = _read_manifest(outdir)
    todo, outcome = [], {name: {"status": "failed", "reason": why} for name, why in failed.items()}
    for job in jobs:
        entry = manifest.get(Path(job.output).name)
        if entry and entry.get("key") == job.key and Path(job.output).exists():
            outcome[job.input] = {"status": "skipped", "output": job.output, "frames": entry.get("frames")}
        else:
            todo.append(job)
    parts = outdir / ".zoomcorr-parts"
    if segment_s and todo:
        parts.mkdir(exist_ok=True)
        todo = [split(job, segment_s, parts) for job in todo]
    _remove_stale_parts(todo)
    run = {}
    if todo:           # Ray starts only when there is something to do
        run = _run(todo, outcome, manifest, outdir, address, workers, threads, retries, progress, log)
    _remove_stale_parts(todo)
    with contextlib.suppress(OSError):
        parts.rmdir()                                  # only if empty
    summary = {"inputs": outcome, "ok": all(o["status"] != "failed" for o in outcome.values()),
               "done": sum(o["status"] == "done" for o in outcome.values()),
               "skipped": sum(o["status"] == "skipped" for o in outcome.values()),
               "failed": sum(o["status"] == "failed" for o in outcome.values()),
               "frames": sum(o.get("frames") or 0 for o in outcome.values() if o["status"] == "done"),
               "seconds": time.perf_counter() - t0, **run}
    _write_json(outdir / SUMMARY, summary)
    return summary


def _run(todo, outcome, manifest, outdir, address, workers, threads, retries, progress, log):
    from .host.stream.runner import Progress

    units = [(job, unit) for job in todo for unit in job.units()]
    with _actors(_Worker, address, outdir, workers, threads, len(todo), max_restarts=retries,
                 max_task_retries=retries) as (ray, pool, counter):
        t_run = time.perf_counter()                   # every worker up, its OpenCL built
        total = sum(_frames_hint(job.input) for job in todo)
        bar = Progress(total, enabled=progress, desc=f"{len(todo)} videos on {len(pool)} workers", file=log)
        results = {id(job): [] for job in todo}
        last_line = [time.perf_counter()]

        def tick(more):
            done = ray.get(counter.get.remote())
            bar(done)
            quiet_bar = not progress or not getattr(log, "isatty", lambda: False)()
            if quiet_bar and (time.perf_counter() - last_line[0] > 10 or not more):
                print(f"zoomcorr batch: {done}/{total or '?'} frames, "
                      f"{sum(o['status'] == 'done' for o in outcome.values())} videos done", file=log)
                last_line[0] = time.perf_counter()

        try:
            for (job, _), res in _dispatch(ray, pool, units, lambda w, ju: w.run.remote(ju[1], counter),
                                           f"worker lost after {retries} retries", tick):
                results[id(job)].append(res)
                if len(results[id(job)]) < len(job.units()):
                    continue                              # more parts of this video to come
                res = _finish(job, results[id(job)])
                outcome[job.input] = res
                if res["status"] == "done":
                    res["output"] = job.output                # a failed input has no output
                    manifest[Path(job.output).name] = {"input": job.input, "key": job.key, "frames": res["frames"],
                                                       "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
                    _write_json(outdir / MANIFEST, {"schema": "zoomcorr.batch-manifest", "outputs": manifest})
                else:
                    print(f"zoomcorr: {job.input}: failed: {res['reason']}", file=log)
        finally:
            bar.close()
        return {"workers": len(pool), "threads": threads, "run_seconds": time.perf_counter() - t_run}


@contextlib.contextmanager
def _actors(cls, address, workdir, workers, threads, tasks, **options):
    """Ray (started or joined), a pool of ``cls`` actors of ``threads`` threads each (``workers``, default
    the cluster's CPUs / ``threads``, at most ``tasks``), every one up, and a _Progress counter; all
    killed on leaving."""
    ray = _start_ray(address, None if address else os.cpu_count(), workdir)
    cpus = int(ray.cluster_resources().get("CPU", 1))
    n = max(1, min(workers or cpus // max(threads, 1), tasks))
    actor = ray.remote(num_cpus=threads, **options)(cls)
    counter = ray.remote(num_cpus=0)(_Progress).remote()
    pool = [actor.remote(threads) for _ in range(n)]
    try:
        ray.get([w.pid.remote() for w in pool])
        yield ray, pool, counter
    finally:
        for w in pool:
            ray.kill(w)
        ray.kill(counter)


def _dispatch(ray, pool, tasks, submit, lost, tick):
    """Each of ``tasks`` on an idle actor of ``pool`` (``submit(actor, task)``: its ref); yields (task,
    result) as they finish. A task whose worker was lost gets ``{"status": "failed", "reason":
    f"{lost}: why"}``. ``tick(more)`` after each wait (about every half second; ``more``: tasks left)."""
    queue, running, idle = list(tasks), {}, list(pool)
    while queue or running:
        while queue and idle:
            w, task = idle.pop(), queue.pop(0)
            running[submit(w, task)] = (w, task)
        ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
        for ref in ready:
            w, task = running.pop(ref)
            idle.append(w)
            try:
                res = ray.get(ref)
            except ray.exceptions.RayError as exc:
                res = {"status": "failed", "reason": f"{lost}: {str(exc).splitlines()[0]}"}
            yield task, res
        tick(bool(queue or running))


def _finish(job, results):
    """One video's outcome from its jobs' results: parts joined (stream copy) when all succeeded."""
    from .host.stream.segments import join_segments

    failed = [r for r in results if r["status"] != "done"]
    if failed:
        return failed[0]
    if not job.parts:
        return results[0]
    t0 = time.perf_counter()
    try:
        join_segments([p.output for p in job.parts], job.input, job.output)
    except Exception as exc:  # noqa: BLE001 - this input's failure, reported by name
        return {"status": "failed", "reason": f"joining its {len(job.parts)} parts failed: {exc}"}
    finally:
        for p in job.parts:
            Path(p.output).unlink(missing_ok=True)
    return {"status": "done", "frames": sum(r["frames"] for r in results), "parts": len(job.parts),
            "seconds": sum(r["seconds"] for r in results) + time.perf_counter() - t0,
            "codec": results[0]["codec"], "warnings": sorted({w for r in results for w in r["warnings"]}),
            "worker_pid": sorted({r["worker_pid"] for r in results})}


def _frames_hint(path):
    from .host.stream.av import VideoSource

    try:
        src = VideoSource(path)
    except InputError:
        return 0
    try:
        return src.frames_hint
    finally:
        src.close()


class _Checker(_Actor):
    """A Ray actor checking flights (:func:`~zoomcorr.calib.check.check_video`)."""

    def run(self, video, calibration, focal, options, progress):
        import io

        from .calib.check import check_video
        from .host.focal import focal_source

        report = _Reporter(progress, 10)
        try:
            check = check_video(video, calibration, focal_source(**focal), workers=self.threads, progress=report,
                                log=io.StringIO(), **options)
        except Exception as exc:  # noqa: BLE001 - any failure is this video's, reported by name
            return {"status": "failed", "reason": _failure(exc)}
        report.finish(check.sampled)
        return {"status": "done", "check": check}


def check_many(videos, calibration, focals, *, address=None, workers=None, threads=1, progress=True,
               log=sys.stderr, **options):
    """Check many flights against one calibration in parallel on Ray, a video per task.

    Parameters
    ----------
    videos : sequence of paths
        Reachable by that path from every worker (on a cluster: a shared folder).
    calibration : Calibration
    focals : sequence of dict
        Per video, the keyword arguments of :func:`~zoomcorr.host.focal.focal_source`.
    address : str, optional
        ``HOST:PORT`` of a running Ray cluster; by default a local Ray on this machine's cores,
        listening on loopback only.
    workers, threads : int
        Worker processes (default: the cluster's CPUs / ``threads``) and the threads of each.
    options :
        :func:`~zoomcorr.calib.check.check_video` options (bands, every, max_frames, drift_px, centre).

    Returns
    -------
    (list of FlightCheck, dict)
        The checks of the videos checked, in the input order, and ``{video: reason}`` of those that failed.
    """
    import tempfile

    from .host.stream.runner import Progress

    # the workers do not run in this folder: paths made absolute (on a cluster, the same there)
    given = [str(v) for v in videos]
    videos = [os.path.abspath(v) for v in given]
    focals = [{k: (os.path.abspath(v) if k in ("focal_log", "video") and isinstance(v, (str, os.PathLike)) else v)
               for k, v in f.items()} for f in focals]
    results = {}
    with _actors(_Checker, address, tempfile.gettempdir(), workers, threads, len(videos)) as (ray, pool, counter):
        every, most = options.get("every"), options.get("max_frames", 240)
        total = sum((_frames_hint(v) // every) if every else most for v in videos)
        bar = Progress(total, enabled=progress, desc=f"checking {len(videos)} flights on {len(pool)} workers",
                       file=log)
        try:
            for i, res in _dispatch(ray, pool, range(len(videos)),
                                    lambda w, i: w.run.remote(videos[i], calibration, focals[i], options, counter),
                                    "worker lost", lambda more: bar(ray.get(counter.get.remote()))):
                results[i] = res
        finally:
            bar.close()
    checks = [results[i]["check"] for i in range(len(videos)) if results[i]["status"] == "done"]
    failed = {given[i]: results[i]["reason"] for i in range(len(videos)) if results[i]["status"] != "done"}
    return checks, failed
