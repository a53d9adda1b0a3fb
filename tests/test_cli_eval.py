"""`marl-eval`: config composition and checks (in process), builders, and end-to-end runs of
`python -m marl_api.cli.eval`."""

from __future__ import annotations

import functools
import inspect
import json
import subprocess
import sys
import types
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf import OmegaConf

import marl_api
from marl_api import catalogue
from marl_api.catalogue import NAMES, NEEDS_POLICY, Catalogue
from marl_api.cli import eval as eval_cli
from marl_api.config import schema
from marl_api.config.validate import ConfigError
from marl_api.evaluation import evaluate
from marl_api.exact import optimal_policy
from marl_api.policies import ConstantPolicy
from marl_api.problems import TeamGame
from marl_api.problems.registry import PROBLEMS, build_problem
from marl_api.rollout import MultiagentRollout, StandardRollout

CONFIG_DIR = Path(marl_api.__file__).parent / "configs"
PROBLEM_CONFIGS = sorted(p.stem for p in (CONFIG_DIR / "problem").glob("*.yaml"))


def compose_eval(*overrides: str):
    schema.register()
    with initialize_config_dir(config_dir=str(CONFIG_DIR.resolve()), version_base="1.3"):
        return compose(config_name="eval", overrides=list(overrides))


def message(err: BaseException) -> str:
    """The message of an error and of the errors it was raised from."""
    parts = []
    while err is not None:
        parts.append(str(err))
        err = err.__cause__
    return "\n".join(parts)


def test_default_config_is_typed_and_complete():
    cfg = compose_eval()
    assert OmegaConf.get_type(cfg) is schema.EvalConfig
    assert OmegaConf.get_type(cfg.problem) is schema.PROBLEM_SCHEMAS["spiders_flies"]
    assert OmegaConf.get_type(cfg.rollout) is schema.RolloutConfig
    assert OmegaConf.get_type(cfg.eval) is schema.EvalSettings
    assert list(cfg.controllers) == ["base", "base_multiagent", "base_standard"]
    assert cfg.checkpoint is None
    assert cfg.problem.size == [10, 10] and cfg.problem.spiders == 3 and cfg.problem.flies == 6
    assert cfg.problem.fly_motion == "random" and cfg.problem.stage_cost == "time"


def test_every_shipped_family_has_a_problem_config():
    families = {compose_eval(f"problem={name}").problem.name for name in PROBLEM_CONFIGS}
    assert families == set(PROBLEMS)


@pytest.mark.parametrize("name", PROBLEM_CONFIGS)
def test_problem_config_fields_are_constructor_arguments_and_round_trip(name):
    cfg = compose_eval(f"problem={name}")
    family = cfg.problem.name
    parameters = set(inspect.signature(PROBLEMS[family].__init__).parameters) - {"self"}
    assert set(cfg.problem.keys()) - {"name"} <= parameters
    problem = build_problem(cfg.problem)
    assert build_problem(problem.config()).config() == problem.config()


def test_line_config_is_the_fig5_configuration():
    problem = build_problem(compose_eval("problem=spiders_flies_line").problem)
    assert problem.size == (12,) and problem.num_spiders == 2 and problem.num_flies == 2
    config = problem.config()
    (fly1,), (fly2,) = config["fly_start"]
    (spider1,), (spider2,) = config["spider_start"]
    assert fly1 < spider1 <= spider2 < fly2


@pytest.mark.parametrize(
    "override, key",
    [
        ("eval.episodez=3", "eval.episodez"),
        ("eval.episodes=abc", "eval.episodes"),
        ("eval.seed=zero", "eval.seed"),
        ("eval.max_steps=1.5", "eval.max_steps"),
        ("rollout.samples=many", "rollout.samples"),
        ("rollout.truncation=soon", "rollout.truncation"),
        ("rollout.sample=4", "rollout.sample"),
        ("problem.sizee=3", "problem.sizee"),
        ("problem.spiders=two", "problem.spiders"),
        ("problem.spider_start=[[1,x]]", "problem.spider_start"),
        ("problem.costs=[[1]]", "problem.costs"),  # a team-game key on a spiders-and-flies problem
        ("controllers=3", "controllers"),
        ("checkpoint=[1,2]", "checkpoint"),
        ("problem=nope", "problem/nope"),
    ],
)
def test_composition_refuses_wrong_keys_and_types_naming_the_key(override, key):
    with pytest.raises(HydraException) as caught:
        compose_eval(override)
    assert key in message(caught.value)


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["eval.episodes=0"], "eval.episodes"),
        (["eval.max_steps=0"], "eval.max_steps"),
        (["eval.reference=base_standard", "controllers=[base,base_multiagent]"], "eval.reference"),
        (["rollout.samples=0"], "rollout.samples"),
        (["rollout.truncation=-1"], "rollout.truncation"),
        (["rollout.max_batch=0"], "rollout.max_batch"),
        (["rollout.max_candidates=0"], "rollout.max_candidates"),
        (["rollout.passes=0"], "rollout.passes"),
        (["rollout.order=best"], "rollout.order"),
        (["rollout.order=[0,0,1]"], "rollout.order"),
        (["controllers=[base,foo]"], "'foo'"),
        (["controllers=[]"], "controllers"),
        (["controllers=[base,base]"], "controllers"),
        (["problem.name=nope"], "problem.name"),
        (["problem.name=team_game"], "problem.name"),
        (["+eval.foo=1"], "eval.foo"),
        (["+bar=1"], "bar"),
        (["problem.spiders=0"], "spiders"),
        (["problem.fly_motion=teleport"], "fly_motion"),
        (["problem=team_game_ex3", "problem.costs=[[1,2]]"], "costs"),
        (["problem=repair_small", "problem.deterioration=2.0"], "deterioration"),
        (["problem=repair_small"], "rollout.truncation"),  # discounted: rollout needs a truncation
        (["rollout.max_candidates=10"], "max_candidates"),  # standard rollout: 5^3 joint controls
    ],
)
def test_impossible_values_are_refused_naming_the_key(overrides, key):
    cfg = compose_eval("eval.episodes=2", *overrides)
    with pytest.raises(ConfigError) as caught:
        eval_cli.prepare(cfg)
    assert key in str(caught.value)


def test_unknown_controller_is_refused_before_any_work(monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("work started before the controller names were checked")

    monkeypatch.setattr(eval_cli, "build_problem", no_work)
    with pytest.raises(ConfigError, match="'nope'"):
        eval_cli.prepare(compose_eval("controllers=[optimal,nope]"))


@pytest.mark.quick
@pytest.mark.parametrize(
    "overrides, says",
    [
        (["controllers=[base,multiagent]"], "'multiagent' is now 'base_multiagent'"),
        (["controllers=[standard]"], "'standard' is now 'base_standard'"),
        (["controllers=[multiagent_ordered]"], "'multiagent_ordered' is now 'base_multiagent_ordered'"),
        (["controllers=[autonomous]"], "'autonomous' is now 'autonomous_base'"),
        (["controllers=[policy]"], "'policy' needs a trained policy"),
        (["controllers=[base_autonomous]"], "unknown controller 'base_autonomous'"),
        (["checkpoint=runs/x", "controllers=[multiagent]"], "'multiagent' is now 'heuristic_multiagent'"),
        (["checkpoint=runs/x", "controllers=[trained_base]"], "'trained_base' is now 'base'"),
        (
            ["checkpoint=runs/x", "controllers=[trained_base_multiagent]"],
            "'trained_base_multiagent' is now 'base_multiagent'",
        ),
        (["export=exports/x", "controllers=[heuristic,signaling]"], "'signaling' is now 'policy'"),
    ],
)
def test_the_names_of_earlier_versions_are_refused_naming_the_new_one_before_any_work(monkeypatch, overrides, says):
    def no_work(*args, **kwargs):
        raise AssertionError("work started before the controller names were checked")

    for name in ("build_problem", "checkpoint_catalogue", "exported_catalogue"):
        monkeypatch.setattr(eval_cli, name, no_work)
    with pytest.raises(ConfigError, match=says):
        eval_cli.prepare(compose_eval(*overrides))


def test_a_problems_catalogue_follows_the_names_and_the_rollout_settings():
    cfg = compose_eval(
        "problem=spiders_flies_line",
        "rollout.samples=3",
        "rollout.truncation=7",
        "rollout.order=[1,0]",
        "rollout.passes=2",
    )
    problem = build_problem(cfg.problem)
    names = [name for name in NAMES[::-1] if name not in NEEDS_POLICY]
    controllers = Catalogue(problem, cfg.rollout).controllers(names, problem.initial_states(1))
    assert list(controllers) == names
    multiagent = controllers["base_multiagent"]
    assert isinstance(multiagent, MultiagentRollout) and multiagent.order == [1, 0] and multiagent.passes == 2
    assert multiagent.samples == 3 and multiagent.truncation == 7
    assert controllers["base_multiagent_ordered"].order == "optimized"
    assert isinstance(controllers["base_standard"], StandardRollout)
    assert controllers["autonomous_base"].signaling_policy is controllers["autonomous_base"].base_policy
    assert controllers["base"] is controllers["heuristic"]  # a problem alone: its heuristic is the base


def test_optimal_refuses_a_problem_too_large_for_exact_dp(monkeypatch):
    monkeypatch.setattr(catalogue, "optimal_policy", functools.partial(optimal_policy, max_states=50))
    cfg = compose_eval("problem=spiders_flies_line", "problem.spider_start=null")
    problem = build_problem(cfg.problem)
    with pytest.raises(ConfigError, match="optimal.*max_states=50"):
        Catalogue(problem, cfg.rollout).controllers(["base", "optimal"], problem.initial_states(20))


def test_optimal_terminates_under_a_cost_free_stay():
    """With the `moves` cost, staying put is free: the optimal policy must still catch the flies."""
    cfg = compose_eval(
        "problem=spiders_flies_stationary",
        "problem.size=[3,3]",
        "problem.spiders=2",
        "problem.flies=2",
        "controllers=[base,optimal]",
        "eval.episodes=10",
        "eval.max_steps=30",
    )
    problem, controllers, states, _ = eval_cli.prepare(cfg)
    report = evaluate(problem, controllers, states, max_steps=30)
    assert report["optimal"].terminated == 1.0
    assert report["optimal"].mean <= report["base"].mean


def test_the_report_pairs_the_episodes_finished():
    """Beside the paired costs, each controller's paired difference in episodes finished: spiders
    that always stay catch no fly and finish no episode."""
    problem = build_problem(compose_eval("problem=spiders_flies_stationary", "problem.size=[3,3]").problem)
    states = problem.initial_states(40, torch.Generator().manual_seed(0))
    stay = ConstantPolicy([0] * problem.num_agents, len(problem.state_shape))
    report = evaluate(problem, {"base": problem.base_policy(), "stay": stay}, states, max_steps=30)
    finished, stays = report["base"].finished, report["stay"].finished
    assert finished.all() and not stays.any()
    assert report["stay"].finished_diff.mean == -1.0 and report["base"].finished_diff.mean == 0.0
    row = report.to_json()["controllers"]["stay"]["finished_diff"]
    assert row["vs"] == "base" and row["mean"] == -1.0


def test_missing_trainer_is_refused_clearly(monkeypatch):
    monkeypatch.setitem(sys.modules, "marl_api.training.load", None)
    with pytest.raises(ConfigError, match="marl_api.training.load"):
        eval_cli.prepare(compose_eval("checkpoint=runs/x", "controllers=[base,policy]"))


@pytest.mark.quick
def test_checkpoint_controllers_come_from_the_trainer(monkeypatch, tmp_path):
    calls = []

    def checkpoint_catalogue(checkpoint, rollout_cfg, given=None, device="cpu"):
        calls.append((checkpoint, rollout_cfg.samples))
        problem = TeamGame([[1, 0], [0, 2]])
        source = {"checkpoint": checkpoint, "skipped": []}
        return Catalogue(problem, rollout_cfg, policy=ConstantPolicy([1, 0]), kind="checkpoint", source=source)

    monkeypatch.setitem(
        sys.modules, "marl_api.training.load", types.SimpleNamespace(checkpoint_catalogue=checkpoint_catalogue)
    )
    report = eval_cli.run(
        compose_eval("checkpoint=runs/x", "controllers=[base,policy]", "eval.episodes=3", "rollout.samples=5"), tmp_path
    )
    assert calls == [("runs/x", 5)]
    assert report["policy"].mean == 0.0
    assert json.loads((tmp_path / "eval.json").read_text())["problem"]["name"] == "team_game"


def test_repair_small_runs_with_a_truncation(tmp_path):
    cfg = compose_eval(
        "problem=repair_small",
        "rollout.truncation=5",
        "rollout.samples=4",
        "controllers=[base,base_multiagent,optimal]",
        "eval.episodes=6",
        "eval.max_steps=20",
    )
    report = eval_cli.run(cfg, tmp_path)
    assert set(report) == {"base", "base_multiagent", "optimal"}
    assert report["base"].terminated == 0.0  # the repair problem never terminates
    assert report["optimal"].mean <= report["base"].mean


def run_cli(tmp_path: Path, *overrides: str) -> tuple[dict, str]:
    done = subprocess.run(
        [sys.executable, "-m", "marl_api.cli.eval", *overrides, f"hydra.run.dir={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    return json.loads((tmp_path / "eval.json").read_text()), done.stdout


def check_shape(out: dict, names: list[str], episodes: int, seed: int, max_steps: int) -> None:
    assert set(out) == {"problem", "episodes", "seed", "max_steps", "controllers"}
    assert (out["episodes"], out["seed"], out["max_steps"]) == (episodes, seed, max_steps)
    assert list(out["controllers"]) == names
    for result in out["controllers"].values():
        assert {"mean_cost", "ci95", "terminated", "q_factors_per_decision", "ms_per_decision", "paired_diff"} <= set(
            result
        )
        assert len(result["ci95"]) == 2 and set(result["paired_diff"]) == {"vs", "mean", "ci95"}
        assert result["paired_diff"]["vs"] == "base"


def test_example3_from_the_command_line(tmp_path):
    names = ["base", "base_multiagent", "autonomous_base", "base_standard", "optimal"]
    out, stdout = run_cli(
        tmp_path, "problem=team_game_ex3", f"controllers=[{','.join(names)}]", "eval.episodes=4", "eval.seed=3"
    )
    check_shape(out, names, episodes=4, seed=3, max_steps=200)
    assert out["problem"] == {"name": "team_game", "costs": [[1.0, 0.0], [0.0, 2.0]], "base": [0, 0]}
    costs = {name: r["mean_cost"] for name, r in out["controllers"].items()}
    assert costs == {"base": 1.0, "base_multiagent": 0.0, "autonomous_base": 2.0, "base_standard": 0.0, "optimal": 0.0}
    assert out["controllers"]["autonomous_base"]["paired_diff"]["mean"] == 1.0
    assert out["controllers"]["base_multiagent"]["q_factors_per_decision"] == 3.0  # m (q - 1) + 1 = 2 * 1 + 1
    assert "controller" in stdout and "autonomous" in stdout


def test_example2_line_from_the_command_line(tmp_path):
    names = ["base", "base_multiagent", "base_standard", "optimal"]
    out, _ = run_cli(
        tmp_path,
        "problem=spiders_flies_line",
        f"controllers=[{','.join(names)}]",
        "eval.episodes=2",
        "eval.max_steps=50",
    )
    check_shape(out, names, episodes=2, seed=0, max_steps=50)
    assert out["problem"]["size"] == [12] and out["problem"]["fly_start"] == [[1], [10]]
    costs = {name: r["mean_cost"] for name, r in out["controllers"].items()}
    assert costs == {"base": 11.0, "base_multiagent": 5.0, "base_standard": 5.0, "optimal": 5.0}
    assert all(r["terminated"] == 1.0 for r in out["controllers"].values())


def test_a_bad_value_exits_with_its_key(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "marl_api.cli.eval", "eval.episodes=0", f"hydra.run.dir={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode != 0
    assert "eval.episodes must be an integer >= 1, got 0" in done.stderr
    assert "Traceback" not in done.stderr


def test_the_config_store_has_a_schema_for_every_registered_family():
    from marl_api.problems.registry import PROBLEMS as REGISTRY

    assert set(schema.PROBLEM_SCHEMAS) == set(REGISTRY) and PROBLEMS is REGISTRY
