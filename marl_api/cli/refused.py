"""What a refused command leaves: nothing. Hydra makes a command's run folder (and its parents)
before the command checks its config; when the command is refused before any work, the folders it
made go again (only those), so that a typo never litters `checkpoints/` or `outputs/` nor touches
a run or a folder of the user's."""

from __future__ import annotations

import atexit
import itertools
import os
import shutil
from pathlib import Path

from omegaconf import OmegaConf

# What Hydra itself writes into a run folder: its record of the launch, and the job's log.
HYDRA_FILES = (".hydra",)
# The folders this process's run folder needed that did not exist when Hydra resolved its path.
MADE: set[Path] = set()
# `fresh_folder`'s answers: the folder this process claimed for each path asked for.
CLAIMED: dict[str, str] = {}


def new_folder(path: str) -> str:
    """`${marl_new_folder:<path>}`, the resolver of `marl-train`'s and `marl-export`'s
    `hydra.run.dir` (and `fresh_folder`'s helper): `path`, noting it and each of its parents that
    do not exist yet (Hydra resolves the path, then makes it), so that `discard` removes only what
    this command made."""
    for folder in (Path(path).resolve(), *Path(path).resolve().parents):
        if folder.exists():
            break
        MADE.add(folder)
    return path


def fresh_folder(path: str) -> str:
    """`${marl_fresh_folder:<path>}`, the resolver of a timestamped `hydra.run.dir` (`marl-eval`,
    `marl-bench`): `path`, or `path_1`, `path_2`, .. when another command holds it (two launched
    in the same second would otherwise write one `eval.json`). The folder is made here, by
    `os.mkdir`, which only one process can win; it and the parents it needed are noted like
    `new_folder`'s, and a second resolution in this process gives the same folder. A command that
    ends with the folder still empty (`--cfg hydra --resolve` resolves it and runs no job) leaves
    nothing (`discard_empty`, at exit)."""
    asked = str(Path(path).resolve())
    if asked not in CLAIMED:
        parent = Path(path).parent
        new_folder(str(parent))
        parent.mkdir(parents=True, exist_ok=True)
        for n in itertools.count():
            candidate = path if n == 0 else f"{path}_{n}"
            try:
                os.mkdir(candidate)
            except FileExistsError:
                continue
            MADE.add(Path(candidate).resolve())
            CLAIMED[asked] = candidate
            atexit.register(discard_empty, Path(candidate))
            break
    return CLAIMED[asked]


OmegaConf.register_new_resolver("marl_new_folder", new_folder, replace=True)
OmegaConf.register_new_resolver("marl_fresh_folder", fresh_folder, replace=True)


def discard(folder: Path) -> None:
    """Remove `folder` if this command made it (`new_folder`, `fresh_folder`) and it holds nothing
    but Hydra's files and logs (`*.log`); then each parent this command made, while it is empty."""
    folder = Path(folder).resolve()
    if folder not in MADE or not folder.is_dir():
        return
    if any(p.name not in HYDRA_FILES and p.suffix != ".log" for p in folder.iterdir()):
        return
    shutil.rmtree(folder, ignore_errors=True)
    for parent in folder.parents:
        if parent not in MADE:
            break
        try:
            parent.rmdir()  # only when empty
        except OSError:
            break


def discard_empty(folder: Path) -> None:
    """`discard(folder)` when `folder` holds nothing at all, not even Hydra's files or a log."""
    if Path(folder).is_dir() and not any(Path(folder).iterdir()):
        discard(folder)


def creatable(folder, key: str, value) -> str:
    """`folder`, once it exists or can be made: its nearest existing ancestor must be a folder this
    process can write in; else a `ValueError` naming `key=value` and that ancestor (the console
    scripts check it before Hydra tries to make the folder)."""
    path = Path(folder)
    ancestor = next(p for p in (path, *path.parents) if p.exists() or p == Path(p.anchor or "."))
    if path.exists() and not path.is_dir():
        raise ValueError(f"{key}={value}: {path} is a file, not a folder")
    if not ancestor.is_dir():
        raise ValueError(f"{key}={value}: cannot make the folder {path}: {ancestor} is a file")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"{key}={value}: cannot make the folder {path}: this process may not write in {ancestor}")
    return str(folder)
