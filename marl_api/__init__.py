"""marl_api: multiagent rollout and multiagent policy iteration (Bertsekas) in PyTorch."""
from marl_api.problems.check import check_problem

__version__ = "0.1.0"
__all__ = ["check_problem", "train"]


def __getattr__(name: str):
    """`marl_api.train` (`marl_api.api.train`), imported on first use: the trainer brings Hydra
    and TensorBoard, which checking a problem does not need."""
    if name == "train":
        from marl_api.api import train
        return train
    raise AttributeError(f"module 'marl_api' has no attribute {name!r}")
