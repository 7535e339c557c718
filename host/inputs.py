"""The user's files: read with one-line errors, and output places checked before anything is written.

Every refusal raises :class:`InputError` naming the option and the path; the command line prints it
as one line and exits with status 2. An output directory is created only once the run is known to
start, and removed again when the run ends before it wrote its first row.
"""
from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from hemsmc.codegen.config import read_text_file


class InputError(ValueError):
    """A bad file or path given on the command line."""


def read_text(path: Path, what: str) -> str:
    """The UTF-8 text of a file, or InputError saying why not (missing, a directory, not UTF-8...)."""
    return read_text_file(path, what, InputError)


def check_out_dir(path: Path, what: str = "--out") -> None:
    """An output directory: absent (it will be created) or a directory; no part of it a file."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() and not p.is_dir():
            raise InputError(f"{what} {path}: {p} exists and is not a directory")
        if p.is_dir():
            if not os.access(p, os.W_OK | os.X_OK):
                raise InputError(f"{what} {path}: {p} is not writable")
            return


def check_out_file(path: Path, what: str = "--out") -> None:
    """An output file: not a directory, in a directory that exists or can be created."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{what} {path}: is a directory; give a file name")
    check_out_dir(path.parent, what)


def write_text_atomic(path: Path, text: str) -> None:
    """Write a whole file or nothing: a temporary file beside it, renamed over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def output_dir(path: Path, what: str = "--out"):
    """Create `path` for a run; yields a callable the run sets to True once it wrote something.
    When the block fails before that, every directory this created is removed again."""
    path = Path(path)
    check_out_dir(path, what)
    new = [p for p in (path, *path.parents) if not p.exists()]
    path.mkdir(parents=True, exist_ok=True)
    state = {"wrote": False}

    def wrote(value: bool = True) -> None:
        state["wrote"] = value

    try:
        yield wrote
    except BaseException:
        if not state["wrote"] and new:
            shutil.rmtree(new[-1], ignore_errors=True)   # the outermost directory this created
        raise
