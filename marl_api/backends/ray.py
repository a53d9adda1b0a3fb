"""The Ray backend (`backend=ray`, issue 6): chunks as Ray tasks on a local instance or a cluster.

`address="local"` starts a Ray instance in this machine (unless one is already running in this
process) with `num_workers` CPUs; any other address (`ray://head:10001`, `head:6379`, `auto`)
connects to a cluster started with `ray start --head`. Each `map` puts `shared` (the problem and
the networks' weights) in Ray's object store once; every task reads it from there. At most
`num_workers` tasks are in flight; results come back in the order of the chunks.

Faults: a task whose worker process dies is run again on a fresh worker (`max_retries` times);
the chunk's result is the same, since it depends only on the chunk. A chunk that fails on every
try, or a lost connection to the cluster, raises `BackendError`; the trainer checkpoints only
after a whole iteration, so the last good checkpoint stays as it was.
"""
from __future__ import annotations

import torch

from marl_api.backends import BackendError


def run_chunk(task, shared, chunk, threads: int):
    """In a worker: `task(shared, chunk)` with the driver's number of torch threads (results are
    bit for bit for one thread count)."""
    torch.set_num_threads(threads)
    return task(shared, chunk)


class RayBackend:
    """`map(task, shared, chunks)` as Ray tasks; `chunk_size` states or episodes a task."""

    name = "ray"

    def __init__(self, address: str = "local", num_workers: int = 2, chunk_size: int | None = 1024,
                 max_retries: int = 3):
        import ray

        self.ray, self.address = ray, address
        self.num_workers, self.chunk_size = num_workers, chunk_size
        self.started = not ray.is_initialized()
        if self.started:
            try:
                if address == "local":
                    ray.init(num_cpus=num_workers, include_dashboard=False)
                else:
                    ray.init(address=address)
            except (ConnectionError, RuntimeError, ValueError) as err:
                raise BackendError(f"backend.address={address!r}: cannot connect to a Ray cluster there ({err}); "
                                   f"start one with `ray start --head` or use backend.address=local") from err
        self.remote = ray.remote(num_cpus=1, max_retries=max_retries)(run_chunk)
        self.max_retries = max_retries

    def map(self, task, shared, chunks: list, progress=None, desc: str = "") -> list:
        ray = self.ray
        if not ray.is_initialized():
            raise BackendError(f"the connection to the Ray cluster at {self.address!r} is closed")
        try:
            shared_ref = ray.put(shared)
            threads = torch.get_num_threads()
            results, pending, submitted = [None] * len(chunks), {}, 0
            steps = range(len(chunks)) if progress is None else progress(range(len(chunks)), desc=desc)
            for _ in steps:
                while submitted < len(chunks) and len(pending) < self.num_workers:
                    pending[self.remote.remote(task, shared_ref, chunks[submitted], threads)] = submitted
                    submitted += 1
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                results[pending.pop(ref)] = ray.get(ref)
            return results
        except ray.exceptions.RayTaskError:
            raise  # the task's own exception (also an instance of its class)
        except ray.exceptions.WorkerCrashedError as err:
            raise BackendError(f"a chunk's worker died on each of its {self.max_retries + 1} tries; giving up "
                               f"({err})") from err
        except (ray.exceptions.RayError, ConnectionError) as err:
            raise BackendError(f"lost the connection to the Ray cluster at {self.address!r} ({type(err).__name__}: "
                               f"{err})") from err

    def close(self) -> None:
        """Shut down the Ray instance if this backend started it."""
        if self.started and self.ray.is_initialized():
            self.ray.shutdown()
