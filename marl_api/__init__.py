"""marl_api: multiagent rollout and multiagent policy iteration (Bertsekas) in PyTorch."""
__version__ = "0.1.0"
