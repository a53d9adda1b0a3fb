"""Where batched work runs: in-process or on a Ray cluster.

A backend maps a task over chunks: `backend.map(task, shared, chunks)` returns
`[task(shared, chunk) for chunk in chunks]`, in the order of `chunks`. `task` is a module-level
function; `shared` is a dict of what every chunk needs (the problem, the networks' weights); a
chunk is a small picklable description of its share of the work (states, seeds, episode indices).
The phases of an iteration that go through a backend (the improvement step's multiagent or
reformulated rollout controls, Monte Carlo value targets, evaluation episodes) draw their
disturbances and explorations from counter-based streams keyed by the seed and the state or
episode (`marl_api.streams`), so their results do not depend on how the work is cut into chunks or
which worker runs a chunk.

- `LocalBackend` (`backend=local`, the default): in this process, one chunk after another.
- `RayBackend` (`backend=ray`): `num_workers` long-lived Ray workers, on a local Ray instance or a
  cluster, that keep the shared objects between calls (`marl_api.backends.ray`; needs
  `pip install .[ray]`).
"""

from __future__ import annotations

import re

from marl_api.backends.local import LocalBackend

CLUSTER_ADDRESS = re.compile(r"(?:ray://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(?P<port>[0-9]{1,5})")


class BackendError(RuntimeError):
    """The backend cannot run the work: no connection to the cluster, or a chunk that failed on
    every retry. Nothing of the iteration is checkpointed; the last good checkpoint stays."""


def chunk_bounds(n: int, size: int | None) -> list[tuple[int, int]]:
    """`[(start, stop)]` cutting `range(n)` into pieces of `size` (one piece when `size` is None)."""
    size = n if size is None else size
    return [(start, min(start + size, n)) for start in range(0, n, max(size, 1))] or [(0, 0)]


def cluster_endpoint(address: str) -> tuple[str, int] | None:
    """`(host, port)` of a Ray cluster address `host:port` or `ray://host:port`; None for `local` (a
    Ray instance started here) and `auto` (the cluster of this machine). ValueError otherwise."""
    if address in ("local", "auto"):
        return None
    match = CLUSTER_ADDRESS.fullmatch(address)
    if match is None or not 0 < int(match["port"]) < 65536:
        raise ValueError(f"address must be local, auto, host:port or ray://host:port, got {address!r}")
    return match["host"].strip("[]"), int(match["port"])


def make_backend(settings):
    """The backend of a `backend` config group (`marl_api.config.backend_schema.BackendConfig`)."""
    if settings.name == "local":
        return LocalBackend(chunk_size=settings.chunk_size)
    from marl_api.backends.ray import RayBackend

    return RayBackend(
        address=settings.address,
        num_workers=settings.num_workers,
        chunk_size=settings.chunk_size,
        max_retries=settings.max_retries,
        start_seconds=settings.start_seconds,
    )


__all__ = ["BackendError", "LocalBackend", "chunk_bounds", "cluster_endpoint", "make_backend"]
