"""`marl-train` on every shipped problem with the smoke preset (which holds no problem keys): two
iterations, a resume to a third, an export, and the run's controllers evaluated from its
checkpoint, each problem in seconds; what export and `marl-eval checkpoint=` refuse; and `marl-eval
export=` on what a run deployed."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import marl_api
from marl_api.backends.exported import export_catalogue
from marl_api.cli import eval as eval_cli
from marl_api.config.validate import ConfigError
from marl_api.evaluation import evaluate
from marl_api.training.load import checkpoint_catalogue
from train_helpers import CONFIGS, compose_train, metrics, train_in_process

PROBLEM_CONFIGS = sorted(path.stem for path in (Path(CONFIGS) / "problem").glob("*.yaml"))
SMALL = [
    "trainer=smoke",
    "trainer.states=300",
    "trainer.trajectories=60",
    "trainer.chunk=150",
    "eval.episodes=20",
    "eval.max_steps=30",
    "trainer.gif=false",
    "progress=false",
    "trainer.threads=1",
]


@pytest.mark.parametrize("name", PROBLEM_CONFIGS)
def test_the_smoke_preset_trains_resumes_exports_and_evaluates_every_problem(name, tmp_path):
    run = tmp_path / "run"
    train_in_process(run, [f"problem={name}", *SMALL])
    assert [entry["iteration"] for entry in metrics(run)] == [0, 1]
    train_in_process(run, [f"resume={run}", "trainer.iterations=3"])
    assert [entry["iteration"] for entry in metrics(run)] == [0, 1, 2]
    exported = marl_api.export(run, tmp_path / "export")
    assert exported["iteration"] == 2 and (tmp_path / "export" / "policy.pt2").is_file()
    rollout = compose_train([f"problem={name}", *SMALL]).rollout
    catalogue = checkpoint_catalogue(str(run), rollout)
    problem, controllers = catalogue.problem, catalogue.controllers(["base", "policy", "autonomous"])
    states = problem.initial_states(10, torch.Generator().manual_seed(0))
    report = evaluate(problem, controllers, states, max_steps=30, seed=0)
    assert set(report) == {"base", "policy", "autonomous"}


def test_export_refuses_a_non_empty_folder_and_replaces_it_whole_when_told(tmp_path):
    run, out = tmp_path / "run", tmp_path / "export"
    train_in_process(run, ["problem=spiders_flies_small", *SMALL, "trainer.iterations=1"])
    marl_api.export(run, out)
    (out / "stray.pt2").write_text("an older export's file")
    with pytest.raises(ConfigError, match=r"out=.*export is not an empty folder.*replace=true"):
        marl_api.export(run, out)
    assert (out / "stray.pt2").read_text() == "an older export's file"
    marl_api.export(run, out, replace=True)
    assert not (out / "stray.pt2").exists() and (out / "metadata.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export", "run"]


def test_marl_eval_names_an_unreadable_or_missing_checkpoint(tmp_path):
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    for target, message in ((tmp_path / "junk.pt", "junk.pt is unreadable"), (tmp_path / "nowhere", "no run folder")):
        done = subprocess.run(
            [sys.executable, "-m", "marl_api.cli.eval", f"checkpoint={target}", "controllers=[base]"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode != 0 and "marl-eval: error: " in done.stderr + done.stdout
        assert message in done.stderr + done.stdout and "Traceback" not in done.stderr


def test_marl_eval_says_and_records_a_fallback_to_an_older_checkpoint(tmp_path):
    run = tmp_path / "run"
    train_in_process(run, ["problem=spiders_flies_small", *SMALL])
    newest = run / "iter_0001.pt"
    newest.write_bytes(newest.read_bytes()[:500])
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "marl_api.cli.eval",
            f"checkpoint={run}",
            "controllers=[base,policy]",
            "eval.episodes=10",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "iter_0001.pt is unreadable" in done.stdout + done.stderr and "falling back" in done.stdout + done.stderr
    [report] = list(tmp_path.glob("outputs/*/*/eval.json"))
    source = json.loads(report.read_text())["source"]
    assert source["checkpoint"].endswith("iter_0000.pt") and "iter_0001.pt is unreadable" in source["skipped"][0]


def compose_eval(overrides: list[str]):
    eval_cli.schema.register()
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose(config_name="eval", overrides=overrides)


def test_marl_eval_evaluates_an_export_as_its_deployed_agents(tmp_path):
    run, out = tmp_path / "run", tmp_path / "export"
    # keep_better=false: the checkpoint's policy is its network mu^1, which the export carries
    train_in_process(run, ["problem=spiders_flies_small", *SMALL, "trainer.iterations=1", "trainer.keep_better=false"])
    marl_api.export(run, out)
    names = list(eval_cli.EXPORT_DEFAULT)
    cfg = compose_eval(
        [
            f"export={out}",
            f"controllers=[{','.join(names)}]",
            "eval.episodes=20",
            "eval.max_steps=30",
            "rollout.samples=2",
            "rollout.truncation=4",
            "rollout.fallback=signal",
        ]
    )
    report = eval_cli.run(cfg, tmp_path)
    assert list(report) == names
    assert json.loads((tmp_path / "eval.json").read_text())["source"]["export"] == str(out.resolve())
    # what the export deploys is what the run trained: mu^1 as signaling policy, mu^0 as base
    deployed = export_catalogue(out, cfg.rollout)
    problem, exported = deployed.problem, deployed.controllers(["base", "policy", "autonomous"])
    trained = checkpoint_catalogue(str(run), cfg.rollout).controllers(["base", "policy", "autonomous"])
    states = problem.initial_states(64, torch.Generator().manual_seed(5))
    assert torch.equal(exported["policy"](states), trained["policy"](states))
    assert torch.equal(exported["base"](states), trained["base"](states))
    decide = {
        name: c["autonomous"](states, torch.Generator().manual_seed(2))
        for name, c in (("export", exported), ("checkpoint", trained))
    }
    assert torch.equal(decide["export"], decide["checkpoint"])


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["export=nowhere", "controllers=[base]"], "export=nowhere is not a readable marl-export folder"),
        (["export=nowhere", "checkpoint=elsewhere"], "give one source of controllers"),
        (["export=nowhere", "controllers=[base,multiagent]"], "'multiagent' is now 'base_multiagent'"),
        (["export=nowhere", "controllers=[base,nope]"], "unknown controller 'nope'"),
    ],
)
def test_marl_eval_refuses_a_bad_export_naming_it(overrides, message, tmp_path):
    with pytest.raises(ConfigError, match=message):
        eval_cli.prepare(compose_eval(overrides))


def test_marl_eval_export_takes_the_exports_rollout_settings_but_those_given(tmp_path):
    run, out = tmp_path / "run", tmp_path / "export"
    train_in_process(run, ["problem=spiders_flies_small", *SMALL, "trainer.iterations=1"])
    marl_api.export(run, out)
    deployed = json.loads((out / "metadata.json").read_text())["rollout"]
    cfg = compose_eval([f"export={out}", "controllers=[autonomous]", "eval.episodes=5", "rollout.samples=3"])
    _, controllers, _, source = eval_cli.prepare(cfg, given=frozenset({"samples"}))
    autonomous = controllers["autonomous"]
    assert autonomous.samples == 3 and source["rollout"]["samples"] == 3
    assert (autonomous.truncation, autonomous.significance, autonomous.fallback) == (
        deployed["truncation"],
        deployed["significance"],
        deployed["fallback"],
    )
    given = eval_cli.rollout_keys_given(["rollout.samples=3", "+rollout.order=[1,0]", "eval.seed=2"])
    assert given == {"samples", "order"}
