"""Resume: a run killed with SIGKILL mid-iteration and resumed equals an
uninterrupted run bit for bit; a corrupt checkpoint is named and skipped; a NaN loss stops."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from marl_api.training import setup, loop
from marl_api.training import checkpoint
from marl_api.training.loop import TrainingDiverged
from train_helpers import (
    TINY,
    assert_same_state,
    cli,
    compose_train,
    metrics,
    run_cli,
    train_in_process,
    without_timing,
)

RUN = [*TINY, "trainer.iterations=3", "trainer.gif=false", "trainer.revisit=0.5"]  # the second pass too
SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def finished_run(tmp_path_factory, folder: str, args: list[str]):
    """The run folder of `marl-train ARGS`, run to its end in a fresh folder."""
    cwd = tmp_path_factory.mktemp(folder)
    done = run_cli([*args, "name=run"], cwd)
    assert done.returncode == 0, done.stdout
    return cwd / "checkpoints" / "run"


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    return finished_run(tmp_path_factory, "uninterrupted", RUN)


def test_sigkill_mid_iteration_then_resume_equals_uninterrupted(uninterrupted, tmp_path):
    process = cli([*RUN, "name=run"], tmp_path)
    run_dir = tmp_path / "checkpoints" / "run"
    deadline = time.monotonic() + 60
    while not (run_dir / "iter_0000.pt").exists():  # then iteration 1 is under way
        assert process.poll() is None and time.monotonic() < deadline, process.stdout.read()
        time.sleep(0.02)
    time.sleep(0.5)
    process.kill()  # SIGKILL
    process.wait()
    assert not (run_dir / "iter_0002.pt").exists()
    done = run_cli([f"resume={run_dir}"], tmp_path)
    assert done.returncode == 0, done.stdout
    for name in ("iter_0000.pt", "iter_0001.pt", "iter_0002.pt"):
        assert_same_state(checkpoint.load(run_dir / name), checkpoint.load(uninterrupted / name))
    assert without_timing(metrics(run_dir)) == without_timing(metrics(uninterrupted))
    events = EventAccumulator(str(run_dir / "tensorboard")).Reload()  # one event a step, the killed run's purged
    assert [e.step for e in events.Scalars("train/value_loss")] == [0, 1, 2]
    assert [e.value for e in events.Scalars("eval/policy/mean_cost")] == pytest.approx(
        [m["eval"]["policy"]["mean_cost"] for m in metrics(uninterrupted)]
    )


def copy_run(uninterrupted, run_dir):
    run_dir.mkdir()
    for name in ("iter_0000.pt", "iter_0001.pt", "iter_0002.pt", "config.yaml"):
        (run_dir / name).write_bytes((uninterrupted / name).read_bytes())


def test_corrupt_checkpoint_is_named_and_resume_of_the_folder_falls_back(uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    copy_run(uninterrupted, run_dir)
    newest = run_dir / "iter_0002.pt"
    newest.write_bytes(newest.read_bytes()[:1000])  # truncated, as by a crash mid-write on a bad disk
    with pytest.raises(checkpoint.CheckpointError, match="iter_0002.pt is unreadable"):
        checkpoint.load(newest)
    done = run_cli([f"resume={newest}"], tmp_path)  # a file asked for by name is never swapped for another
    assert done.returncode != 0 and "iter_0002.pt is unreadable" in done.stdout, done.stdout
    done = run_cli([f"resume={run_dir}"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert "iter_0002.pt is unreadable" in done.stdout and "falling back" in done.stdout
    assert "resume: from " in done.stdout and "iter_0001.pt (iteration 1 done)" in done.stdout
    assert_same_state(checkpoint.load(newest), checkpoint.load(uninterrupted / "iter_0002.pt"))


def flip_weight_bytes(path, saved: dict) -> None:
    """Flip 64 bytes inside the stored data of the policy's first weight, as a bad disk or a
    careless edit would: the file still loads with torch."""
    weight = next(value for name, value in saved["networks"]["policy"].items() if "weights" in name)
    data = bytearray(path.read_bytes())
    at = data.find(weight.numpy().tobytes()[:256])
    assert at > 0
    data[at + 64 : at + 128] = bytes(b ^ 0xFF for b in data[at + 64 : at + 128])
    path.write_bytes(bytes(data))


def test_flipped_bytes_in_a_weight_are_refused_and_never_named_the_last_good_checkpoint(uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    copy_run(uninterrupted, run_dir)
    newest = run_dir / "iter_0002.pt"
    flip_weight_bytes(newest, checkpoint.load(newest))
    with pytest.raises(checkpoint.CheckpointError, match="iter_0002.pt is corrupt: its contents do not match"):
        checkpoint.load(newest)
    done = run_cli([f"resume={run_dir}"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert "iter_0002.pt is corrupt" in done.stdout and "iter_0001.pt (iteration 1 done)" in done.stdout
    assert_same_state(checkpoint.load(newest), checkpoint.load(uninterrupted / "iter_0002.pt"))


@pytest.mark.quick
def test_nothing_draws_from_the_global_generator(uninterrupted, tmp_path):
    """A resume in a process whose global torch generator is anywhere equals the uninterrupted run."""
    run_dir = tmp_path / "run"
    copy_run(uninterrupted, run_dir)
    (run_dir / "iter_0002.pt").unlink()
    torch.manual_seed(987654321)
    cfg = compose_train([*RUN, f"resume={run_dir}"])
    cfg, problem, folder, state = setup.start(cfg, run_dir, [f"resume={run_dir}"])
    loop.train(cfg, problem, folder, state, say=lambda text: None)
    assert_same_state(checkpoint.load(run_dir / "iter_0002.pt"), checkpoint.load(uninterrupted / "iter_0002.pt"))


def test_resuming_from_an_older_checkpoint_keeps_the_newer_ones_unless_told(uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    copy_run(uninterrupted, run_dir)
    newest = (run_dir / "iter_0002.pt").read_bytes()
    done = run_cli([f"resume={run_dir / 'iter_0001.pt'}"], tmp_path)
    assert done.returncode != 0 and "newer checkpoints (iter_0002.pt)" in done.stdout, done.stdout
    assert (run_dir / "iter_0002.pt").read_bytes() == newest
    done = run_cli([f"resume={run_dir / 'iter_0001.pt'}", "discard_newer=true"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert_same_state(checkpoint.load(run_dir / "iter_0002.pt"), checkpoint.load(uninterrupted / "iter_0002.pt"))


def test_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    train_in_process(run_dir, [*TINY, "trainer.iterations=1", "trainer.gif=false"])
    overrides = ["trainer.iterations=2", "value.lr=1e30"]
    cfg = compose_train([*TINY, f"resume={run_dir}", *overrides])
    cfg, problem, folder, state = setup.start(cfg, run_dir, [f"resume={run_dir}", *overrides])
    with pytest.raises(TrainingDiverged, match=r"value loss became (nan|inf) at iteration 1.*iter_0000.pt"):
        loop.train(cfg, problem, folder, state, say=lambda text: None)
    assert [p.name for p in checkpoint.checkpoints(run_dir)] == ["iter_0000.pt"]
    assert checkpoint.load(run_dir / "iter_0000.pt")["iteration"] == 0


GIF_RUN = [*TINY, "trainer.iterations=3", "trainer.keep_last=2", "trainer.gif=true", "eval.max_steps=12"]


@pytest.fixture(scope="module")
def uninterrupted_gif(tmp_path_factory):
    return finished_run(tmp_path_factory, "uninterrupted_gif", GIF_RUN)


def outputs_of(run_dir):
    """What a run folder shows besides its checkpoints: metrics without timing, the learning
    curve, the GIF, the checkpoints kept, and no partial file."""
    return {
        "metrics": without_timing(metrics(run_dir)),
        "curve": (run_dir / "learning_curve.png").read_bytes(),
        "gif": (run_dir / "episode.gif").read_bytes(),
        "files": sorted(p.name for p in run_dir.iterdir() if p.name not in ("train.log", ".lock")),
    }


def killed_after_the_last_checkpoint(uninterrupted_gif, run_dir):
    """The folder a kill leaves between the last checkpoint's rename and the outputs after it:
    the first two iterations' metrics and curve, no GIF, the checkpoint beyond keep_last not yet
    removed, and the empty temporary files of the interrupted writes."""
    partial = run_dir.parent / "partial"
    done = run_cli([*GIF_RUN, "trainer.iterations=2", "trainer.gif=false", f"hydra.run.dir={partial}"], run_dir.parent)
    assert done.returncode == 0, done.stdout
    partial.rename(run_dir)
    (run_dir / "iter_0002.pt").write_bytes((uninterrupted_gif / "iter_0002.pt").read_bytes())
    (run_dir / "latest").write_text("iter_0002.pt\n")
    (run_dir / "metrics.tmp.jsonl").write_bytes(b"")
    (run_dir / "episode.tmp.gif").write_bytes(b"GIF89a")  # killed during the GIF


def test_a_kill_after_the_last_checkpoint_is_repaired_by_the_resume(uninterrupted_gif, tmp_path):
    run_dir = tmp_path / "run"
    killed_after_the_last_checkpoint(uninterrupted_gif, run_dir)
    assert len(checkpoint.checkpoints(run_dir)) == 3 and len(metrics(run_dir)) == 2
    done = run_cli([f"resume={run_dir}"], tmp_path)
    assert done.returncode == 0 and "all 3 iterations are done" in done.stdout, done.stdout
    assert outputs_of(run_dir) == outputs_of(uninterrupted_gif)
    for path in checkpoint.checkpoints(uninterrupted_gif):
        assert_same_state(checkpoint.load(run_dir / path.name), checkpoint.load(path))
    events = EventAccumulator(str(run_dir / "tensorboard")).Reload()
    assert [e.step for e in events.Scalars("train/value_loss")] == [0, 1, 2]


def test_a_kill_between_a_checkpoints_temporary_file_and_its_rename_is_repaired(uninterrupted_gif, tmp_path):
    run_dir = tmp_path / "run"
    partial = tmp_path / "partial"
    done = run_cli([*GIF_RUN, "trainer.iterations=2", f"hydra.run.dir={partial}"], tmp_path)
    assert done.returncode == 0, done.stdout
    partial.rename(run_dir)
    half = (uninterrupted_gif / "iter_0002.pt").read_bytes()
    (run_dir / "iter_0002.tmp.pt").write_bytes(half[: len(half) // 2])  # written, not yet renamed
    done = run_cli([f"resume={run_dir}", "trainer.iterations=3"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert outputs_of(run_dir) == outputs_of(uninterrupted_gif)
    assert_same_state(checkpoint.load(run_dir / "iter_0002.pt"), checkpoint.load(uninterrupted_gif / "iter_0002.pt"))


def test_a_run_written_before_a_key_existed_resumes_with_the_keys_value_and_says_so(uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    copy_run(uninterrupted, run_dir)
    (run_dir / "iter_0002.pt").unlink()
    saved = checkpoint.load(run_dir / "iter_0001.pt")
    del saved["config"]["policy"]["temperature"]  # as in a run of a version without soft_q targets
    checkpoint.save(run_dir, {key: value for key, value in saved.items() if key != "checksum"}, keep_last=3)
    done = run_cli([f"resume={run_dir}"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert "the run's config lacks ['policy.temperature']" in done.stdout
    assert_same_state(checkpoint.load(run_dir / "iter_0002.pt"), checkpoint.load(uninterrupted / "iter_0002.pt"))


def test_a_run_written_before_the_policy_comparison_resumes_and_shows_it_from_then_on(uninterrupted, tmp_path):
    """Metrics without `policies` (a run of an older version): the resume adds them to the new
    iterations only, and every reader of the metrics takes both kinds of entry."""
    run_dir = tmp_path / "run"
    copy_run(uninterrupted, run_dir)
    (run_dir / "iter_0002.pt").unlink()
    saved = checkpoint.load(run_dir / "iter_0001.pt")
    del saved["config"]["trainer"]["policy_episodes"]
    for entry in saved["metrics"]:
        del entry["policies"], entry["time"]["policies"]
    checkpoint.save(run_dir, {key: value for key, value in saved.items() if key != "checksum"}, keep_last=3)
    done = run_cli([f"resume={run_dir}", "trainer.policy_episodes=300"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert "the run's config lacks ['trainer.policy_episodes']" in done.stdout
    entries = metrics(run_dir)
    assert ["policies" in e for e in entries] == [False, False, True]
    assert entries[2]["policies"]["episodes"] == 300 and "the policies alone on 300 paired episodes" in done.stdout
    events = EventAccumulator(str(run_dir / "tensorboard")).Reload()
    assert [e.step for e in events.Scalars("policies/step")] == [2]
    table = subprocess.run(
        [sys.executable, str(SCRIPTS / "iteration_table.py"), str(run_dir)], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    rows = [line.split(" | ") for line in table[2:]]
    assert [row[1] for row in rows] == ["0", "1", "2"]
    assert rows[0][6] == rows[1][6] == "" and rows[2][6].endswith("(300)")  # the policies-alone column
    assert (run_dir / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"


def test_resuming_from_an_older_checkpoint_never_prunes_it_for_newer_unreadable_ones(uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    copy_run(uninterrupted, run_dir)
    (run_dir / "iter_0002.pt").write_bytes(b"unreadable")
    done = run_cli([f"resume={run_dir}", "trainer.keep_last=1", "trainer.iterations=2"], tmp_path)
    assert done.returncode == 0, done.stdout
    assert checkpoint.load(run_dir / "iter_0001.pt")["iteration"] == 1  # kept, though iter_0002.pt is newer
