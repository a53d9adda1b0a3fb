"""The controller catalogue (`marl_api.catalogue`): one naming for every source of controllers, the
names of earlier versions refused naming the new one, metrics of earlier versions read in the new
names, and one call signature, `controller(x, generator)`, for every policy and controller, so that
no caller tests a controller's type."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
import torch

import marl_api
from marl_api import catalogue
from marl_api.catalogue import NAMES, NEEDS_POLICY, Catalogue, check_names, renamed_metrics
from marl_api.evaluation import evaluate
from marl_api.policies import ConstantPolicy, RandomControls, StatesOnly, as_controller
from marl_api.problems import SpidersAndFlies, TeamGame
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout
from marl_api.training import checkpoint, outputs
from marl_api.validation import ConfigError
from train_helpers import TINY, metrics, train_in_process

ROOT = Path(marl_api.__file__).resolve().parent
SCRIPTS = ROOT.parent / "scripts"
SETTINGS = {"samples": 2, "truncation": 3}


@pytest.fixture(scope="module")
def grid():
    return SpidersAndFlies(size=(4, 4), spiders=2, flies=2)


def trained_catalogue(problem, terminal_cost="j", base="mu^k") -> Catalogue:
    """A catalogue of a run whose base, policy and J~ are stand-ins (constant policies, a zero J~)."""
    j = (lambda x: torch.zeros(x.shape[:-1])) if terminal_cost else None
    return Catalogue(
        problem,
        SETTINGS,
        base=None if base is None else ConstantPolicy([0, 0]),
        policy=ConstantPolicy([1, 1]),
        terminal_cost=j,
        kind="iteration",
    )


@pytest.mark.quick
def test_every_name_builds_the_controller_it_names(grid):
    run = trained_catalogue(grid)
    assert run.names == NAMES
    built = run.controllers(list(NAMES[:-1]))  # optimal: exact DP, below on a team game
    assert built["heuristic"] is run.heuristic and built["base"] is run.base and built["policy"] is run.policy
    assert isinstance(built["random"], RandomControls)
    for p in ("heuristic", "base", "policy"):
        assert isinstance(built[f"{p}_standard"], StandardRollout) and built[f"{p}_standard"].base_policy is getattr(
            run, p
        )
        assert isinstance(built[f"{p}_multiagent"], MultiagentRollout) and built[f"{p}_multiagent"].order == [0, 1]
        assert built[f"{p}_multiagent_ordered"].order == "optimized"
        assert built[f"{p}_multiagent"].samples == 2 and built[f"{p}_multiagent"].truncation == 3
    assert isinstance(built["autonomous"], AutonomousRollout)
    assert built["autonomous"].base_policy is run.base and built["autonomous"].signaling_policy is run.policy
    assert built["autonomous_base"].base_policy is built["autonomous_base"].signaling_policy is run.base
    # J~_k ends the rollouts of mu^k; those of mu^0 (not mu^k here) and of mu^{k+1} have none
    for name, rollout in built.items():
        if name in catalogue.ROLLOUTS:
            of_base = name.startswith("base_") or name.startswith("autonomous")
            assert (rollout.terminal_cost is run.terminal_cost) == of_base, name
    game = TeamGame([[1, 0], [0, 2]])
    u = Catalogue(game).controller("optimal", game.initial_states(1))(game.initial_states(1))
    assert game.costs[u[0, 0], u[0, 1]] == 0  # an optimum of Example 3's cost table


def test_while_mu_k_is_the_heuristic_its_rollouts_end_with_j_tilde(grid):
    run = trained_catalogue(grid, base=None)
    assert run.base is run.heuristic
    assert run["heuristic_multiagent"].terminal_cost is run.terminal_cost
    assert run["policy_multiagent"].terminal_cost is None


@pytest.mark.quick
def test_a_problem_alone_has_its_heuristic_as_base_and_no_trained_policy(grid):
    alone = Catalogue(grid, SETTINGS)
    assert alone.kind == "problem" and alone.base is alone.heuristic and alone.policy is None
    assert alone.names == tuple(name for name in NAMES if name not in NEEDS_POLICY)
    for name in NEEDS_POLICY:
        with pytest.raises(ConfigError, match=f"'{name}' (needs|signals with) a trained policy"):
            alone.controllers(["base", name])


@pytest.mark.quick
@pytest.mark.parametrize(
    "old, kind, new",
    [
        ("multiagent", "problem", "base_multiagent"),
        ("multiagent", "iteration", "base_multiagent"),
        ("multiagent", "export", "base_multiagent"),
        ("multiagent", "checkpoint", "heuristic_multiagent"),
        ("standard", "problem", "base_standard"),
        ("multiagent_ordered", "problem", "base_multiagent_ordered"),
        ("autonomous", "problem", "autonomous_base"),
        ("trained_base", "checkpoint", "base"),
        ("trained_base_multiagent", "checkpoint", "base_multiagent"),
        ("signaling", "export", "policy"),
    ],
)
def test_a_name_of_an_earlier_version_is_refused_naming_the_new_one(old, kind, new):
    with pytest.raises(ConfigError, match=f"controllers: '{old}' is now '{new}'"):
        check_names(["heuristic", old], kind)
    check_names(["heuristic", new], kind)  # the new name is taken


def test_names_must_be_distinct_and_known():
    with pytest.raises(ConfigError, match="names 'base' twice"):
        check_names(["base", "base"])
    with pytest.raises(ConfigError, match="unknown controller 'heuristic_autonomous'"):
        check_names(["heuristic_autonomous"], "checkpoint")
    with pytest.raises(ConfigError, match="controllers is empty"):
        check_names([])


def test_the_rollout_settings_are_checked_when_a_rollout_is_built(grid):
    with pytest.raises(ConfigError, match="rollout.samples must be an integer >= 1, got 0"):
        Catalogue(grid, {"samples": 0}).controllers(["base_multiagent"])
    assert Catalogue(grid, {"samples": 0}).controllers(["base"])  # no rollout, nothing to check


@pytest.mark.quick
def test_metrics_of_an_earlier_version_read_in_the_new_names():
    old = {
        "iteration": 0,
        "eval": {
            "base": {"mean_cost": 3.0},
            "multiagent": {"mean_cost": 2.0},
            "autonomous": {"paired_diff_vs_autonomous_base": {"mean": 0.1}, "paired_diff_vs_multiagent": {"mean": 0.2}},
        },
        "policies": {"kept": "base", "controllers": {"base": {}, "policy": {}}},
    }
    new = renamed_metrics(old)
    assert list(new["eval"]) == ["base", "base_multiagent", "autonomous"]
    assert new["eval"]["autonomous"]["paired_diff_vs_base_multiagent"] == {"mean": 0.2}
    assert new["policies"] == old["policies"] and old["eval"]["multiagent"] == {
        "mean_cost": 2.0
    }  # not changed in place
    assert (
        renamed_metrics(new) == new
        and renamed_metrics("junk") == "junk"
        and renamed_metrics({"eval": 1}) == {"eval": 1}
    )


@pytest.mark.slow  # two short runs
def test_a_run_of_an_earlier_version_loads_evaluates_and_resumes_in_the_new_names(tmp_path):
    run = tmp_path / "run"
    train_in_process(run, [*TINY, "trainer.iterations=1", "trainer.gif=false"])
    path = run / "iter_0000.pt"
    state = torch.load(path, weights_only=True)
    entry = state["metrics"][0]  # as an earlier version wrote it
    entry["eval"]["multiagent"] = entry["eval"].pop("base_multiagent")
    entry["eval"]["autonomous"]["paired_diff_vs_multiagent"] = entry["eval"]["autonomous"].pop(
        "paired_diff_vs_base_multiagent"
    )
    state.pop("checksum")
    state["checksum"] = checkpoint.digest(state)
    torch.save(state, path)
    (run / "metrics.jsonl").write_text(json.dumps(entry) + "\n")
    loaded = checkpoint.load(path)["metrics"][0]
    assert "base_multiagent" in loaded["eval"] and "multiagent" not in loaded["eval"]
    assert "autonomous - base_multiagent" in outputs.iteration_table(loaded)
    assert marl_api.load(run).controllers(["base", "base_multiagent"])
    train_in_process(run, [f"resume={run}", "trainer.iterations=2"])
    assert [set(e["eval"]) >= {"base", "base_multiagent"} and "multiagent" not in e["eval"] for e in metrics(run)] == [
        True,
        True,
    ]


@pytest.mark.quick
def test_every_policy_and_controller_is_called_alike(grid):
    x = grid.initial_states(5, torch.Generator().manual_seed(0))
    run = trained_catalogue(grid)
    for name, controller in run.controllers(list(NAMES[:-1])).items():
        assert controller(x, torch.Generator().manual_seed(1)).shape == (5, 2), name
        assert as_controller(controller) is controller  # the library's take the generator already
    one_argument = lambda x: torch.zeros(*x.shape[:-1], 2, dtype=torch.long)  # noqa: E731
    adapted = as_controller(one_argument)
    assert isinstance(adapted, StatesOnly) and torch.equal(adapted(x, torch.Generator()), one_argument(x))
    report = evaluate(grid, {"base": run.base, "stay": one_argument}, x, max_steps=5)
    assert report["stay"].q_factors_per_decision == 0
    with pytest.raises(TypeError, match="a policy is a callable"):
        as_controller(3)


def calls_by_type(tree: ast.AST) -> list[str]:
    """The places in `tree` that test a controller's type: `isinstance(c, <a controller class>)`, and
    a call made one way or the other by a condition, `c(x, g) if ... else c(x)`."""
    classes = {"RolloutController", "StandardRollout", "MultiagentRollout", "AutonomousRollout", "Policy"}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "isinstance" and len(node.args) == 2:
            named = {n.id for n in ast.walk(node.args[1]) if isinstance(n, ast.Name)}
            named |= {n.attr for n in ast.walk(node.args[1]) if isinstance(n, ast.Attribute)}
            if named & classes:
                found.append(f"line {node.lineno}: isinstance(..., {sorted(named & classes)})")
        if isinstance(node, ast.IfExp) and all(isinstance(b, ast.Call) for b in (node.body, node.orelse)):
            if ast.dump(node.body.func) == ast.dump(node.orelse.func) and len(node.body.args) != len(node.orelse.args):
                found.append(f"line {node.lineno}: a call with or without an argument by a condition")
    return found


def test_no_caller_tests_a_controllers_type():
    found = {
        str(path.relative_to(ROOT.parent)): places
        for path in sorted([*ROOT.rglob("*.py"), *SCRIPTS.glob("*.py")])
        if (places := calls_by_type(ast.parse(path.read_text())))
    }
    assert found == {}
    # the walk sees what it looks for
    assert sorted(calls_by_type(ast.parse("u = c(x, g) if isinstance(c, RolloutController) else c(x)"))) == [
        "line 1: a call with or without an argument by a condition",
        "line 1: isinstance(..., ['RolloutController'])",
    ]
