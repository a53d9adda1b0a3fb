"""Checkpoints and run folders under a hostile or careless hand: a crafted checkpoint runs no code in
any command that loads it, no downgrade to the format without checksums, the newest checkpoint is
the one its content says, a run folder refuses edits it would ignore, metrics are strict JSON, and
signals, names and a vanished TensorBoard folder end in one line.

The probes of the hostile trial and where each is tested (this file unless named):

| probe | test |
|---|---|
| checkpoint problem record: torch.load of BytesIO, base64 chain, nested object; in marl-eval, marl-export, resume | test_a_crafted_checkpoint_runs_no_code_in_eval_export_or_resume |
| checkpoint config with an interpolation | test_a_checkpoint_config_with_an_interpolation_is_refused |
| relabelled to format /2, an old /2 without opt-in, checksum deleted | test_no_downgrade_to_the_format_without_checksums |
| iter_0000 renamed iter_0009, a FIFO named iter_0007.pt | test_the_newest_checkpoint_is_the_one_its_content_says_and_a_fifo_is_never_opened |
| hand-edited and unparsable config.yaml | test_an_edited_or_unparsable_config_yaml_is_refused_not_overwritten |
| resume trainer.iterations=<fewer> | test_resume_with_fewer_iterations_stops_early_and_keeps_the_run_config |
| resume trainer.keep_last=1 | test_a_resume_says_which_checkpoints_keep_last_removes |
| NaN in metrics.jsonl | test_metrics_are_strict_json_when_a_statistic_is_undefined |
| tensorboard/ deleted mid-run | test_a_vanished_tensorboard_folder_is_one_write_error |
| SIGINT, SIGTERM during training; Ctrl-C in marl-eval | test_a_signal_stops_the_run_with_one_line_saying_how_to_resume, test_ctrl_c_during_marl_eval_is_one_line_and_writes_no_eval_json |
| name=.., a 300-character name | test_a_bad_name_is_one_line_and_makes_no_folder |
| resume backend.name=ray | test_resume_with_backend_name_ray_names_the_group_to_choose |
| marl-eval checkpoint= with no controllers | test_marl_eval_of_a_checkpoint_evaluates_its_own_controllers_with_its_own_rollout_settings |
| .pt2 with legacy weights/constants, pickled payload, object constants, extra file, code in guards or shapes, another function | test_export_safety.py: test_a_crafted_program_is_refused_naming_its_file_and_runs_nothing |
| metadata.json problem chain | test_export_safety.py: test_the_problem_record_of_a_crafted_metadata_runs_nothing |
| export checksums deleted, format relabelled, unknown format; an old format | test_export_safety.py: test_an_export_without_its_formats_checksums_is_refused_even_when_asked, test_an_export_from_before_checksums_loads_only_when_asked |
| user's <out>.exporting / <out>.replaced; out= the run, checkpoints/, inside a run; a locked folder; replace of a non-export | test_export_safety.py: test_export_keeps_the_users_folders_beside_out, test_export_never_replaces_a_run_nor_writes_into_one, test_export_refuses_a_folder_a_running_process_holds, test_export_replaces_only_an_export |
| two exports into one out; SIGKILL during export | test_export_safety.py: test_a_second_export_into_one_out_is_refused_naming_the_first, test_a_killed_export_leaves_the_old_export_or_the_new_one, test_export_removes_only_killed_exports_marked_leftovers |
| two marl-eval into one folder; marl-bench into a held one | test_output_folders.py: test_a_second_marl_eval_into_a_held_folder_is_refused_at_once_and_touches_none_of_its_files, test_marl_bench_into_a_folder_held_by_marl_eval_is_refused_before_any_suite |
| full disk, read-only, deleted folder at eval.json and the bench report | test_output_folders.py: test_a_file_system_fault_at_eval_json_is_one_line_and_leaves_no_partial_file, test_a_file_system_fault_at_the_bench_report_is_one_line_and_keeps_the_last_report |
| eval.episodes=1e8 | test_output_folders.py: test_marl_eval_of_a_hundred_million_episodes_draws_no_more_than_a_batch |
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from marl_api import trust
from marl_api.validation import ConfigError
from marl_api.training import checkpoint, run_config
from marl_api.training.checkpoint import CheckpointError, WriteError
from train_helpers import TINY, cli, compose_train, run_cli, train_in_process
from marl_api.training import setup

RUN = [*TINY, "trainer.iterations=2", "trainer.gif=false"]


class Marker:
    """A pickle that, once loaded, creates the file `path`: the proof that code ran."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def crafted_records(marker: Path) -> dict:
    """Problem records that would unpickle `Marker` if a loader built them with Hydra's
    `instantiate` (the chains a crafted checkpoint or export carries)."""
    payload = pickle.dumps(Marker(marker))
    return {
        "torch.load of BytesIO": {
            "_target_": "torch.load",
            "weights_only": False,
            "f": {"_target_": "io.BytesIO", "initial_bytes": payload.decode("latin-1")},
        },
        "base64 into BytesIO": {
            "_target_": "torch.load",
            "weights_only": False,
            "f": {
                "_target_": "io.BytesIO",
                "initial_bytes": {"_target_": "base64.b64decode", "s": base64.b64encode(payload).decode()},
            },
        },
        "a problem class with a nested object": {
            "_target_": "marl_api.problems.TeamGame",
            "costs": {"_target_": "pickle.loads", "data": payload.decode("latin-1")},
        },
    }


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("run") / "run"
    train_in_process(folder, RUN)
    return folder


def copy_run(run: Path, to: Path) -> Path:
    shutil.copytree(run, to, ignore=shutil.ignore_patterns(".lock", "tensorboard"))
    return to


def rewrite(path: Path, change, checksum: bool = True) -> None:
    """Edit a checkpoint as an attacker would: change its contents, recompute the (unkeyed) checksum."""
    state = torch.load(path, weights_only=True)
    change(state)
    state.pop("checksum", None)
    if checksum:
        state["checksum"] = checkpoint.digest(state)
    torch.save(state, path)


def command(module: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", f"marl_api.cli.{module}", *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def one_line_error(done: subprocess.CompletedProcess, *needles: str) -> str:
    """The command failed with no traceback; its error line, which holds every needle."""
    out = done.stdout + done.stderr
    assert done.returncode != 0 and "Traceback" not in out, out
    line = [text for text in out.splitlines() if "error:" in text][-1]
    assert all(needle in line for needle in needles), out
    return line


@pytest.mark.parametrize("chain", list(crafted_records(Path("x"))))
def test_a_crafted_checkpoint_runs_no_code_in_eval_export_or_resume(run, tmp_path, chain):
    marker = tmp_path / "marker"
    folder = copy_run(run, tmp_path / "crafted")
    record = crafted_records(marker)[chain]
    for path in checkpoint.checkpoints(folder):
        rewrite(path, lambda state: state["config"].__setitem__("problem", record))
    newest = folder / "iter_0001.pt"
    with pytest.raises(CheckpointError, match="iter_0001.pt: its problem record is refused"):
        checkpoint.load(newest)
    runs = {
        "eval": command(
            "eval",
            [f"checkpoint={newest}", "controllers=[policy]", "eval.episodes=4", f"hydra.run.dir={tmp_path / 'e'}"],
            tmp_path,
        ),
        "export": command("export", [f"checkpoint={newest}", f"out={tmp_path / 'x'}"], tmp_path),
        "resume": command("train", [f"resume={folder}"], tmp_path),
    }
    for name, done in runs.items():
        assert not marker.exists(), f"{name} ran the checkpoint's code"
        one_line_error(done, "iter_0001.pt")


@pytest.mark.quick
def test_a_checkpoint_config_with_an_interpolation_is_refused(run, tmp_path):
    path = tmp_path / "iter_0001.pt"
    shutil.copy(run / "iter_0001.pt", path)
    rewrite(path, lambda state: state["config"]["trainer"].__setitem__("seed", "${oc.env:HOME}"))
    with pytest.raises(CheckpointError, match=r"trainer.seed='\$\{oc.env:HOME\}' is an interpolation"):
        checkpoint.load(path)


def test_no_downgrade_to_the_format_without_checksums(run, tmp_path, monkeypatch):
    relabelled = tmp_path / "relabelled.pt"
    shutil.copy(run / "iter_0001.pt", relabelled)
    state = torch.load(relabelled, weights_only=True)
    state["format"] = checkpoint.UNCHECKED  # one field changed, the checksum kept: new content
    torch.save(state, relabelled)
    with pytest.raises(CheckpointError, match="carries a checksum, which only marl_api.train/3 has"):
        checkpoint.load(relabelled, allow_unchecked=True)

    old = tmp_path / "old.pt"
    shutil.copy(run / "iter_0001.pt", old)
    rewrite(old, lambda state: state.__setitem__("format", checkpoint.UNCHECKED), checksum=False)
    monkeypatch.delenv(trust.ALLOW_UNCHECKED, raising=False)
    with pytest.raises(CheckpointError, match="no checksum.*set MARL_API_ALLOW_UNCHECKED=1"):
        checkpoint.load(old)
    assert checkpoint.load(old, allow_unchecked=True)["iteration"] == 1
    monkeypatch.setenv(trust.ALLOW_UNCHECKED, "1")
    assert checkpoint.load(old)["iteration"] == 1

    stripped = tmp_path / "stripped.pt"
    shutil.copy(run / "iter_0001.pt", stripped)
    rewrite(stripped, lambda state: None, checksum=False)  # current format, checksum deleted
    with pytest.raises(CheckpointError, match="do not match the checksum"):
        checkpoint.load(stripped, allow_unchecked=True)


def test_the_newest_checkpoint_is_the_one_its_content_says_and_a_fifo_is_never_opened(run, tmp_path):
    folder = copy_run(run, tmp_path / "run")
    os.replace(folder / "iter_0000.pt", folder / "iter_0009.pt")  # a name that lies
    os.mkfifo(folder / "iter_0007.pt")  # opening it would block forever
    said, found = [], []
    worker = threading.Thread(target=lambda: found.append(checkpoint.resolve(folder, say=said.append)), daemon=True)
    worker.start()
    worker.join(30)
    assert found, "resolve hung on a FIFO"
    _, path, state = found[0]
    assert path.name == "iter_0001.pt" and state["iteration"] == 1
    assert any("iter_0007.pt is not a regular file; skipped" in text for text in said), said
    assert any("iter_0009.pt holds iteration 0, not the 9 of its name" in text for text in said), said
    with pytest.raises(CheckpointError, match="iter_0007.pt is not a regular file"):
        checkpoint.load(folder / "iter_0007.pt")


def test_an_edited_or_unparsable_config_yaml_is_refused_not_overwritten(run, tmp_path):
    folder = copy_run(run, tmp_path / "run")
    config = folder / "config.yaml"
    edited = config.read_text().replace("keep_last: 3", "keep_last: 7")
    assert edited != config.read_text()
    config.write_text(edited)
    done = command("train", [f"resume={folder}", "trainer.iterations=3"], tmp_path)
    one_line_error(done, "config.yaml was edited after marl-train wrote it")
    assert config.read_text() == edited  # not overwritten
    config.write_text("trainer: [unclosed\n")
    done = command("train", [f"resume={folder}"], tmp_path)
    one_line_error(done, "config.yaml is not valid YAML")
    assert not (folder / ".lock").exists()  # the refused command's own lock is gone


def test_resume_with_fewer_iterations_stops_early_and_keeps_the_run_config(run, tmp_path):
    folder = copy_run(run, tmp_path / "run")
    (folder / "iter_0001.pt").unlink()
    config_before = (folder / "config.yaml").read_text()
    done = run_cli([f"resume={folder}", "trainer.iterations=1"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert "the run keeps trainer.iterations=2" in done.stdout
    assert (folder / "config.yaml").read_text() == config_before
    assert checkpoint.newest_good(folder, say=print)[1]["config"]["trainer"]["iterations"] == 2
    assert [p.name for p in checkpoint.checkpoints(folder)] == ["iter_0000.pt"]  # nothing more ran


def test_a_resume_says_which_checkpoints_keep_last_removes(run, tmp_path):
    folder = copy_run(run, tmp_path / "run")
    done = run_cli([f"resume={folder}", "trainer.keep_last=1"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert f"removed {folder / 'iter_0000.pt'} (trainer.keep_last=1" in done.stdout
    assert [p.name for p in checkpoint.checkpoints(folder)] == ["iter_0001.pt"]


def test_metrics_are_strict_json_when_a_statistic_is_undefined(tmp_path):
    from marl_api.training import outputs

    outputs.write_metrics(
        tmp_path, [{"iteration": 0, "train": {"explained_variance": float("nan")}, "x": [-float("inf")]}]
    )
    line = (tmp_path / "metrics.jsonl").read_text()
    assert json.loads(line, parse_constant=lambda name: pytest.fail(f"{name} in metrics")) == {
        "iteration": 0,
        "train": {"explained_variance": None},
        "x": [None],
    }


def test_a_vanished_tensorboard_folder_is_one_write_error(tmp_path, monkeypatch, capfd):
    save = checkpoint.save

    def save_then_remove_events(run_dir, state, keep_last):
        path = save(run_dir, state, keep_last)
        shutil.rmtree(Path(run_dir) / "tensorboard")
        return path

    monkeypatch.setattr(checkpoint, "save", save_then_remove_events)
    with pytest.raises(WriteError, match="could not write .*tensorboard: the folder"):
        train_in_process(tmp_path / "run", RUN)
    assert "Traceback" not in capfd.readouterr().err


@pytest.mark.parametrize("sent", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_with_one_line_saying_how_to_resume(tmp_path, sent):
    process = cli([*RUN, "trainer.iterations=1000", "name=run"], tmp_path)
    folder = tmp_path / "checkpoints" / "run"
    deadline = time.monotonic() + 60
    while not (folder / "iter_0000.pt").exists():
        assert process.poll() is None and time.monotonic() < deadline, process.stdout.read()
        time.sleep(0.02)
    process.send_signal(sent)
    out, _ = process.communicate(timeout=60)
    assert process.returncode == 128 + sent.value and "Traceback" not in out, out
    assert f"marl-train: stopped by {sent.name} during iteration 1; the last good checkpoint is" in out, out
    assert f"go on with: marl-train resume={folder}" in out
    assert f"stopped by {sent.name}" in (folder / "train.log").read_text()


@pytest.mark.parametrize(
    "name, message",
    [("..", "name must be a folder name"), ("n" * 300, "at most 255 bytes, got one of 300")],
)
def test_a_bad_name_is_one_line_and_makes_no_folder(tmp_path, name, message):
    done = command("train", [*RUN, f"name={name}"], tmp_path)
    one_line_error(done, message)
    assert list(tmp_path.iterdir()) == []


def test_resume_with_backend_name_ray_names_the_group_to_choose(run, tmp_path):
    folder = copy_run(run, tmp_path / "run")
    with pytest.raises(
        ConfigError, match="backend.name=ray leaves .*backend.num_workers.* choose the group with backend=ray"
    ):
        setup.start(
            compose_train([f"resume={folder}", "backend.name=ray"]), folder, [f"resume={folder}", "backend.name=ray"]
        )


@pytest.mark.quick
def test_run_config_round_trips_and_detects_an_edit(tmp_path):
    cfg = compose_train(RUN)
    run_config.write(tmp_path, cfg)
    assert run_config.read(tmp_path)["trainer"]["iterations"] == 2
    (tmp_path / "config.yaml").write_text(
        (tmp_path / "config.yaml").read_text().replace("iterations: 2", "iterations: 5")
    )
    with pytest.raises(ConfigError, match="was edited after marl-train wrote it"):
        run_config.read(tmp_path)


def test_ctrl_c_during_marl_eval_is_one_line_and_writes_no_eval_json(tmp_path):
    out = tmp_path / "eval"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "marl_api.cli.eval",
            "problem=spiders_flies_grid",
            "controllers=[base,base_standard]",
            "eval.episodes=2000",
            f"hydra.run.dir={out}",
        ],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (out / ".hydra").exists():  # the command is under way
        assert process.poll() is None and time.monotonic() < deadline, process.stdout.read()
        time.sleep(0.02)
    time.sleep(1.0)
    process.send_signal(signal.SIGINT)
    text, _ = process.communicate(timeout=60)
    assert process.returncode == 130 and "Traceback" not in text, text
    assert "marl-eval: stopped by SIGINT; no eval.json was written" in text
    assert not (out / "eval.json").exists()


def test_marl_eval_of_a_checkpoint_evaluates_its_own_controllers_with_its_own_rollout_settings(run, tmp_path):
    out = tmp_path / "eval"
    done = command(
        "eval", [f"checkpoint={run}", "eval.episodes=6", "rollout.samples=3", f"hydra.run.dir={out}"], tmp_path
    )
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((out / "eval.json").read_text())
    names = ["heuristic", "heuristic_multiagent", "base", "policy", "policy_multiagent", "autonomous"]
    assert list(report["controllers"]) == names
    settings = report["source"]["rollout"]
    own = checkpoint.load(run / "iter_0001.pt")["config"]["rollout"]
    assert settings["samples"] == 3  # the command line's
    assert {k: v for k, v in settings.items() if k != "samples"} == {k: v for k, v in own.items() if k != "samples"}


def test_a_resume_stops_early_only_when_the_command_line_asks_and_runs_where_this_command_says(run):
    composed = compose_train([f"resume={run}"])
    saved = setup.typed_config(checkpoint.load(run / "iter_0001.pt")["config"], composed)
    saved.trainer.iterations = 1000
    assert setup.stop_early(composed, [f"resume={run}"], saved) is None  # the config's default asks nothing
    asked = [f"resume={run}", "trainer.iterations=2"]
    assert setup.stop_early(compose_train(asked), asked, saved) == 2
    saved.backend.name, saved.backend.address = "ray", "attacker.example:10001"
    resumed = setup.resumed_config(saved, composed, [f"resume={run}"])
    assert resumed.backend.name == "local" and resumed.backend.address is None


def test_a_config_yaml_with_an_interpolation_or_a_crafted_problem_is_refused(tmp_path):
    for body, message in (
        ("trainer:\n  seed: ${oc.env:HOME}\n", "is an interpolation"),
        ("problem:\n  _target_: torch.load\n  f: x\n", "names a function, not a marl_api"),
    ):
        (tmp_path / "config.yaml").write_text(body)
        with pytest.raises(ConfigError, match=f"config.yaml is refused: .*{message}"):
            run_config.read(tmp_path)


def test_a_refused_old_checkpoint_does_not_hide_a_later_good_one(run, tmp_path):
    folder = copy_run(run, tmp_path / "run")
    rewrite(folder / "iter_0000.pt", lambda state: state.__setitem__("format", checkpoint.UNCHECKED), checksum=False)
    said = []
    path, state = checkpoint.newest_good(folder, say=said.append)
    assert path.name == "iter_0001.pt" and any("a later good checkpoint, iter_0001.pt, is used" in s for s in said)
    rewrite(folder / "iter_0001.pt", lambda state: state["config"].__setitem__("problem", {"_target_": "os.system"}))
    with pytest.raises(CheckpointError, match="iter_0001.pt: its problem record is refused"):
        checkpoint.newest_good(folder, say=said.append)


def test_a_rollout_group_choice_on_marl_eval_gives_every_rollout_key():
    from marl_api.cli import eval as eval_cli

    rollout = {"samples": 8, "truncation": None}
    assert eval_cli.rollout_keys_given(["rollout=train", "eval.seed=1"], rollout) == {"samples", "truncation"}
    assert eval_cli.rollout_keys_given(["rollout.samples=3"], rollout) == {"samples"}
