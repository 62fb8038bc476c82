"""Many sources at once: shards of bags or datasets, run in this process or on Ray, merged as one run.

A command (replay, evaluate, calibrate) is a :class:`FleetJob`: it plans each source into :class:`Shard` s,
runs one shard on a worker (the same function in-process and on Ray, so ``--workers 1`` and ``--workers N``
give the same frames), and merges the :class:`ShardResult` s in plan order, never in completion order.

:func:`run_fleet` is the one engine. ``workers=1`` without an address runs the shards here, one after another,
and never imports Ray. Otherwise it starts a local Ray cluster (or joins ``ray_address``; ``auto`` too) and
keeps one actor per worker, each holding the job's worker state (a Predictor, loaded once) with its own thread
count. A shard's result travels back whole, so a worker killed part-way loses nothing and counts nothing
twice: Ray restarts the actor and retries the shard. A shard whose source cannot be read comes back as a
failed result with its reason, and the rest of the fleet completes. With a :class:`ShardStore`, each finished
shard is kept on disk under a key of its source's content, the checkpoint and the settings, so ``--resume``
skips it and Ctrl-C loses only the shards still running.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import resource
import signal
import threading
import time
from contextlib import contextmanager
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: frames per shard: enough to amortise opening a bag and reading its LiDAR, few enough to balance the workers
#: and bound a worker's memory (a shard's scored pixels are held until it returns)
DEFAULT_SHARD_FRAMES = 64
#: an open-ended span's end (receive stamps are int64 nanoseconds)
END_OF_TIME = 2 ** 63 - 1


@dataclass(frozen=True)
class Shard:
    """Part of one source: frames ``span`` = [first, last] by index (``by="index"``), or receive stamps
    [start, stop) in ns (``by="time"``, bags). ``frames`` is the planned count (for the progress bar)."""

    source: str
    index: int  # position of the shard within its source
    count: int  # shards of the source
    by: str
    span: tuple[int, int]
    frames: int
    source_index: int = 0  # position of the source in the fleet: merge order

    @property
    def label(self) -> str:
        return f"{self.source} [{self.index + 1}/{self.count}]"


@dataclass
class ShardResult:
    """What a shard gives back: the job's payload (frames, pooled pixels...) or the reason it failed."""

    shard: Shard
    payload: Any = None
    error: str = ""
    frames: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0  # CPU time of the worker process (all its threads) over the shard
    worker: str = ""  # host:pid that ran it
    peak_rss_mb: float = math.nan  # the worker process's peak resident memory when the shard ended
    from_store: bool = False

    @property
    def ok(self) -> bool:
        return not self.error


class FleetJob:
    """One command over a fleet. Subclasses are picklable (Ray ships them to the workers) and implement
    :meth:`plan`, :meth:`start_worker` and :meth:`run_shard`; :meth:`settings` names what changes results."""

    #: shown in progress and errors
    name = "job"

    def plan(self, source: str, source_index: int, shard_frames: int) -> list[Shard]:
        raise NotImplementedError

    def start_worker(self) -> Any:
        """Per worker, once: the state every shard of this worker uses (e.g. the Predictor)."""
        return None

    def run_shard(self, state: Any, shard: Shard, progress: Callable[[int], None]) -> ShardResult:
        """Run one shard; ``progress(n)`` says n of its frames are done. Raise for a source that cannot be used."""
        raise NotImplementedError

    def settings(self) -> dict[str, Any]:
        """Everything besides the source that changes a shard's result (checkpoint digest, options)."""
        return {}

    def still_valid(self, result: ShardResult) -> bool:
        """Whether a stored result can stand for its shard (e.g. its output files still exist)."""
        return True

    def source_files(self, source: str) -> list[Path]:
        """The files whose content identifies ``source`` (for the resume key); default: the path's files."""
        path = Path(source.partition(":")[2] if ":" in source and not Path(source).exists() else source)
        if path.is_file():
            return [path]
        return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else []


def split_counts(count: int, shard_frames: int) -> list[tuple[int, int]]:
    """[first, last] index ranges of near-equal size, each at most ``shard_frames`` frames (none for no frames)."""
    if count <= 0:
        return []
    pieces = math.ceil(count / max(1, shard_frames))
    bounds = [round(i * count / pieces) for i in range(pieces + 1)]
    return [(bounds[i], bounds[i + 1] - 1) for i in range(pieces)]


def time_spans(stamps: Sequence[int], shard_frames: int) -> list[tuple[tuple[int, int], int]]:
    """Receive-stamp spans [start, stop) that split sorted ``stamps`` into near-equal shards, with their frame
    counts. The first span starts at 0 and the last ends at :data:`END_OF_TIME`, so every stamp falls in one;
    frames with equal stamps stay in one span."""
    import bisect

    stamps = sorted(int(t) for t in stamps)
    cuts = sorted({stamps[first] for first, _ in split_counts(len(stamps), shard_frames)[1:]})
    bounds = [0, *(c for c in cuts if c > 0), END_OF_TIME]
    spans = [((lo, hi), bisect.bisect_left(stamps, hi) - bisect.bisect_left(stamps, lo))
             for lo, hi in zip(bounds[:-1], bounds[1:])]
    return [span for span in spans if span[1]] if stamps else []


def index_shards(source: str, source_index: int, count: int, shard_frames: int) -> list[Shard]:
    ranges = split_counts(count, shard_frames)
    return [Shard(source, i, len(ranges), "index", r, r[1] - r[0] + 1, source_index) for i, r in enumerate(ranges)]


def time_shards(source: str, source_index: int, stamps: Sequence[int], shard_frames: int) -> list[Shard]:
    spans = time_spans(stamps, shard_frames)
    return [Shard(source, i, len(spans), "time", span, n, source_index) for i, (span, n) in enumerate(spans)]


# ---- resume ---------------------------------------------------------------------------------------------
def file_digest(paths: Iterable[Path], chunk: int = 1 << 20) -> str:
    """blake2b of the files' bytes (in the order given), the identity of a bag or checkpoint for resume."""
    digest = hashlib.blake2b(digest_size=16)
    for path in paths:
        with Path(path).open("rb") as f:
            while block := f.read(chunk):
                digest.update(block)
    return digest.hexdigest()


class ShardStore:
    """Finished shards on disk, keyed by (source content, job settings, shard span): ``--resume DIR``."""

    def __init__(self, folder: str | Path, job: FleetJob, resume: bool = True):
        """``resume`` False: keep finished shards (for a later ``--resume``) but run every shard now."""
        self.folder, self.resume = Path(folder), resume
        self.folder.mkdir(parents=True, exist_ok=True)
        self.job = job
        self._settings = json.dumps(job.settings(), sort_keys=True, default=str)
        self._content: dict[str, str] = {}

    def key(self, shard: Shard) -> str:
        if shard.source not in self._content:
            files = self.job.source_files(shard.source)
            self._content[shard.source] = file_digest(files) if files else f"synthetic:{shard.source}"
        text = json.dumps([self.job.name, self._content[shard.source], self._settings, shard.by, shard.span])
        return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()

    def _path(self, shard: Shard) -> Path:
        return self.folder / f"{self.key(shard)}.pkl"

    def load(self, shard: Shard) -> ShardResult | None:
        path = self._path(shard)
        if not self.resume or not path.is_file():
            return None
        try:
            result = pickle.loads(path.read_bytes())
        except Exception:  # a file cut short by a crash is rerun, not trusted
            return None
        result.shard, result.from_store = shard, True  # the source may be named differently this time
        return result if self.job.still_valid(result) else None

    def save(self, result: ShardResult) -> None:
        if not result.ok:
            return  # a failed shard reruns next time
        path = self._path(result.shard)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
        tmp.replace(path)  # atomic: an interrupted write leaves no half file under the key


# ---- running ---------------------------------------------------------------------------------------------
def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@contextmanager
def ctrl_c_deferred():
    """Hold a Ctrl-C that arrives inside the block until the block is done, then raise it as usual: a shard
    is stored and counted together, so an interrupted run's report and its store hold the same shards."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is None:
        yield  # only the main thread receives Python's signals; a handler not set from Python could not be restored
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught and callable(previous):
            previous(signal.SIGINT, None)  # Python's handler: raises KeyboardInterrupt here
        elif caught and previous == signal.SIG_DFL:
            os.kill(os.getpid(), signal.SIGINT)


def run_one(job: FleetJob, state: Any, shard: Shard, progress: Callable[[int], None]) -> ShardResult:
    """A shard on this worker, with an exception in the job turned into a failed result (the rest goes on)."""
    start, cpu = time.perf_counter(), time.process_time()
    try:
        result = job.run_shard(state, shard, progress)
    except Exception as err:
        result = ShardResult(shard, error=f"{type(err).__name__}: {err}")
    result.wall_s, result.cpu_s = time.perf_counter() - start, time.process_time() - cpu
    result.worker = f"{os.uname().nodename}:{os.getpid()}"
    result.peak_rss_mb = peak_rss_mb()
    return result


@dataclass
class FleetRun:
    """A fleet's outcome: every planned shard's result in plan order, the sources that could not be planned,
    and where the time went."""

    results: list[ShardResult]
    failed_sources: list[tuple[str, str]] = field(default_factory=list)
    workers: int = 1
    backend: str = "in-process"
    startup_s: float = 0.0  # Ray's own start-up: ray.init (cluster start or join) and the actor processes
    worker_start_s: float = 0.0  # then until every worker holds its state (imports, the model, the ONNX session)
    wall_s: float = 0.0
    interrupted: bool = False
    store: str | None = None

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.results if r.ok)

    def summary_line(self) -> str:
        rate = self.frames / self.wall_s if self.wall_s > 0 else math.nan
        reused = sum(r.from_store for r in self.results)
        failed = sum(not r.ok for r in self.results) + len(self.failed_sources)
        line = f"{self.frames} frames in {self.wall_s:.1f} s: {rate:.2f} frames/s on {self.workers} worker" + \
            ("s" if self.workers != 1 else "")
        if self.backend == "in-process":
            line += f" (in-process, no Ray); worker ready in {self.worker_start_s:.1f} s"
        else:
            line += (f" ({self.backend}); Ray start-up {self.startup_s:.1f} s, workers ready "
                     f"{self.worker_start_s:.1f} s later")
        if reused:
            line += f"; {reused} shard{'s' if reused != 1 else ''} from {self.store}"
        if failed:
            line += f"; {failed} failed"
        return line


class FleetInterrupted(Exception):
    """Ctrl-C: ``run`` holds the shards that finished (they are in the store, if one was given)."""

    def __init__(self, run: FleetRun):
        super().__init__(f"interrupted: {sum(r.ok for r in run.results)} shards finished")
        self.run = run


class FleetProgress:
    """Frames done per shard and per worker, for one bar over the fleet. A retried shard restarts its count, so
    the total never counts a frame twice."""

    def __init__(self, callback: Callable[[int, dict[str, float]], None] | None):
        self.callback = callback
        self.done: dict[tuple[int, int], int] = {}
        self.per_worker: dict[str, tuple[int, float]] = {}  # worker -> (frames, busy seconds)
        self._finished: set[tuple[int, int]] = set()

    def shard_progress(self, shard: Shard, frames: int) -> None:
        key = (shard.source_index, shard.index)
        if key not in self._finished:  # a late update of a finished shard is stale
            self.done[key] = frames
            self.report()

    def shard_done(self, result: ShardResult) -> None:
        key = (result.shard.source_index, result.shard.index)
        self._finished.add(key)
        self.done[key] = result.frames
        if result.worker and not result.from_store:
            frames, busy = self.per_worker.get(result.worker, (0, 0.0))
            self.per_worker[result.worker] = (frames + result.frames, busy + result.wall_s)
        self.report()

    def rates(self) -> dict[str, float]:
        return {w.rsplit(":", 1)[-1]: f / b for w, (f, b) in self.per_worker.items() if b > 0}

    def report(self) -> None:
        if self.callback:
            self.callback(sum(self.done.values()), self.rates())


def plan_fleet(job: FleetJob, sources: Sequence[str], shard_frames: int) -> tuple[list[Shard], list[tuple[str, str]]]:
    shards, failed = [], []
    for i, source in enumerate(dict.fromkeys(sources)):
        try:
            planned = job.plan(source, i, shard_frames)
        except Exception as err:
            failed.append((source, f"{type(err).__name__}: {err}"))
            continue
        if not planned:
            failed.append((source, "no frames"))
        shards += planned
    return shards, failed


def run_fleet(job: FleetJob, sources: Sequence[str], *, workers: int = 1, ray_address: str | None = None,
              threads_per_worker: int = 1, shard_frames: int = DEFAULT_SHARD_FRAMES, store: ShardStore | None = None,
              progress: Callable[[int, dict[str, float]], None] | None = None,
              on_workers: Callable[[list[int]], None] | None = None,
              plan: tuple[list[Shard], list[tuple[str, str]]] | None = None) -> FleetRun:
    """Plan ``sources`` into shards and run them; see the module docstring. ``progress(frames_done, rates)``
    gets the fleet's frame count and frames/s per worker; ``on_workers(pids)`` the worker processes once they
    run (tests kill one). ``plan`` reuses a plan from :func:`plan_fleet`. Raises :class:`FleetInterrupted` on
    Ctrl-C, after the finished shards are stored."""
    start = time.perf_counter()
    shards, failed_sources = plan or plan_fleet(job, sources, shard_frames)
    tracker = FleetProgress(progress)
    results: dict[Shard, ShardResult] = {}
    todo = []
    for shard in shards:
        stored = store.load(shard) if store else None
        if stored is not None:
            results[shard] = stored
            tracker.shard_done(stored)
        else:
            todo.append(shard)
    use_ray = workers > 1 or ray_address is not None
    run = FleetRun([], failed_sources, workers=workers, store=str(store.folder) if store else None,
                   backend="Ray, " + (f"cluster {ray_address}" if ray_address else "local cluster") if use_ray else "in-process")

    def finish(result: ShardResult) -> None:
        with ctrl_c_deferred():
            if store:
                store.save(result)
            results[result.shard] = result
        tracker.shard_done(result)

    try:
        if todo and use_ray:
            run.startup_s, run.worker_start_s = _run_on_ray(job, todo, workers, ray_address, threads_per_worker,
                                                            tracker, finish, on_workers)
        elif todo:
            begin = time.perf_counter()
            state = job.start_worker()
            run.worker_start_s = time.perf_counter() - begin
            if on_workers:
                on_workers([os.getpid()])
            for shard in todo:
                finish(run_one(job, state, shard, lambda n, s=shard: tracker.shard_progress(s, n)))
    except KeyboardInterrupt:
        run.results = [results[s] for s in shards if s in results]
        run.wall_s, run.interrupted = time.perf_counter() - start, True
        raise FleetInterrupted(run) from None
    run.results = [results[s] for s in shards]
    run.wall_s = time.perf_counter() - start
    return run


# ---- Ray ---------------------------------------------------------------------------------------------------
#: a shard retried this often after its worker died is reported failed
WORKER_RETRIES = 3


def _run_on_ray(job: FleetJob, shards: list[Shard], workers: int, address: str | None, threads: int,
                tracker: FleetProgress, finish: Callable[[ShardResult], None],
                on_workers: Callable[[list[int]], None] | None) -> tuple[float, float]:
    """Shards on Ray actors, longest first, one in flight per actor. Returns (Ray's start-up, then the workers'
    start-up) in seconds."""
    import ray

    begin = time.perf_counter()
    owns_cluster = not ray.is_initialized()
    if owns_cluster:
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address:
            options["address"] = address
        else:  # a local cluster with a slot for every worker's threads
            options["num_cpus"] = max(os.cpu_count() or 1, workers * threads)
            # Ray runs its workers at niceness 15 by default: beside Ray's own processes and the driver (all at 0)
            # they got a few percent of a core while importing torch and building the Predictor (workers ready
            # 15-75 s after Ray was up). Ours are the work, not background.
            options["_system_config"] = {"worker_niceness": 0}
        ray.init(**options)
    worker_cls, board_cls = _ray_classes()
    progress_actor = board_cls.remote()
    ray.get(progress_actor.read.remote())  # an actor process is up: Ray itself is ready
    startup_s = time.perf_counter() - begin
    worker_cls = worker_cls.options(num_cpus=threads, max_restarts=WORKER_RETRIES, max_task_retries=WORKER_RETRIES)
    actors = [worker_cls.remote(job, progress_actor) for _ in range(min(workers, len(shards)))]
    everyone = list(actors)  # replacements included, for the clean-up
    try:
        pids = ray.get([a.ready.remote() for a in actors])  # every actor holds its Predictor
        worker_start_s = time.perf_counter() - begin - startup_s
        queue = sorted(shards, key=lambda s: -s.frames)  # longest first: the tail is a short shard
        running: dict[Any, tuple[Any, Shard]] = {}
        idle = list(actors)
        while queue or running:
            while queue and idle:
                actor, shard = idle.pop(), queue.pop(0)
                running[actor.run.remote(shard)] = (actor, shard)
            if on_workers:  # once, with every worker's first shard in flight
                on_workers(pids)
                on_workers = None
            done, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
            for shard, frames in ray.get(progress_actor.read.remote()).items():
                tracker.shard_progress(shard, frames)
            for ref in done:
                actor, shard = running.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayActorError as err:  # the actor died more often than it may restart
                    result = ShardResult(shard, error=f"worker died {WORKER_RETRIES + 1} times: {err}")
                    actor = worker_cls.remote(job, progress_actor)  # a fresh one takes its place
                    everyone.append(actor)
                except ray.exceptions.RayError as err:
                    result = ShardResult(shard, error=f"{type(err).__name__}: {err}")
                finish(result)
                idle.append(actor)
        return startup_s, worker_start_s
    finally:
        for actor in everyone + [progress_actor]:
            try:
                ray.kill(actor, no_restart=True)
            except Exception:  # already gone
                pass
        if owns_cluster:
            ray.shutdown()


_RAY_CLASSES: tuple[Any, Any] | None = None


def _ray_classes() -> tuple[Any, Any]:
    """The actor classes, made on first use so that importing this module never imports Ray."""
    global _RAY_CLASSES
    if _RAY_CLASSES is None:
        import ray

        @ray.remote(num_cpus=0)
        class ProgressBoard:
            def __init__(self):
                self.frames: dict[Shard, int] = {}

            def update(self, shard: Shard, frames: int) -> None:
                self.frames[shard] = frames

            def read(self) -> dict[Shard, int]:
                out, self.frames = self.frames, {}
                return out

        @ray.remote
        class FleetWorker:
            def __init__(self, job: FleetJob, board):
                self.job, self.board = job, board
                self.state = job.start_worker()

            def ready(self) -> int:
                return os.getpid()

            def run(self, shard: Shard) -> ShardResult:
                last = [0.0]

                def progress(frames: int) -> None:
                    now = time.monotonic()
                    if now - last[0] > 0.25:  # a message per quarter second, not per frame
                        last[0] = now
                        self.board.update.remote(shard, frames)
                self.board.update.remote(shard, 0)  # a retried shard starts its count again
                return run_one(self.job, self.state, shard, progress)

        _RAY_CLASSES = (FleetWorker, ProgressBoard)
    return _RAY_CLASSES
