"""Heuristic and network policies."""
from marl_api.policies.base import ConstantPolicy, Policy
from marl_api.policies.nearest_damage import NearestDamagePolicy
from marl_api.policies.nearest_fly import NearestFlyPolicy

__all__ = ["Policy", "ConstantPolicy", "NearestFlyPolicy", "NearestDamagePolicy"]
