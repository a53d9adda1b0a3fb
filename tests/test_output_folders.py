"""Every command's output folder is as safe as a run folder: `marl-eval` and `marl-bench` hold it
(a second command is refused at once, naming the holder), write their files whole or not at all,
turn a full disk, a read-only folder or a deleted folder into one line, and `marl-eval` plays any
number of episodes a batch at a time."""

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from marl_api.cli import bench as bench_cli
from marl_api.cli import eval as eval_cli
from marl_api.evaluation import MAX_BATCH, InitialStates, evaluate
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import MultiagentRollout
from marl_api.training.run_lock import run_lock
from test_cli_eval import compose_eval

EVAL = ["problem=team_game_ex3", "controllers=[base,base_multiagent]", "eval.episodes=3"]
REPORT = "# Benchmarks\n\nthe last good report\n"


def full_disk(folder: Path, monkeypatch) -> str:
    """The writer fills the disk half-way through each file of `folder`."""
    real = Path.write_text

    def write_text(self, text, *args, **kwargs):
        if self.parent == folder:
            real(self, text[: len(text) // 2], *args, **kwargs)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, text, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", write_text)
    return "the disk is full"


def read_only(folder: Path, monkeypatch) -> str:
    """`folder` made read-only; as root, where the mode stops no write, its files refused as on a
    read-only mount."""
    folder.chmod(0o555)
    if os.geteuid() == 0:
        real = Path.write_text

        def write_text(self, text, *args, **kwargs):
            if self.parent == folder:
                raise OSError(errno.EROFS, "Read-only file system", str(self))
            return real(self, text, *args, **kwargs)

        monkeypatch.setattr(Path, "write_text", write_text)
    return "Read-only file system" if os.geteuid() == 0 else "Permission denied"


def deleted(folder: Path, monkeypatch) -> str:
    shutil.rmtree(folder)
    return f"the folder {folder} no longer exists"


FAULTS = {"full disk": full_disk, "read-only folder": read_only, "deleted folder": deleted}


def one_line_error(stop, program: str, path: Path, cause: str, stderr: str) -> None:
    message = stop.value.code
    assert isinstance(message, str) and "\n" not in message, message
    assert message == f"{program}: error: could not write {path}: {cause}", message
    assert "Traceback" not in stderr


@pytest.mark.parametrize("fault", list(FAULTS))
def test_a_file_system_fault_at_eval_json_is_one_line_and_leaves_no_partial_file(fault, tmp_path, monkeypatch, capsys):
    folder = tmp_path / "out"
    real = eval_cli.evaluate
    causes = []

    def evaluate_then_fault(*args, **kwargs):
        report = real(*args, **kwargs)
        causes.append(FAULTS[fault](folder, monkeypatch))
        return report

    monkeypatch.setattr(eval_cli, "evaluate", evaluate_then_fault)
    monkeypatch.setattr(sys, "argv", ["marl-eval", *EVAL, f"hydra.run.dir={folder}"])
    try:
        with pytest.raises(SystemExit) as stop:
            eval_cli.main()
    finally:
        if folder.exists():
            folder.chmod(0o755)
    one_line_error(stop, "marl-eval", folder / "eval.json", causes[0], capsys.readouterr().err)
    assert not (folder / "eval.json").exists() and not (folder / "eval.tmp.json").exists()


@pytest.mark.parametrize("fault", list(FAULTS))
def test_a_file_system_fault_at_the_bench_report_is_one_line_and_keeps_the_last_report(
    fault, tmp_path, monkeypatch, capsys
):
    folder = tmp_path / "report"
    folder.mkdir()
    (folder / "BENCHMARKS.md").write_text(REPORT)
    causes = []

    def no_suites(cfg, names, say=print):
        causes.append(FAULTS[fault](folder, monkeypatch))
        return []

    monkeypatch.setattr(bench_cli, "run_suites", no_suites)
    monkeypatch.setattr(
        sys,
        "argv",
        ["marl-bench", "threads=1", f"output={folder / 'BENCHMARKS.md'}", f"hydra.run.dir={tmp_path / 'b'}"],
    )
    try:
        with pytest.raises(SystemExit) as stop:
            bench_cli.main()
    finally:
        if folder.exists():
            folder.chmod(0o755)
    one_line_error(stop, "marl-bench", folder / "BENCHMARKS.md", causes[0], capsys.readouterr().err)
    if fault != "deleted folder":
        assert sorted(p.name for p in folder.iterdir()) == ["BENCHMARKS.md"]
        assert (folder / "BENCHMARKS.md").read_text() == REPORT


def test_a_second_marl_eval_into_a_held_folder_is_refused_at_once_and_touches_none_of_its_files(tmp_path):
    folder = tmp_path / "out"
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "config.yaml").write_text("the first command's config\n")
    (folder / "eval.json").write_text("the first command's results\n")
    with run_lock(folder, "marl-eval"):
        before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
        done = subprocess.run(
            [sys.executable, "-m", "marl_api.cli.eval", *EVAL, f"hydra.run.dir={folder}"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        after = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    assert done.returncode != 0
    assert done.stderr == (
        f"marl-eval: error: {folder} is in use by another marl-eval (process {os.getpid()}); "
        f"wait for it to end, or give another hydra.run.dir=\n"
    )
    assert after == before  # the holder's .hydra, results and lock file as they were; no log


def test_marl_bench_into_a_folder_held_by_marl_eval_is_refused_before_any_suite(tmp_path, monkeypatch):
    def no_suites(*args, **kwargs):
        raise AssertionError("the suites ran in a folder another command holds")

    monkeypatch.setattr(bench_cli, "run_suites", no_suites)
    folder = tmp_path / "out"
    monkeypatch.setattr(sys, "argv", ["marl-bench", f"output={tmp_path / 'B.md'}", f"hydra.run.dir={folder}"])
    with run_lock(folder, "marl-eval"):
        with pytest.raises(SystemExit) as stop:
            bench_cli.main()
    assert stop.value.code == (
        f"marl-bench: error: {folder} is in use by another marl-eval (process {os.getpid()}); "
        f"wait for it to end, or give another hydra.run.dir="
    )
    assert not (tmp_path / "B.md").exists()


def recording(problem, monkeypatch) -> list[int]:
    """The numbers of initial states `problem` is asked for."""
    asked, real = [], problem.initial_states

    def initial_states(n, generator=None):
        asked.append(n)
        return real(n, generator)

    monkeypatch.setattr(problem, "initial_states", initial_states)
    return asked


def test_many_episodes_are_drawn_and_played_a_batch_at_a_time(monkeypatch):
    problem = SpidersAndFlies(size=(5, 5), spiders=2, flies=2)
    asked, held = recording(problem, monkeypatch), []
    base = problem.base_policy()

    def policy(x):
        held.append(len(x))
        return base(x)

    states = InitialStates(problem, 10, seed=2, max_batch=4)
    report = evaluate(problem, {"base": policy}, states, max_steps=30, seed=2)
    assert asked == [4, 4, 2] and max(held) == 4
    one_batch = evaluate(problem, {"base": base}, torch.cat(list(states)), max_steps=30, seed=2)
    assert report.episodes == 10 and torch.equal(report["base"].costs, one_batch["base"].costs)


def test_a_run_that_fits_in_one_batch_has_the_states_and_costs_of_a_single_draw():
    problem = SpidersAndFlies(size=(5, 5), spiders=2, flies=2)
    controllers = {
        "base": problem.base_policy(),
        "multiagent": MultiagentRollout(problem, problem.base_policy(), samples=4),
    }
    drawn = problem.initial_states(40, torch.Generator().manual_seed(3))
    assert [torch.equal(batch, drawn) for batch in InitialStates(problem, 40, seed=3)] == [True]
    ours = evaluate(problem, controllers, InitialStates(problem, 40, seed=3), max_steps=30, seed=3)
    today = evaluate(problem, controllers, drawn, max_steps=30, seed=3)
    for name in controllers:
        assert torch.equal(ours[name].costs, today[name].costs)
        assert ours[name].paired_diff == today[name].paired_diff


def test_marl_eval_of_a_hundred_million_episodes_draws_no_more_than_a_batch(monkeypatch):
    asked, real = [], SpidersAndFlies.initial_states

    def initial_states(self, n, generator=None):
        asked.append(n)
        assert n <= MAX_BATCH, f"{n} initial states drawn at once"
        return real(self, n, generator)

    monkeypatch.setattr(SpidersAndFlies, "initial_states", initial_states)
    problem, _, states, _ = eval_cli.prepare(compose_eval("eval.episodes=100000000", "controllers=[base]"))
    batches = iter(states)
    assert [len(next(batches)) for _ in range(2)] == [MAX_BATCH, MAX_BATCH]
    assert max(asked) == MAX_BATCH


def test_optimal_is_solved_from_the_distinct_states_of_every_batch():
    problem = SpidersAndFlies(size=(3, 3), spiders=1, flies=1)
    states = InitialStates(problem, 30, seed=0, max_batch=8)
    every = torch.cat(list(states))
    assert torch.equal(eval_cli.build_states(states, ["base", "optimal"]), torch.unique(every, dim=0))
    assert torch.equal(eval_cli.build_states(states, ["base"]), every[:8])
