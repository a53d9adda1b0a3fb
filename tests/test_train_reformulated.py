"""The reformulated-problem input (Section IV-E) on the paper's Example 5: approximate PI with agent
2 seeing agent 1's control reaches the optimum (1, 1) that exact DP finds, where PI on the plain
input stays at the agent-by-agent optimum (0, 0) (Proposition 2)."""

from __future__ import annotations

import torch

from marl_api.exact import TabularModel, evaluate_policy, value_iteration
from marl_api.policies.networks import NetworkPolicy
from marl_api.training import checkpoint
from marl_api.training.load import trained
from train_helpers import train_in_process

EXAMPLE_5 = [
    "problem=team_game_ex5",
    "trainer.iterations=2",
    "trainer.states=64",
    "trainer.trajectories=64",
    "trainer.horizon=1",
    "trainer.exploration=0",
    "trainer.chunk=64",
    "trainer.policy_episodes=64",
    "trainer.threads=1",
    "rollout.samples=1",
    "rollout.truncation=0",
    "value.samples=1",
    "value.truncation=0",
    "value.hidden=[8]",
    "policy.hidden=[16]",
    "policy.epochs=60",
    "policy.batch_size=16",
    "policy.lr=0.01",
    "eval.episodes=4",
    "progress=false",
]


def final_policy(run_dir) -> tuple:
    saved = checkpoint.load(run_dir / "iter_0001.pt")
    run = trained(saved)
    assert isinstance(run.policy, NetworkPolicy)
    return run.problem, run.policy


def test_reformulated_pi_reaches_the_optimum_of_example_5(tmp_path):
    metrics = train_in_process(tmp_path / "run", ["policy=reformulated", *EXAMPLE_5])
    problem, policy = final_policy(tmp_path / "run")
    x0 = problem.initial_states(1)
    model = TabularModel.from_problem(problem, x0)
    optimum = value_iteration(model).J
    assert policy(x0).tolist() == [[1, 1]]
    assert torch.equal(evaluate_policy(model, policy), optimum)
    assert metrics[0]["eval"]["policy"]["mean_cost"] == 1.0  # mu^1: agent 2 now copies agent 1
    assert metrics[1]["eval"]["policy"]["mean_cost"] == 0.0  # mu^2 = (1, 1)


def test_plain_input_stays_at_the_agent_by_agent_optimum(tmp_path):
    metrics = train_in_process(tmp_path / "run", EXAMPLE_5)
    problem, policy = final_policy(tmp_path / "run")
    assert policy(problem.initial_states(1)).tolist() == [[0, 0]]
    assert [m["eval"]["policy"]["mean_cost"] for m in metrics] == [1.0, 1.0]
