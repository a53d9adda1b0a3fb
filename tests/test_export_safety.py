"""A crafted export runs nothing, an export is never silently downgraded, and `marl-export` deletes
nothing it did not make: every way a `.pt2` archive or `metadata.json` could make torch or the
problem registry unpickle or evaluate code is refused with one line naming the file, before any of
it runs (the checksums are recomputed, as an attacker would); an export without checksums loads
only when asked; `out` is never a run, a folder of the user's or another export's while it is
being written, and a killed export leaves the old export or the new one."""

from __future__ import annotations

import base64
import fcntl
import json
import os
import pickle
import re
import shutil
import subprocess
import sys
import threading
import zipfile

import pytest
import torch

import marl_api
from marl_api import api
from marl_api.backends.exported import ExportError, load_export, metadata_digest, sha256
from marl_api.validation import ConfigError
from marl_api.training.run_lock import run_lock
from train_helpers import TINY, train_in_process


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("safety")
    train_in_process(root / "run", [*TINY, "trainer.gif=false"])
    marl_api.export(root / "run", root / "export")
    return root


class Writes:
    """A pickle that, unpickled, creates the file `path`."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


def resum(folder):
    """The export's checksums recomputed over its files as they are now (they are unkeyed)."""
    metadata = json.loads((folder / "metadata.json").read_text())
    if "checksums" in metadata:
        names = [spec["file"] for spec in metadata["programs"].values()] + ["example.pt"]
        metadata["checksums"] = {name: sha256((folder / name).read_bytes()) for name in names}
        metadata["checksums"]["metadata.json"] = metadata_digest(metadata)
    (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")


def edit_metadata(folder, edit):
    metadata = json.loads((folder / "metadata.json").read_text())
    edit(metadata)
    (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")


def edit_archive(path, edit):
    """Rewrite the zip `path` with `edit({name under the root: bytes})` applied."""
    with zipfile.ZipFile(path) as archive:
        root = archive.namelist()[0].split("/", 1)[0]
        files = {name.split("/", 1)[1]: archive.read(name) for name in archive.namelist()}
    edit(files)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as archive:
        for name, data in files.items():
            archive.writestr(f"{root}/{name}", data)


def edit_json(files, name, edit):
    value = json.loads(files[name])
    edit(value)
    files[name] = json.dumps(value).encode()


def legacy_weights(files, payload):
    files["data/weights/model.pt"] = payload


def legacy_constants(files, payload):
    files["data/constants/model.pt"] = payload


def pickled_weight(files, payload):
    def pickled(config):
        entry = next(iter(config["config"].values()))
        entry["use_pickle"] = True
        files[f"data/weights/{entry['path_name']}"] = payload

    edit_json(files, "data/weights/model_weights_config.json", pickled)


def object_constant(kind):
    def edit(files, payload):
        def swapped(config):
            entry = next(iter(config["config"].values()))
            entry["path_name"] = f"{kind}_0"

        edit_json(files, "data/constants/model_constants_config.json", swapped)
        files[f"data/constants/{kind}_0"] = payload

    return edit


def extra_file(files, payload):
    files["extra/notes.txt"] = b"an extra file torch would read"


def guard_code(marker):
    def edit(files, payload):
        edit_json(files, "models/model.json", lambda p: p.update(guards_code=[f"open({str(marker)!r}, 'w') is None"]))

    return edit


def shape_code(marker):
    def edit(files, payload):
        text = files["models/model.json"].decode()
        code = f"open({str(marker)!r}, 'w') and Symbol"
        files["models/model.json"] = re.sub(r'"expr_str": "Symbol', lambda _: f'"expr_str": "{code}', text).encode()

    return edit


def sample_inputs(files, payload):
    files["data/sample_inputs/model.pt"] = payload


def operator_target(files, payload):
    text = files["models/model.json"].decode().replace("torch.ops.aten.relu_.default", "torch.load")
    files["models/model.json"] = text.encode()


PROBES = {
    "a legacy weights .pt": (legacy_weights, "policy.pt2 holds policy/data/weights/model.pt"),
    "a legacy constants .pt": (legacy_constants, "policy.pt2 holds policy/data/constants/model.pt"),
    "a pickled weight": (pickled_weight, "policy.pt2 holds a pickled payload"),
    "an opaque object constant": (object_constant("opaque_obj"), "policy.pt2 holds policy/data/constants/opaque_obj_0"),
    "a custom object constant": (object_constant("custom_obj"), "policy.pt2 holds policy/data/constants/custom_obj_0"),
    "an extra file": (extra_file, "policy.pt2 holds policy/extra/notes.txt"),
    "code in a guard": (guard_code, "policy.pt2 has a guard that is not size arithmetic"),
    "code in a symbolic shape": (shape_code, "policy.pt2 has a symbolic shape that is not integer arithmetic"),
    "a pickle as sample inputs": (sample_inputs, "policy.pt2 cannot be loaded"),
    "a call of another function": (operator_target, "policy.pt2 calls 'torch.load', which is not an aten operator"),
}


def refused(folder, message, marker, **kwargs):
    """`load_export` refuses `folder` in one line holding `message`, and nothing wrote `marker`,
    not even by running the policies had they loaded."""
    with pytest.raises(ExportError) as refusal:
        exported = load_export(folder, **kwargs)
        x = exported.problem.initial_states(3, torch.Generator().manual_seed(0))
        exported.base_policy(x), exported.signaling_policy(x)
    assert message in str(refusal.value) and str(folder) in str(refusal.value), str(refusal.value)
    assert "\n" not in str(refusal.value)
    assert not marker.exists()


@pytest.mark.parametrize("probe", list(PROBES))
def test_a_crafted_program_is_refused_naming_its_file_and_runs_nothing(exported, probe, tmp_path):
    edit, message = PROBES[probe]
    marker = tmp_path / "marker"
    folder = tmp_path / "export"
    shutil.copytree(exported / "export", folder)
    edit = edit(marker) if edit in (guard_code, shape_code) else edit
    edit_archive(folder / "policy.pt2", lambda files: edit(files, pickle.dumps(Writes(marker))))
    resum(folder)
    refused(folder, message, marker)


def test_the_problem_record_of_a_crafted_metadata_runs_nothing(exported, tmp_path):
    marker = tmp_path / "marker"
    folder = tmp_path / "export"
    shutil.copytree(exported / "export", folder)
    payload = base64.b64encode(pickle.dumps(Writes(marker))).decode()
    chain = {
        "_target_": "torch.load",
        "weights_only": False,
        "f": {"_target_": "io.BytesIO", "initial_bytes": {"_target_": "base64.b64decode", "s": payload}},
    }
    edit_metadata(folder, lambda metadata: metadata.update(problem=chain))
    resum(folder)
    refused(folder, "metadata.json's problem", marker)


def test_programs_load_with_torch_load_held_to_tensors_and_the_environment_restored(exported, monkeypatch):
    monkeypatch.setenv("TORCH_FORCE_WEIGHTS_ONLY_LOAD", "0")
    seen, load = [], torch.export.load
    monkeypatch.setattr(
        torch.export, "load", lambda f: seen.append(os.environ["TORCH_FORCE_WEIGHTS_ONLY_LOAD"]) or load(f)
    )
    load_export(exported / "export")
    assert seen and set(seen) == {"1"} and os.environ["TORCH_FORCE_WEIGHTS_ONLY_LOAD"] == "0"


def drop_checksums(metadata):
    del metadata["checksums"]


def relabel(metadata):
    metadata["format"] = "marl_api.export/2"


def unknown_format(metadata):
    metadata["format"] = "marl_api.export/9"


@pytest.mark.parametrize(
    "edit, message",
    [
        (drop_checksums, "(format marl_api.export/3) has no checksums"),
        (relabel, "says format marl_api.export/2, which has no checksums, yet it carries some"),
        (unknown_format, "is of format 'marl_api.export/9', which this marl_api cannot read"),
    ],
)
def test_an_export_without_its_formats_checksums_is_refused_even_when_asked(exported, edit, message, tmp_path):
    folder = tmp_path / "export"
    shutil.copytree(exported / "export", folder)
    edit_metadata(folder, edit)
    resum(folder)
    for allow_unchecked in (False, True):
        refused(folder, message, tmp_path / "marker", allow_unchecked=allow_unchecked)


def test_an_export_from_before_checksums_loads_only_when_asked(exported, tmp_path, monkeypatch):
    folder = tmp_path / "export"
    shutil.copytree(exported / "export", folder)
    edit_metadata(folder, lambda metadata: (relabel(metadata), drop_checksums(metadata)))
    refused(folder, "is of format marl_api.export/2, from before checksums", tmp_path / "marker")
    monkeypatch.delenv("MARL_API_ALLOW_UNCHECKED", raising=False)
    with pytest.raises(ExportError, match=r"set MARL_API_ALLOW_UNCHECKED=1 \(from Python: allow_unchecked=True\)"):
        load_export(folder)
    assert load_export(folder, allow_unchecked=True).metadata["format"] == "marl_api.export/2"
    monkeypatch.setenv("MARL_API_ALLOW_UNCHECKED", "1")
    assert load_export(folder).metadata["format"] == "marl_api.export/2"


def visible(folder):
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))


def test_export_keeps_the_users_folders_beside_out(exported, tmp_path):
    out = tmp_path / "export"
    for name in ("export.exporting", "export.replaced"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "mine.txt").write_text("the user's own\n")
    marl_api.export(exported / "run", out)
    marl_api.export(exported / "run", out, replace=True)
    for name in ("export.exporting", "export.replaced"):
        assert (tmp_path / name / "mine.txt").read_text() == "the user's own\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export", "export.exporting", "export.replaced"]


def files_of(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_export_never_replaces_a_run_nor_writes_into_one(exported, tmp_path):
    runs = tmp_path / "checkpoints"
    shutil.copytree(exported / "run", runs / "run")
    before = files_of(tmp_path)
    for out, replace, message in (
        (runs / "run", True, "is a run folder (it holds checkpoints): replace=true replaces only an export"),
        (runs, True, f"holds {runs / 'run'}, a run folder"),
        (runs / "run" / "export", False, f"lies inside {runs / 'run'}, a run folder"),
    ):
        with pytest.raises(ConfigError, match=re.escape(message)):
            marl_api.export(runs / "run", out, replace=replace)
    assert files_of(tmp_path) == before


def test_export_refuses_a_folder_a_running_process_holds(exported, tmp_path):
    with run_lock(tmp_path / "busy", "marl-eval"):
        with pytest.raises(
            ConfigError, match=rf"lies inside .*busy, in use by the running marl-eval \(process {os.getpid()}\)"
        ):
            marl_api.export(exported / "run", tmp_path / "busy" / "export")
    assert sorted(p.name for p in (tmp_path / "busy").iterdir()) == [".lock"]


def test_export_replaces_only_an_export(exported, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "policy.pt2").write_text("the user's own file\n")
    with pytest.raises(ConfigError, match=f"out={out} is not a marl-export folder"):
        marl_api.export(exported / "run", out, replace=True)
    assert (out / "policy.pt2").read_text() == "the user's own file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def hold_temporary(folder, pid):
    """A temporary folder of a marl-export process `pid` into `export`, held like a live one's."""
    folder.mkdir()
    descriptor = os.open(folder / api.MARKER, os.O_RDWR | os.O_CREAT)
    fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.write(descriptor, f"{pid} marl-export writes export here\n".encode())
    return descriptor


def test_export_removes_only_killed_exports_marked_leftovers(exported, tmp_path):
    os.close(hold_temporary(tmp_path / ".export.marl-export-1-dead", 1))  # its process ended
    (tmp_path / ".export.marl-export-2-unmarked").mkdir()  # not marked: not ours
    marl_api.export(exported / "run", tmp_path / "export")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".export.marl-export-2-unmarked", "export"]


def test_a_second_export_into_one_out_is_refused_naming_the_first(exported, tmp_path, monkeypatch):
    out, writing, done = tmp_path / "export", threading.Event(), threading.Event()
    export_run = api.export_run

    def slow(*args, **kwargs):
        writing.set()
        done.wait(60)
        return export_run(*args, **kwargs)

    monkeypatch.setattr(api, "export_run", slow)
    first = threading.Thread(target=marl_api.export, args=(exported / "run", out))
    first.start()
    try:
        assert writing.wait(60)
        with pytest.raises(ConfigError, match=rf"is being written by another marl-export \(process {os.getpid()}\)"):
            marl_api.export(exported / "run", out)
    finally:
        done.set()
        first.join()
    assert (out / "metadata.json").is_file() and sorted(p.name for p in tmp_path.iterdir()) == ["export"]


KILLED = """
import os, signal, sys
import marl_api.api as api
run, out, when = sys.argv[1:]
swap = api.swap
def killed(fresh, target):
    if when == "after":
        swap(fresh, target)
    os.kill(os.getpid(), signal.SIGKILL)
api.swap = killed
api.export(run, out, replace=True)
"""


@pytest.mark.parametrize("when, iteration", [("before", 0), ("after", 1)])
def test_a_killed_export_leaves_the_old_export_or_the_new_one(exported, when, iteration, tmp_path):
    out = tmp_path / "export"
    marl_api.export(exported / "run" / "iter_0000.pt", out)  # the old export: iteration 0
    done = subprocess.run([sys.executable, "-c", KILLED, str(exported / "run"), str(out), when], capture_output=True)
    assert done.returncode == -9, done.stderr.decode()
    assert visible(tmp_path) == ["export"]
    assert json.loads((out / "metadata.json").read_text())["iteration"] == iteration
    load_export(out)
    (leftover,) = (p for p in tmp_path.iterdir() if p.name.startswith("."))
    assert (leftover / api.MARKER).is_file()
    marl_api.export(exported / "run", out, replace=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]
