"""Bad input to every command and to the Python API, in one table: each is refused before any work,
with a message naming the bad value, leaves nothing behind and touches no existing run or export.

The commands run in this process (the console scripts' functions) in a folder
that holds a trained run, an export and a text file; the functions that do a command's work are
replaced by ones that fail the test if they are reached."""

import sys

import pytest

import marl_api
from marl_api.cli import bench as bench_cli
from marl_api.cli import eval as eval_cli
from marl_api.cli import export as export_cli
from marl_api.cli import train as train_cli
from marl_api.problems import SpidersAndFlies
from marl_api.problems.check import ContractError
from marl_api.validation import ConfigError
from train_helpers import TINY, train_in_process

BIG = str(2**70)
SMALL = ["problem=spiders_flies_small", "trainer=smoke", "progress=false"]
RUN, EXPORT = "checkpoints/run", "exports/run"

CASES = {
    # marl-train
    "train: zero samples": ("train", [*SMALL, "rollout.samples=0"], "rollout.samples must be an integer >= 1, got 0"),
    "train: NaN weight decay": (
        "train",
        [*SMALL, "value.weight_decay=nan"],
        "value.weight_decay must be a finite number >= 0, got nan",
    ),
    "train: infinite learning rate": (
        "train",
        [*SMALL, "policy.lr=inf"],
        "policy.lr must be a finite number > 0, got inf",
    ),
    "train: seed beyond 32 bits": (
        "train",
        [*SMALL, f"trainer.seed={BIG}"],
        f"trainer.seed must be an integer in [0, 2^32), got {BIG}",
    ),
    "train: evaluation seed beyond 32 bits": (
        "train",
        [*SMALL, f"eval.seed={BIG}"],
        "eval.seed must be an integer in [0, 2^32)",
    ),
    "train: empty name": ("train", [*SMALL, "name=''"], "name must be a folder name (not empty, no '/'), got ''"),
    "train: name with a slash": ("train", [*SMALL, "name=a/b"], "name must be a folder name"),
    "train: unknown key": ("train", [*SMALL, "+trainer.speed=2"], "speed is not a key of"),
    "train: no iterations": (
        "train",
        [*SMALL, "trainer.iterations=0"],
        "trainer.iterations must be an integer >= 1, got 0",
    ),
    "train: no entity read": (
        "train",
        [*SMALL, "policy.nearest=0"],
        "policy.nearest must be an integer >= 1, got 0",
    ),
    "train: rollouts never evaluated": (
        "train",
        [*SMALL, "trainer.rollout_every=0"],
        "trainer.rollout_every must be an integer >= 1, got 0",
    ),
    "train: no policy episodes": (
        "train",
        [*SMALL, "trainer.policy_episodes=0"],
        "trainer.policy_episodes must be an integer >= 2, got 0",
    ),
    "train: one evaluation episode": (
        "train",
        [*SMALL, "eval.episodes=1"],
        "eval.episodes must be an integer >= 2, got 1",
    ),
    "train: holdout above 1": ("train", [*SMALL, "trainer.holdout=1.5"], "trainer.holdout"),
    "train: unknown loss": ("train", [*SMALL, "policy.loss=hinge"], "'hinge'"),
    "train: negative significance": (
        "train",
        [*SMALL, "rollout.significance=-1"],
        "rollout.significance must be a finite number >= 0, got -1",
    ),
    "train: a grid of no cells": ("train", [*SMALL, "problem.size=[0,4]"], "size[0] must be an integer >= 1, got 0"),
    "train: Ray address without a port": (
        "train",
        [*SMALL, "backend=ray", "backend.address=head-node"],
        "backend.address must be local, auto, host:port or ray://host:port",
    ),
    "train: a name that holds a run": ("train", [*SMALL, "name=run"], "already holds a run: continue it with resume="),
    "train: resume past newer checkpoints": (
        "train",
        [f"resume={RUN}/iter_0000.pt"],
        "the run has newer checkpoints (iter_0001.pt)",
    ),
    "train: resume with another evaluation seed": (
        "train",
        [f"resume={RUN}", "eval.seed=3"],
        "resume: eval.seed=3 changes the run's eval.seed=0",
    ),
    "train: resume with another trainer seed": (
        "train",
        [f"resume={RUN}", "trainer.seed=5"],
        "resume: trainer.seed=5 changes the run's trainer.seed=0",
    ),
    "train: resume with other policy episodes": (
        "train",
        [f"resume={RUN}", "trainer.policy_episodes=7"],
        "resume: trainer.policy_episodes=7 changes the run's trainer.policy_episodes=",
    ),
    "train: resume with other network shapes": (
        "train",
        [f"resume={RUN}", "policy.hidden=[8]"],
        "resume: policy.hidden cannot change on resume",
    ),
    "train: resume of nothing": (
        "train",
        ["resume=nowhere"],
        "resume=nowhere: nowhere has no checkpoint and no config.yaml",
    ),
    "train: resume of a text file": ("train", ["resume=notes.txt"], "notes.txt is unreadable"),
    "train: a run folder under a file": (
        "train",
        ["resume=notes.txt/run"],
        "resume=notes.txt/run: cannot make the folder notes.txt/run: notes.txt is a file",
    ),
    # marl-eval
    "eval: unknown controller": ("eval", ["controllers=[nope]"], "unknown controller 'nope'"),
    "eval: no episodes": ("eval", ["eval.episodes=0"], "eval.episodes must be an integer >= 1, got 0"),
    "eval: seed beyond 32 bits": (
        "eval",
        [f"eval.seed={BIG}"],
        f"eval.seed must be an integer in [0, 2^32), got {BIG}",
    ),
    "eval: unknown environment": ("eval", ["env=gym"], "env must be one of ['model', 'pettingzoo'], got 'gym'"),
    "eval: an order that is not a permutation": (
        "eval",
        ["problem=spiders_flies_small", "rollout.order=[0,0]"],
        "rollout.order must be a permutation of 0..1",
    ),
    "eval: a missing checkpoint": ("eval", ["checkpoint=nowhere", "controllers=[base]"], "no run folder"),
    "eval: a text file as checkpoint": (
        "eval",
        ["checkpoint=notes.txt", "controllers=[base]"],
        "notes.txt is unreadable",
    ),
    "eval: a controller of an earlier version": (
        "eval",
        ["controllers=[base,multiagent]"],
        "'multiagent' is now 'base_multiagent'",
    ),
    "eval: a run's controller of an earlier version": (
        "eval",
        [f"checkpoint={RUN}", "controllers=[trained_base]"],
        "'trained_base' is now 'base'",
    ),
    "eval: an export's controller of an earlier version": (
        "eval",
        [f"export={EXPORT}", "controllers=[signaling]"],
        "'signaling' is now 'policy'",
    ),
    "eval: a trained policy's controller on a problem alone": (
        "eval",
        ["controllers=[policy_multiagent]"],
        "'policy_multiagent' needs a trained policy",
    ),
    "eval: a missing export": (
        "eval",
        ["export=nowhere", "controllers=[base]"],
        "export=nowhere is not a readable marl-export folder",
    ),
    "eval: a checkpoint and an export": (
        "eval",
        [f"checkpoint={RUN}", f"export={EXPORT}", "controllers=[base]"],
        "give one source of controllers",
    ),
    # marl-export
    "export: a missing checkpoint": ("export", ["checkpoint=nowhere", "out=exports/new"], "no run folder"),
    "export: into an export": ("export", [f"checkpoint={RUN}", f"out={EXPORT}"], "is not an empty folder"),
    "export: a folder under a file": (
        "export",
        [f"checkpoint={RUN}", "out=notes.txt/export"],
        "out=notes.txt/export: cannot make the folder notes.txt/export: notes.txt is a file",
    ),
    "export: into a folder of the user's": (
        "export",
        ["checkpoint=nowhere", "out=mine"],
        "out=mine is not an empty folder",
    ),
    "export: an unknown format": (
        "export",
        [f"checkpoint={RUN}", "out=exports/new", "format=tf"],
        "format must be 'torch' or 'onnx', got 'tf'",
    ),
    # marl-bench
    "bench: unknown key": ("bench", ["+speed=2"], "speed is not a key of BenchConfig"),
    "bench: an unwritable report": ("bench", ["output=/proc/nowhere/report.md"], "/proc/nowhere is not a folder"),
    "bench: not a Markdown report": ("bench", ["output=report.txt"], "output must name a Markdown file"),
    "bench: unknown suite": ("bench", ["suite=gpu"], "suite must be 'all' or one of"),
    "bench: negative threads": ("bench", ["threads=-1"], "threads must be an integer >= 0"),
}

PROBLEM = SpidersAndFlies(size=(4, 4), spiders=2, flies=2)
API_CASES = {
    "train(): zero samples": (
        lambda: marl_api.train(PROBLEM, "api_run", ["rollout.samples=0"]),
        ConfigError,
        "rollout.samples must be an integer >= 1, got 0",
    ),
    "train(): a problem override": (
        lambda: marl_api.train(PROBLEM, "api_run", ["problem=spiders_flies_grid"]),
        ConfigError,
        "the problem is the object given to train()",
    ),
    "train(): another problem's run": (
        lambda: marl_api.train(SpidersAndFlies(size=(5, 5), spiders=2, flies=2), RUN, ["trainer=smoke"]),
        ConfigError,
        "holds a run of the problem",
    ),
    "export(): an unknown format": (
        lambda: marl_api.export(RUN, "exports/api", format="tf"),
        ConfigError,
        "format must be 'torch' or 'onnx', got 'tf'",
    ),
    "export(): into an export": (lambda: marl_api.export(RUN, EXPORT), ConfigError, "is not an empty folder"),
    "load(): no run there": (lambda: marl_api.load("nowhere"), FileNotFoundError, "no run folder or checkpoint"),
    "load(): a controller of an earlier version": (
        lambda: marl_api.load(EXPORT).controllers(["heuristic", "signaling"]),
        ConfigError,
        "'signaling' is now 'policy'",
    ),
    "check_problem(): not a problem": (
        lambda: marl_api.check_problem("grid"),
        ContractError,
        "str does not subclass marl_api.problems.Problem",
    ),
}
MAINS = {
    "train": ("marl-train", train_cli.console),
    "eval": ("marl-eval", eval_cli.main),
    "export": ("marl-export", export_cli.console),
    "bench": ("marl-bench", bench_cli.main),
}


@pytest.fixture(scope="module")
def workplace(tmp_path_factory):
    """A folder with a two-iteration run, its export and a text file."""
    root = tmp_path_factory.mktemp("workplace")
    train_in_process(root / RUN, [*TINY, "trainer.iterations=2", "trainer.gif=false"])
    marl_api.export(root / RUN, root / EXPORT)
    (root / "notes.txt").write_text("not a checkpoint\n")
    (root / "mine").mkdir()  # a folder of the user's that looks like a command's: only a log
    (root / "mine" / "app.log").write_text("the user's own log\n")
    return root


def snapshot(root):
    """Every file under `root` and its bytes, logs and the run's lock aside (a refusal may log)."""
    return {
        p.relative_to(root): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.suffix != ".log" and p.name != ".lock"
    }


@pytest.fixture
def no_work(monkeypatch):
    def work(*args, **kwargs):
        raise AssertionError("the command started its work before refusing")

    for module, name in ((train_cli, "train"), (eval_cli, "evaluate"), (bench_cli, "run_suites")):
        monkeypatch.setattr(module, name, work)


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_command_is_refused_before_any_work_and_leaves_nothing(case, workplace, no_work, monkeypatch):
    command, args, message = CASES[case]
    program, main = MAINS[command]
    before = snapshot(workplace)
    monkeypatch.chdir(workplace)
    monkeypatch.setattr(sys, "argv", [program, *args])
    with pytest.raises(SystemExit) as refusal:
        main()
    assert str(refusal.value).startswith(f"{program}: error: ") and message in str(refusal.value), str(refusal.value)
    assert snapshot(workplace) == before
    assert sorted(p.name for p in workplace.iterdir()) == ["checkpoints", "exports", "mine", "notes.txt"]


@pytest.mark.parametrize("case", list(API_CASES))
def test_bad_input_to_the_python_api_is_refused_and_leaves_nothing(case, workplace, monkeypatch):
    call, error, message = API_CASES[case]
    before = snapshot(workplace)
    monkeypatch.chdir(workplace)
    with pytest.raises(error, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        call()
    assert snapshot(workplace) == before
    assert sorted(p.name for p in workplace.iterdir()) == ["checkpoints", "exports", "mine", "notes.txt"]
