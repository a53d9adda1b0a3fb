"""marl_api: multiagent rollout and multiagent policy iteration (Bertsekas) in PyTorch."""

from marl_api.problems.check import check_problem
from marl_api.problems.check_devices import check_devices

__version__ = "0.1.0"
__all__ = ["check_devices", "check_problem", "export", "load", "train"]


def __getattr__(name: str):
    """`marl_api.train`, `marl_api.export` and `marl_api.load` (`marl_api.api`), imported on first
    use: the trainer brings Hydra and TensorBoard, which checking a problem does not need."""
    if name in ("train", "export", "load"):
        from marl_api import api

        return getattr(api, name)
    raise AttributeError(f"module 'marl_api' has no attribute {name!r}")
