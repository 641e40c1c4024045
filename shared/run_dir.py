"""Run directories that a failed command leaves exactly as they were.

Every command that writes a directory of results (`rag3dsg sim`, `map`, `build`, `demo`,
`convert`) goes through here:

- `check_run_dir` first, before anything is created: an absent or empty directory is fine; a
  non-empty one needs `--overwrite`, and even then only a directory that one of the command's
  own marker files shows it wrote is replaced (never an arbitrary folder), never one the
  command reads from, and never one that holds a capture (recorded data) unless the command
  says it may (a converted capture, the demo's synthetic one).
- `staged_run_dir`: the results are written into a fresh hidden sibling (`.NAME.partial-XXXX`,
  on the same filesystem) and moved into place only once complete; a failure (any exception,
  Ctrl-C included) removes the partial directory and the earlier directory stays byte-identical.
- `replaced_run_dir`, for outputs that record their own paths (the demo's configs name its
  capture): the earlier directory is moved aside to `.NAME.previous-XXXX`, the command writes
  the real path, and a failure removes what it wrote and moves the earlier directory back.
  (A process killed outright leaves the earlier run at that sibling name, not deleted.)
"""

from __future__ import annotations

import os
import secrets
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

from shared.errors import ConfigError

__all__ = ["check_run_dir", "holds_capture", "replaced_run_dir", "staged_run_dir"]


def _absolute(out: Path | str) -> Path:
    """`out` as an absolute path; a symlink is followed, so the results land where it points."""
    path = Path(os.path.abspath(out))
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def holds_capture(directory: Path) -> bool:
    """True when `directory` or a folder directly inside it holds a capture (.mcap files or rosbag2 metadata)."""
    return any(any(directory.glob(pattern)) for pattern in ("*.mcap", "metadata.yaml", "*/*.mcap", "*/metadata.yaml"))


def _is_inside(path: Path, directory: Path) -> bool:
    path, directory = Path(os.path.realpath(path)), Path(os.path.realpath(directory))
    return path == directory or directory in path.parents


def check_run_dir(out: Path | str, overwrite: bool, made_by: Sequence[str], reads: Sequence[Path | str] = (),
                  may_replace_capture: bool = False) -> Path:
    """May a command write its run directory `out`? Returns it as an absolute path, or raises one line.

    `made_by`: file names of which at least one is in a directory this command wrote (its saved
    config, say); `reads`: the command's inputs, which must not lie inside a directory it replaces;
    `may_replace_capture`: the directory may hold a capture (one the command itself can remake)."""
    path = _absolute(out)
    if path.parent == path:
        raise ConfigError(f"--out {out} is a filesystem root; choose a directory for the run")
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"--out {out} exists and is not a directory; choose another --out")
    if not path.exists() or not any(path.iterdir()):
        return path
    if not overwrite:
        raise FileExistsError(f"{out} already exists and is not empty; choose another --out or pass --overwrite")
    if not any((path / name).exists() for name in made_by):
        raise FileExistsError(f"refusing to overwrite {out}: it does not look like a run of this command "
                              f"(it has none of {', '.join(made_by)}); choose another --out")
    for source in reads:
        if _is_inside(Path(source), path):
            raise ConfigError(f"--out {out} holds this command's input {source}; replacing it would delete the "
                              "input: choose another --out")
    if not may_replace_capture and holds_capture(path):
        raise FileExistsError(f"refusing to overwrite {out}: it holds a capture (recorded data is never deleted "
                              "by --overwrite); move the capture out or choose another --out")
    return path


def _sibling(path: Path, role: str) -> Path:
    """A fresh, empty hidden directory beside `path`, named for its role (mode as the umask gives,
    as a plain mkdir would: tempfile.mkdtemp's 0700 would change the run directory's permissions)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        sibling = path.parent / f".{path.name}.{role}-{os.getpid()}-{secrets.token_hex(4)}"
        try:
            sibling.mkdir()
            return sibling
        except FileExistsError:
            continue


@contextmanager
def staged_run_dir(out: Path | str, overwrite: bool, made_by: Sequence[str], reads: Sequence[Path | str] = (),
                   may_replace_capture: bool = False) -> Iterator[Path]:
    """`with staged_run_dir(OUT, ...) as work:` write into `work`; on success it becomes OUT
    (replacing the earlier OUT), on failure it is removed and OUT is as it was (module docstring)."""
    path = check_run_dir(out, overwrite, made_by, reads, may_replace_capture)
    work = _sibling(path, "partial")
    try:
        yield work
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    _move_into_place(work, path)


def _move_into_place(work: Path, path: Path) -> None:
    """Rename the complete `work` to `path`; an earlier `path` is set aside first and removed last."""
    previous = None
    if path.exists():
        previous = _sibling(path, "previous")
        os.replace(path, previous)  # onto the empty directory mkdtemp made
    try:
        os.replace(work, path)
    except BaseException:
        if previous is not None:
            os.replace(previous, path)
        shutil.rmtree(work, ignore_errors=True)
        raise
    if previous is not None:
        shutil.rmtree(previous, ignore_errors=True)


@contextmanager
def replaced_run_dir(out: Path | str, overwrite: bool, made_by: Sequence[str], reads: Sequence[Path | str] = (),
                     may_replace_capture: bool = False) -> Iterator[Path]:
    """`with replaced_run_dir(OUT, ...) as out:` write into OUT itself, whose earlier content waits
    beside it; on success that is removed, on failure what was written is removed and it comes back."""
    path = check_run_dir(out, overwrite, made_by, reads, may_replace_capture)
    previous = None
    if path.exists():
        previous = _sibling(path, "previous")
        os.replace(path, previous)
    try:
        path.mkdir(parents=True)
        yield path
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        if previous is not None:
            os.replace(previous, path)
        raise
    if previous is not None:
        shutil.rmtree(previous, ignore_errors=True)
