"""Heuristic and network policies."""

from marl_api.policies.base import ConstantPolicy, Policy, StatesOnly, as_controller
from marl_api.policies.nearest_damage import NearestDamagePolicy
from marl_api.policies.nearest_fly import NearestFlyPolicy
from marl_api.policies.pursuit import GreedyPursuitPolicy, SurroundPursuitPolicy
from marl_api.policies.random import RandomControls

__all__ = [
    "Policy",
    "StatesOnly",
    "as_controller",
    "ConstantPolicy",
    "NearestFlyPolicy",
    "NearestDamagePolicy",
    "GreedyPursuitPolicy",
    "SurroundPursuitPolicy",
    "RandomControls",
]
