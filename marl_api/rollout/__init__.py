"""The Q-factor engine and the rollout controllers."""

from marl_api.rollout.autonomous import AutonomousRollout
from marl_api.rollout.multiagent import MultiagentRollout
from marl_api.rollout.qfactors import QFactors, Work, q_factors
from marl_api.rollout.standard import StandardRollout

__all__ = ["q_factors", "QFactors", "Work", "StandardRollout", "MultiagentRollout", "AutonomousRollout"]
