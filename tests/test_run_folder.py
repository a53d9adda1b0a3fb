"""One process a run folder; a refused launch leaves nothing behind and touches no run; a file-system
fault is one clear error, in the output and in train.log, that keeps the last good checkpoint."""

import errno
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import marl_api
from marl_api.cli import refused
from marl_api.cli import train as train_cli
from marl_api.config.validate import ConfigError
from marl_api.problems import SpidersAndFlies
from marl_api.training import checkpoint
from marl_api.training.run_lock import RunLocked, run_lock
from train_helpers import TINY, cli, run_cli

RUN = [*TINY, "trainer.iterations=2", "trainer.gif=false"]


def files_of(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_second_process_on_a_run_folder_is_refused_at_once_naming_the_holder(tmp_path):
    first = cli([*RUN, "trainer.iterations=1000", "name=same"], tmp_path)  # runs until killed
    run_dir = tmp_path / "checkpoints" / "same"
    deadline = time.monotonic() + 60
    while not (run_dir / "config.yaml").exists():  # the first holds the folder
        assert first.poll() is None and time.monotonic() < deadline, first.stdout.read()
        time.sleep(0.02)
    second = run_cli([*RUN, "name=same"], tmp_path)
    assert first.poll() is None  # refused while the first was still running
    assert (
        second.returncode != 0 and f"{run_dir} is in use by another marl-train (process {first.pid})" in second.stdout
    ), second.stdout
    first.kill()
    first.wait()


def test_a_lock_dies_with_its_process_and_refuses_only_while_held(tmp_path):
    with run_lock(tmp_path / "run"):
        with pytest.raises(RunLocked, match="run is in use"):
            marl_api.train(
                SpidersAndFlies(size=(4, 4), spiders=2, flies=2), tmp_path / "run", ["trainer=smoke", "progress=false"]
            )
    process = cli([*RUN, "name=killed"], tmp_path)
    run_dir = tmp_path / "checkpoints" / "killed"
    deadline = time.monotonic() + 60
    while not (run_dir / "config.yaml").exists():
        assert process.poll() is None and time.monotonic() < deadline, process.stdout.read()
        time.sleep(0.02)
    process.kill()
    process.wait()
    with run_lock(run_dir):  # not stale: SIGKILL released it
        pass


@pytest.mark.parametrize("bad", ["rollout.samples=0", "trainer.seed=-1", "eval.episodes=0"])
def test_a_refused_launch_leaves_no_folder(bad, tmp_path):
    done = run_cli([*RUN, "name=refused", bad], tmp_path)
    assert done.returncode != 0 and "marl-train: error: " in done.stdout
    assert not (tmp_path / "checkpoints" / "refused").exists()
    with pytest.raises(ConfigError):
        marl_api.train(SpidersAndFlies(size=(4, 4), spiders=2, flies=2), tmp_path / "api", ["trainer=smoke", bad])
    assert not (tmp_path / "api").exists()


def test_a_timestamped_folder_taken_by_another_command_gives_the_next_free_name(tmp_path, monkeypatch):
    """`marl-eval` and `marl-bench` launched in the same second: each claims its own folder."""
    monkeypatch.setattr(refused, "CLAIMED", {})
    monkeypatch.setattr(refused, "MADE", set())
    asked = str(tmp_path / "outputs" / "day" / "12-00-00")
    (tmp_path / "outputs" / "day" / "12-00-00").mkdir(parents=True)  # another command's, this second
    (tmp_path / "outputs" / "day" / "12-00-00_1").mkdir()
    got = refused.fresh_folder(asked)
    assert got == asked + "_2" and Path(got).is_dir()
    assert refused.fresh_folder(asked) == got  # Hydra resolving the run folder again
    refused.discard(Path(got))  # a refused command: only its own folder goes
    assert not Path(got).exists() and Path(asked).is_dir() and Path(asked + "_1").is_dir()


def test_an_unnamed_run_launched_in_the_same_second_as_another_gets_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(refused, "CLAIMED", {})
    monkeypatch.setattr(refused, "MADE", set())
    (tmp_path / "checkpoints" / "2026-01-01_12-00-00").mkdir(parents=True)  # the other run's
    assert train_cli.run_dir(None, None, "2026-01-01_12-00-00") == str(Path("checkpoints") / "2026-01-01_12-00-00_1")
    named = train_cli.run_dir(None, "grid", "2026-01-01_12-00-00")
    assert named == str(Path("checkpoints") / "grid")  # as asked


@pytest.mark.parametrize("command", ["eval", "train"])
def test_printing_the_resolved_hydra_config_leaves_no_folder(tmp_path, command):
    """`marl-eval` or `marl-train --cfg hydra --resolve` resolves the timestamped run folder, which
    claims it, and runs no job (the hydra node alone: the run folder reads no job key)."""
    done = subprocess.run(
        [sys.executable, "-m", f"marl_api.cli.{command}", "--cfg", "hydra", "--resolve"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0 and "run:" in done.stdout, done.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_refused_command_aimed_at_a_run_touches_none_of_its_files(tmp_path):
    done = run_cli([*RUN, "name=run"], tmp_path)
    assert done.returncode == 0, done.stdout
    run_dir = tmp_path / "checkpoints" / "run"
    before = files_of(run_dir)
    for args in (
        [*RUN, "name=run"],
        [f"resume={run_dir}", "rollout.samples=0"],
        [f"resume={run_dir / 'iter_0000.pt'}"],
    ):
        refused = run_cli(args, tmp_path)
        assert refused.returncode != 0 and "marl-train: error: " in refused.stdout, refused.stdout
    after = files_of(run_dir)
    # the log tells of the refusals; the lock file names the last process that held the folder
    changed = [path for path in after if path.name not in ("train.log", ".lock") and after[path] != before.get(path)]
    assert changed == [] and after.keys() == before.keys()
    assert [p.name for p in checkpoint.checkpoints(run_dir)] == ["iter_0000.pt", "iter_0001.pt"]


def fail_second_checkpoint(monkeypatch, fault):
    """`torch.save` as the checkpoint writer calls it, with `fault(tmp)` raised at iteration 1's."""
    real, calls = torch.save, []

    def save(state, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:
            Path(path).write_bytes(b"PK\x03\x04 half a checkpoint")
            fault(Path(path))
        return real(state, path, *args, **kwargs)

    monkeypatch.setattr(checkpoint.torch, "save", save)


def full_disk(tmp):
    raise OSError(errno.ENOSPC, "No space left on device")


def torch_writer_failure(tmp):
    raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 29824 vs 29732")


def no_permission(tmp):
    raise PermissionError(errno.EACCES, "Permission denied", str(tmp))


def folder_deleted(tmp):
    shutil.rmtree(tmp.parent)
    raise FileNotFoundError(errno.ENOENT, "No such file or directory", str(tmp))


@pytest.mark.parametrize(
    "fault, cause",
    [
        (full_disk, "the disk is full"),
        (
            torch_writer_failure,
            r"\[enforce fail at inline_container.cc:672\] . unexpected pos 29824 vs 29732 \(\d+ MiB free",
        ),
        (no_permission, "Permission denied"),
        (folder_deleted, "the folder .*run no longer exists"),
    ],
)
def test_a_file_system_fault_is_one_clear_error_that_keeps_the_last_good_checkpoint(
    fault, cause, tmp_path, monkeypatch
):
    fail_second_checkpoint(monkeypatch, fault)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["marl-train", *RUN, "name=run"])
    with pytest.raises(SystemExit) as stop:
        train_cli.main()
    run_dir = (tmp_path / "checkpoints" / "run").resolve()
    message = str(stop.value)
    assert re.search(rf"^marl-train: error: could not write {run_dir}/iter_0001.pt: {cause}", message), message
    if fault is folder_deleted:
        assert message.endswith(f"the run folder {run_dir} is gone, with its checkpoints")
        return
    assert message.endswith(f"the last good checkpoint is {run_dir}/iter_0000.pt")
    assert checkpoint.load(run_dir / "iter_0000.pt")["iteration"] == 0
    assert not list(run_dir.glob("*.tmp.*"))
    assert f"could not write {run_dir}/iter_0001.pt" in (run_dir / "train.log").read_text()
