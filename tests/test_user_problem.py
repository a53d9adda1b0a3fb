"""A problem of the user's own (the pickers of `docs/extending.md`, saved as a module
`pickers.py` in a folder of its own: not one of the shipped families) through the whole product
without any change to the library: `check_problem`, `marl-eval` with a problem config that names
it by `_target_`, `marl-train` with the smoke preset, `marl-export`, `marl-eval checkpoint=`, and
`marl_api.train` from Python, whose runs refuse a different problem."""

import importlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import marl_api
from marl_api import check_problem
from marl_api.problems.registry import build_problem, problem_record
from marl_api.config.validate import ConfigError
from marl_api.training import checkpoint

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "extending.md"
SMALL = [
    "trainer=smoke",
    "trainer.states=300",
    "trainer.trajectories=60",
    "eval.episodes=40",
    "trainer.gif=false",
    "progress=false",
]


@pytest.fixture(scope="module")
def module_folder(tmp_path_factory):
    """A folder holding the guide's `pickers.py`, on `sys.path` for the module's tests."""
    folder = tmp_path_factory.mktemp("user_module")
    (folder / "pickers.py").write_text(re.findall(r"```python\n(.*?)```", GUIDE.read_text(), flags=re.S)[0])
    sys.path.insert(0, str(folder))
    sys.modules.pop("pickers", None)
    yield folder
    sys.path.remove(str(folder))
    sys.modules.pop("pickers", None)


@pytest.fixture(scope="module")
def Pickers(module_folder):
    return importlib.import_module("pickers").Pickers


@pytest.fixture(scope="module")
def user_configs(tmp_path_factory):
    """A user's config folder holding `problem/pickers.yaml`."""
    folder = tmp_path_factory.mktemp("configs")
    (folder / "problem").mkdir()
    (folder / "problem" / "pickers.yaml").write_text(
        "_target_: pickers.Pickers\nlength: 8\npickers: 2\nitems: 3\nslip: 0.2\n"
    )
    return folder


def cli(module: str, args: list[str], cwd: Path, module_folder: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": f"{module_folder}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    done = subprocess.run(
        [sys.executable, "-m", f"marl_api.cli.{module}", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done


def test_the_user_problem_keeps_the_contract(Pickers):
    check_problem(Pickers())
    assert problem_record(Pickers(length=6)) == {
        "_target_": "pickers.Pickers",
        "length": 6,
        "pickers": 2,
        "items": 3,
        "slip": 0.2,
    }
    assert build_problem(problem_record(Pickers(length=6))).config() == Pickers(length=6).config()


def test_a_problem_class_that_cannot_be_imported_by_its_path_is_refused(Pickers):
    local = type("Local", (Pickers,), {})
    with pytest.raises(ConfigError, match="cannot be imported"):
        problem_record(local())


def test_a_target_that_is_not_a_problem_is_refused():
    with pytest.raises(ConfigError, match=r"problem._target_='collections.OrderedDict' names the standard library"):
        build_problem({"_target_": "collections.OrderedDict"})
    with pytest.raises(ConfigError, match=r"problem._target_='torch.load' names a function, not a marl_api"):
        build_problem({"_target_": "torch.load", "f": "x.pt", "weights_only": False})
    with pytest.raises(ConfigError, match=r"problem._target_='nowhere.Nothing'"):
        build_problem({"_target_": "nowhere.Nothing"})


def test_marl_eval_train_export_and_eval_checkpoint_take_the_user_problem(user_configs, module_folder, tmp_path):
    def run(module, args):
        return cli(module, args, tmp_path, module_folder)

    done = run(
        "eval",
        [
            "--config-dir",
            str(user_configs),
            "problem=pickers",
            "controllers=[base,base_multiagent]",
            "eval.episodes=30",
            "rollout.samples=4",
            "rollout.truncation=6",
        ],
    )
    assert "base_multiagent" in done.stdout
    run("train", ["--config-dir", str(user_configs), "problem=pickers", "name=pickers", *SMALL])
    folder = tmp_path / "checkpoints" / "pickers"
    _, _, saved = checkpoint.resolve(folder)
    assert saved["iteration"] == 1 and saved["config"]["problem"]["_target_"] == "pickers.Pickers"
    run("export", [f"checkpoint={folder}", f"out={tmp_path / 'export'}"])
    metadata = json.loads((tmp_path / "export" / "metadata.json").read_text())
    assert metadata["problem"]["_target_"] == "pickers.Pickers"
    done = run(
        "eval",
        [
            f"checkpoint={folder}",
            "controllers=[base,policy,policy_multiagent]",
            "eval.episodes=30",
            "rollout.samples=4",
            "rollout.truncation=6",
        ],
    )
    assert "policy_multiagent" in done.stdout
    done = run(
        "eval",
        [
            f"export={tmp_path / 'export'}",
            "controllers=[heuristic,policy,autonomous]",
            "eval.episodes=30",
            "rollout.samples=4",
            "rollout.truncation=6",
        ],
    )
    assert "policy" in done.stdout and "autonomous" in done.stdout


def test_train_from_python_writes_a_run_and_refuses_another_problem(Pickers, tmp_path):
    torch.set_num_threads(1)
    metrics = marl_api.train(Pickers(), tmp_path / "run", SMALL, say=lambda text: None)
    assert [entry["iteration"] for entry in metrics] == [0, 1]
    _, _, saved = checkpoint.resolve(tmp_path / "run")
    assert build_problem(saved["config"]["problem"]).config() == Pickers().config()
    more = marl_api.train(Pickers(), tmp_path / "run", SMALL + ["trainer.iterations=3"], say=lambda text: None)
    assert [entry["iteration"] for entry in more] == [0, 1, 2]
    with pytest.raises(ConfigError, match=r"holds a run of the problem .*'length': 8.*not of .*'length': 5"):
        marl_api.train(Pickers(length=5), tmp_path / "run", SMALL, say=lambda text: None)
    with pytest.raises(ConfigError, match="leave problem, resume and name out"):
        marl_api.train(Pickers(), tmp_path / "other", ["problem=spiders_flies_small"])
