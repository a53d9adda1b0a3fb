"""What a refused command leaves: nothing. Hydra makes a command's run folder (and its parents)
before the command checks its config; when the command is refused before any work, the folder
goes again, so that a typo never litters `checkpoints/` or `outputs/` nor touches a run."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

# What Hydra itself writes into a run folder: its record of the launch, and the job's log.
HYDRA_FILES = (".hydra",)


def discard(folder: Path, own: tuple[str, ...] = ()) -> None:
    """Remove `folder` if it holds nothing but Hydra's files, logs (`*.log`) and the names in
    `own`; then each parent Hydra made for it that is left empty, up to the working folder."""
    folder = Path(folder).resolve()
    if not folder.is_dir() or any(p.name not in (*HYDRA_FILES, *own) and p.suffix != ".log" for p in folder.iterdir()):
        return
    shutil.rmtree(folder, ignore_errors=True)
    here = Path.cwd().resolve()
    for parent in folder.parents:
        if parent == here or here not in parent.parents:
            break
        try:
            parent.rmdir()  # only when empty
        except OSError:
            break


def creatable(folder, key: str, value) -> str:
    """`folder`, once it exists or can be made: its nearest existing ancestor must be a folder this
    process can write in; else a `ValueError` naming `key=value` and that ancestor (raised while
    Hydra resolves its run folder, before it tries to make it)."""
    path = Path(folder)
    ancestor = next(p for p in (path, *path.parents) if p.exists() or p == Path(p.anchor or "."))
    if path.exists() and not path.is_dir():
        raise ValueError(f"{key}={value}: {path} is a file, not a folder")
    if not ancestor.is_dir():
        raise ValueError(f"{key}={value}: cannot make the folder {path}: {ancestor} is a file")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"{key}={value}: cannot make the folder {path}: this process may not write in {ancestor}")
    return str(folder)
