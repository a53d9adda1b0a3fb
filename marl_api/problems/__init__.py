"""Batched problems behind the `Problem` contract."""

from marl_api.policies.entities import Entities
from marl_api.problems.base import Problem
from marl_api.problems.pursuit import Pursuit
from marl_api.problems.repair import Repair
from marl_api.problems.spiders_flies import SpidersAndFlies
from marl_api.problems.team_game import TeamGame

__all__ = ["Problem", "Entities", "SpidersAndFlies", "TeamGame", "Repair", "Pursuit"]
