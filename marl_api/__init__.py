"""marl_api: multiagent rollout and multiagent policy iteration (Bertsekas) in PyTorch."""
from marl_api.problems.check import check_problem

__version__ = "0.1.0"
__all__ = ["check_problem"]
