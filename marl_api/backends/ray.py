"""The Ray backend (`backend=ray`): chunks on a pool of long-lived Ray workers, on a local
Ray instance or a cluster.

`address="local"` starts a Ray instance in this machine (unless one is already running in this
process) with `num_workers` CPUs; `host:port` or `ray://host:port` connects to a cluster started
with `ray start --head`, after checking that the port accepts a TCP connection within
`CONNECT_SECONDS` (Ray itself would wait about two minutes); `auto` connects to the cluster of this
machine.

The backend starts `num_workers` worker actors (one CPU each) once. A worker keeps the objects that
chunks share (the problem, the networks' weights) between calls, the `CACHED` it used last, by
fingerprint. `map` pickles each value of `shared`, its problems and networks as pickles of their
own (`marl_api.backends.shared`), puts in Ray's object store only the pickles it has not put before
(it keeps the refs of the `REMEMBERED` it used last) and sends each chunk with the fingerprints and
refs; a worker fetches a pickle only when it does not hold its object. So the problem travels once a
run, and the weights of mu^k once an iteration, though the value targets, the improvement and the
evaluation all use them. `puts` counts the pickles put, by fingerprint; `fetches()` those each
worker fetched; `close()` logs both. One chunk a worker is in flight; results come back in the
order of the chunks. Workers reuse the objects they hold: a task must not change a shared object
in a way that changes a later chunk's result (today's tasks only read them, or, like the rollout
controllers' work counters, take differences).

The workers must all start within `start_seconds` (each holds one CPU for the run; a cluster with
fewer free CPUs raises `BackendError` instead of waiting forever).

Faults: a worker whose process dies is restarted with an empty cache, fetches again what its chunk
needs and runs the chunk again (`max_retries` times); the chunk's result is the same, since it
depends only on the chunk and the shared values. A chunk whose worker died on every try, or a lost
connection to the cluster, raises `BackendError`; the trainer checkpoints only after a whole
iteration, so the last good checkpoint stays as it was. When the Ray processes of the driver's
own node die, Ray ends the driver process itself, before any handler runs; the checkpoints are
intact there too, and the run resumes.
"""

from __future__ import annotations

import logging
import signal
import socket
import threading
from collections import Counter, OrderedDict

import ray
import torch

from marl_api.backends import BackendError, cluster_endpoint
from marl_api.backends import shared as shared_pickles

CONNECT_SECONDS = 3.0
CLOSE_SECONDS = 5.0
CACHED = 32
REMEMBERED = 64
log = logging.getLogger(__name__)


class Worker:
    """A long-lived worker (the Ray actor `remote_worker`): runs `task(shared, chunk)` with the
    shared objects it holds, fetching from the object store those it does not."""

    def __init__(self):
        self.cache: OrderedDict[str, object] = OrderedDict()  # fingerprint -> object, last used last
        self.fetched: Counter[str] = Counter()

    def run(self, task, keys: dict, refs: dict, chunk, threads: int):
        """`task(shared, chunk)`, `shared[name]` the object of fingerprint `keys[name]` (`refs`: an
        object ref a fingerprint), with the driver's number of torch threads (results are bit for
        bit for one thread count)."""
        torch.set_num_threads(threads)
        return task({name: self.get(key, refs) for name, key in keys.items()}, chunk)

    def get(self, key: str, refs: dict):
        """The object of fingerprint `key`, from the cache or fetched and unpickled."""
        if key in self.cache:
            self.cache.move_to_end(key)
            return self.cache[key]
        self.fetched[key] += 1
        value = shared_pickles.load(ray.get(refs[key]), lambda part: self.get(part, refs))
        self.cache[key] = value
        while len(self.cache) > CACHED:
            self.cache.popitem(last=False)
        return value

    def fetches(self) -> Counter:
        """The pickles this worker fetched since it (re)started, by fingerprint."""
        return self.fetched


remote_worker = ray.remote(Worker)


def started_within(actors: list, ping, seconds: float, what: str, advice: str) -> None:
    """`BackendError` unless every actor answers `ping(actor)` within `seconds`, naming `what`
    and the cluster's CPUs, or the error of an actor that failed to start."""
    ready, _ = ray.wait([ping(actor) for actor in actors], num_returns=len(actors), timeout=seconds)
    try:
        ray.get(ready)
    except ray.exceptions.RayError as err:
        raise BackendError(f"{what} could not start: {type(err).__name__}: {err}") from err
    if len(ready) < len(actors):
        raise BackendError(
            f"only {len(ready)} of {what} started within {seconds:g} s; the cluster has "
            f"{ray.cluster_resources().get('CPU', 0):g} CPUs: {advice}"
        )


def check_reachable(address: str, host: str, port: int) -> None:
    """`BackendError` unless `host:port` accepts a TCP connection within `CONNECT_SECONDS`."""
    try:
        socket.create_connection((host, port), timeout=CONNECT_SECONDS).close()
    except OSError as err:
        raise BackendError(
            f"backend.address={address!r}: nothing accepts connections at {host}:{port} ({err}); "
            f"start a cluster with `ray start --head` or use backend.address=local"
        ) from err


class RayBackend:
    """`map(task, shared, chunks)` on `num_workers` long-lived Ray workers; `chunk_size` states or
    episodes a chunk; `shared` a dict."""

    name = "ray"

    def __init__(
        self,
        address: str = "local",
        num_workers: int = 2,
        chunk_size: int | None = 1024,
        max_retries: int = 3,
        start_seconds: float = 120.0,
    ):
        endpoint = cluster_endpoint(address)
        self.address, self.num_workers, self.chunk_size = address, num_workers, chunk_size
        self.start_seconds = start_seconds
        self.started = not ray.is_initialized()
        if self.started:
            if endpoint is not None:
                check_reachable(address, *endpoint)
            stops = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
            try:
                if address == "local":  # a new instance, even where `ray start` runs a cluster on this machine
                    ray.init(address="local", num_cpus=num_workers, include_dashboard=False)
                else:
                    ray.init(address=address)
            except (ConnectionError, RuntimeError, ValueError) as err:
                raise BackendError(
                    f"backend.address={address!r}: cannot connect to a Ray cluster there ({err}); "
                    f"start one with `ray start --head` or use backend.address=local"
                ) from err
            finally:  # ray.init sets its own SIGTERM handler: the command's stops stay (`cli.signals`)
                if threading.current_thread() is threading.main_thread():
                    for signum, handler in stops.items():
                        signal.signal(signum, handler)
        self.max_retries = max_retries
        options = {"num_cpus": 1, "max_restarts": -1, "max_task_retries": max_retries}
        self.workers = [remote_worker.options(**options).remote() for _ in range(num_workers)]
        self.refs: OrderedDict[str, ray.ObjectRef] = OrderedDict()  # fingerprint -> ref, last used last
        self.puts: Counter[str] = Counter()
        self.put_bytes = 0
        self.wait_started()

    def wait_started(self) -> None:
        """`BackendError` unless every worker is up within `start_seconds`: a worker holds one CPU for
        its life, and one that the cluster cannot place would leave its chunks waiting forever."""
        try:
            started_within(
                self.workers,
                lambda worker: worker.fetches.remote(),
                self.start_seconds,
                f"backend.num_workers={self.num_workers} Ray workers, one CPU each,",
                f"lower backend.num_workers, add CPUs to the cluster at {self.address!r} or raise "
                f"backend.start_seconds={self.start_seconds:g}",
            )
        except BackendError:
            self.close()
            raise

    def put(self, shared: dict) -> tuple[dict, dict]:
        """`({name: fingerprint}, {fingerprint: object ref})` for the values of `shared` and the
        problems and networks in them; only pickles not put before go into the object store."""
        pickles = shared_pickles.SharedPickles()
        keys = {name: pickles.key(value) for name, value in shared.items()}
        for key, data in pickles.pickles.items():
            if key in self.refs:
                self.refs.move_to_end(key)
            else:
                self.refs[key] = ray.put(data)
                self.puts[key] += 1
                self.put_bytes += len(data)
        refs = {key: self.refs[key] for key in pickles.pickles}
        while len(self.refs) > REMEMBERED:
            self.refs.popitem(last=False)
        return keys, refs

    def map(self, task, shared: dict, chunks: list, progress=None, desc: str = "") -> list:
        if not ray.is_initialized():
            raise BackendError(f"the connection to the Ray cluster at {self.address!r} is closed")
        try:
            keys, refs = self.put(shared)
            threads = torch.get_num_threads()
            results, pending, idle, submitted = [None] * len(chunks), {}, list(self.workers), 0
            steps = range(len(chunks)) if progress is None else progress(range(len(chunks)), desc=desc)
            for _ in steps:
                while submitted < len(chunks) and idle:
                    worker = idle.pop()
                    pending[worker.run.remote(task, keys, refs, chunks[submitted], threads)] = (submitted, worker)
                    submitted += 1
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                index, worker = pending.pop(ref)
                idle.append(worker)
                results[index] = ray.get(ref)
            return results
        except ray.exceptions.RayTaskError as err:
            if isinstance(err.cause, ray.exceptions.RayError):  # a worker could not fetch a shared object
                raise BackendError(
                    f"a worker lost its connection to the objects of the Ray cluster at "
                    f"{self.address!r} ({type(err.cause).__name__}: {err.cause})"
                ) from err
            raise  # the task's own exception (also an instance of its class)
        except ray.exceptions.ActorUnavailableError as err:
            raise BackendError(f"a worker of the Ray cluster at {self.address!r} is unreachable ({err})") from err
        except ray.exceptions.RayActorError as err:
            raise BackendError(
                f"a chunk's worker died on each of its {self.max_retries + 1} tries; giving up ({err})"
            ) from err
        except (ray.exceptions.RayError, ConnectionError) as err:
            raise BackendError(
                f"lost the connection to the Ray cluster at {self.address!r} ({type(err).__name__}: {err})"
            ) from err

    def fetches(self, timeout: float | None = None) -> list[Counter]:
        """The pickles each worker fetched since it (re)started, by fingerprint."""
        return ray.get([worker.fetches.remote() for worker in self.workers], timeout=timeout)

    def close(self) -> None:
        """End the workers, logging what went through the object store (asked of the workers for
        `CLOSE_SECONDS` at most: a worker may still be busy, or gone); shut down the Ray instance if
        this backend started it. Closing after a failure never replaces its error."""
        if not ray.is_initialized():
            return
        try:
            fetched = [sum(worker.values()) for worker in self.fetches(CLOSE_SECONDS)] if self.puts else []
        except (ray.exceptions.RayError, ConnectionError) as err:
            fetched = f"unknown ({type(err).__name__})"
        log.info(
            "Ray backend: %d shared pickles put (%.1f MB); fetched by the workers: %s",
            sum(self.puts.values()),
            self.put_bytes / 1e6,
            fetched,
        )
        try:
            for worker in self.workers:
                ray.kill(worker)
        except (ray.exceptions.RayError, ConnectionError) as err:
            log.warning("Ray backend: could not end the workers (%s: %s)", type(err).__name__, err)
        if self.started:
            ray.shutdown()
