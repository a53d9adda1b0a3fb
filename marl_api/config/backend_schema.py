"""The `backend` config group of `marl-train` (`marl_api.backends`), registered in Hydra's
ConfigStore: where the improvement step, the value targets and the evaluation run."""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from marl_api.backends import cluster_endpoint
from marl_api.config.validate import ConfigError


@dataclass
class BackendConfig:
    """`name`: `local` (in-process) or `ray`. For `ray`: `address` is `local` (start a Ray
    instance here with `num_workers` CPUs) or a cluster's address, `host:port` or
    `ray://host:port` (`ray start --head` prints it; `auto` finds one on this machine);
    `num_workers` long-lived workers run one chunk each at a time; `max_retries`: tries again of a
    chunk whose worker died; `start_seconds`: how long the workers may take to start (an
    autoscaling cluster that adds nodes needs minutes). `chunk_size`: states or episodes a chunk
    (null: the trainer's own batching). The results do not depend on the backend, `num_workers` or
    `chunk_size`."""

    name: str = MISSING
    address: Optional[str] = MISSING  # the Ray settings: null with backend=local
    num_workers: Optional[int] = MISSING
    chunk_size: Optional[int] = MISSING
    max_retries: Optional[int] = MISSING
    start_seconds: Optional[float] = MISSING


def register() -> None:
    """Store the schema in Hydra's ConfigStore (idempotent); call before composing."""
    ConfigStore.instance().store(group="schema/backend", name="backend", node=BackendConfig)


def check_backend(backend) -> None:
    """The backend's name, sizes, address, and that Ray is installed when it is asked for."""
    if backend.name not in ("local", "ray"):
        raise ConfigError(f"backend.name must be 'local' or 'ray', got {backend.name!r}; choose with backend=ray")
    if backend.chunk_size is not None and (isinstance(backend.chunk_size, bool) or backend.chunk_size < 1):
        raise ConfigError(f"backend.chunk_size must be null or an integer >= 1, got {backend.chunk_size!r}")
    if backend.name == "ray":
        unset = [key for key in ("address", "num_workers", "max_retries", "start_seconds") if backend[key] is None]
        if unset:
            raise ConfigError(
                f"backend.name=ray leaves {', '.join(f'backend.{key}' for key in unset)} null (the local backend's "
                f"settings): choose the group with backend=ray, which sets them (on resume too)"
            )
        for key, low in (("num_workers", 1), ("max_retries", 0)):
            value = backend[key]
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
                raise ConfigError(f"backend.{key} must be an integer >= {low}, got {value!r}")
        if isinstance(backend.start_seconds, bool) or backend.start_seconds is None or not backend.start_seconds > 0:
            raise ConfigError(f"backend.start_seconds must be a number > 0, got {backend.start_seconds!r}")
        try:
            cluster_endpoint(backend.address)
        except ValueError as err:
            raise ConfigError(f"backend.{err}") from None
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("backend=ray needs Ray: pip install 'marl_api[ray]'") from None
