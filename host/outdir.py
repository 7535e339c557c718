"""Output directories: one run's outputs per directory, and who wrote which file.

Every command that writes an --out directory claims it first (:func:`claim`). The directory keeps a
small manifest, ``.hemsmc-outputs.json``: the command, what identifies the run (the config hash and
the options that change the outputs) and the files (or run subdirectories) that command wrote.

* An absent or empty directory, or one holding only files no hemsmc command writes: the run goes on.
* A directory holding the same run (same command and identity): its files are removed first (so no
  figure of the last run stays beside a run without figures), then the run writes. A command that
  resumes (``sweep``) keeps them: its own state file decides.
* A directory holding another run's, or another command's, outputs (by its manifest, or by the file
  names hemsmc writes when there is none): refused, one line and exit status 2, unless ``--force``,
  which first removes exactly the files the manifest lists (without one: the files of those names),
  and nothing else.
* Measured data (``identify``'s loops.csv and the excitation's record excite/, which may come from a real
  stage): never replaced without ``--force``, not even by the same run; refused in one line naming them.

What the command wrote is what changed in the directory while it ran; the manifest records it when the
command ends, also when it ends early (a partial log), and :meth:`Claim.wrote_line` names it.
"""
from __future__ import annotations

import contextlib
import datetime
import fnmatch
import json
import os
import shutil
from pathlib import Path

from .inputs import InputError, check_out_dir

MANIFEST = ".hemsmc-outputs.json"
# what hemsmc commands write, for a directory without a manifest
KNOWN_OUTPUTS = ("log.csv", "metrics.json", "telemetry.csv", "calibration.json", "fig[0-9]_*.png",
                 "fitted.toml", "fit_report.json", "fit_*.png", "summary.md", "summary.html", "summary.json",
                 "results.md", "results.csv", "results.previous.csv", "sweep.json", "sweep_*.png",
                 "overview_*.png")


class OutputDirRefused(InputError):
    """--out holds another run's outputs: one line, exit status 2."""


def _read_manifest(out: Path) -> dict | None:
    try:
        m = json.loads((out / MANIFEST).read_text())
        return m if isinstance(m, dict) and isinstance(m.get("files"), list) else None
    except (OSError, ValueError):
        return None


def _legacy_outputs(out: Path) -> list[str]:
    """Entries of a directory without a manifest that hemsmc writes (a run subdirectory: one with a
    metrics.json or log.csv)."""
    found = []
    for p in sorted(out.iterdir()):
        if p.is_dir():
            if (p / "metrics.json").exists() or (p / "log.csv").exists():
                found.append(p.name)
        elif any(fnmatch.fnmatch(p.name, pat) for pat in KNOWN_OUTPUTS):
            found.append(p.name)
    return found


def _snapshot(out: Path) -> dict[str, tuple]:
    """Every file under out (relative path -> (inode, size, mtime)), the manifest aside."""
    if not out.is_dir():
        return {}
    snap = {}
    for root, _, files in os.walk(out):
        for f in files:
            p = Path(root) / f
            rel = p.relative_to(out).as_posix()
            if rel == MANIFEST:
                continue
            try:
                st = p.stat()
            except OSError:
                continue
            snap[rel] = (st.st_ino, st.st_size, st.st_mtime_ns)
    return snap


def _remove(out: Path, names) -> None:
    for name in names:
        p = out / name
        if p.resolve().parent != out.resolve():     # only entries of out itself, never beyond it
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
    (out / MANIFEST).unlink(missing_ok=True)


def _describe(m: dict) -> str:
    ident = m.get("identity", {})
    config = ident.get("config_hash")
    about = [f"config {config[:12]}"] if isinstance(config, str) else []
    about += [m["date"]] if m.get("date") else []
    return f"a run of `{m.get('command', '?')}`" + (f" ({', '.join(about)})" if about else "")


class Claim:
    """An --out directory a command writes; see the module docstring."""

    def __init__(self, out: Path, command: str, identity: dict):
        self.out, self.command = Path(out), command
        self.identity = json.loads(json.dumps(identity))       # as the manifest reads back
        self.before = _snapshot(self.out)
        self.kept: list[str] = []

    def written(self) -> list[str]:
        """Entries of out (files, run subdirectories) written since the claim, sorted."""
        now = _snapshot(self.out)
        top = {rel.split("/", 1)[0] for rel, sig in now.items() if self.before.get(rel) != sig}
        return sorted(top)

    def wrote_line(self) -> str:
        """'wrote DIR: a, b, c' naming what this command wrote (no figure it did not draw)."""
        names = self.written()
        figures = [n for n in names if n.endswith(".png")]
        others = [n for n in names if not n.endswith(".png")]
        parts = list(others)
        if len(figures) > 2:
            parts.append(f"{len(figures)} figures ({figures[0]} … {figures[-1]})")
        else:
            parts += figures
        return f"wrote {self.out}: " + (", ".join(parts) if parts else "nothing")

    def close(self) -> None:
        """Record what was written (with what an earlier part of the same run wrote) in the manifest."""
        if not self.out.is_dir():
            return
        names = sorted(set(self.kept) | set(self.written()))
        names = [n for n in names if (self.out / n).exists()]
        if not names:
            return
        _write_manifest(self.out, dict(command=self.command, identity=self.identity, files=names,
                                       date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")))


def check(out: Path, command: str, identity: dict, force: bool, resume: bool = False,
          own: tuple = (), what: str = "--out", measured: tuple = ()) -> Claim:
    """Refuse (OutputDirRefused) or make room for this run in out; returns its Claim. Nothing is
    removed unless the run is the same one or `force`. `resume`: the same run's files stay (and, in a
    directory without a manifest, files of the names `own` are taken for this command's). `measured`:
    names of measured data the run writes, which no run replaces without `force`."""
    out = Path(out)
    identity = json.loads(json.dumps(identity))
    check_out_dir(out, what)
    if not out.is_dir():
        return Claim(out, command, identity)
    held = [n + ("/" if (out / n).is_dir() else "") for n in measured if (out / n).exists()]
    if held and not force:
        raise OutputDirRefused(f"{what} {out}: holds measured data ({_names(held)}) that this run would replace; "
                               f"use another {what}, or --force to replace it")
    manifest = _read_manifest(out)
    if manifest is not None:
        same = manifest.get("command") == command and manifest.get("identity") == identity
        theirs = [n for n in manifest["files"] if isinstance(n, str) and (out / n).exists()]
        if not theirs:
            (out / MANIFEST).unlink(missing_ok=True)
            return Claim(out, command, identity)
        if same and resume:
            claim = Claim(out, command, identity)
            claim.kept = theirs
            return claim
        if not same and not force:
            raise OutputDirRefused(
                f"{what} {out}: holds the outputs of {_describe(manifest)}; use "
                f"another {what}, or --force to remove its {len(theirs)} file(s) first ({_names(theirs)})")
        _remove(out, theirs)
        return Claim(out, command, identity)
    legacy = _legacy_outputs(out)
    if resume and legacy and all(any(fnmatch.fnmatch(n, pat) for pat in own) for n in legacy):
        return Claim(out, command, identity)          # its own outputs, from before manifests
    if legacy and not force:
        raise OutputDirRefused(f"{what} {out}: holds outputs of another hemsmc run ({_names(legacy)}); use "
                               f"another {what}, or --force to remove them first")
    if legacy and not resume:
        _remove(out, legacy)
    return Claim(out, command, identity)


def add_files(out: Path, names: list[str]) -> None:
    """Files drawn later into a run's directory (``hemsmc plot``): the run's, in its manifest if it has one."""
    out = Path(out)
    manifest = _read_manifest(out)
    if manifest is None:
        return
    manifest["files"] = sorted(set(manifest["files"]) | set(names))
    _write_manifest(out, manifest)


def _write_manifest(out: Path, manifest: dict) -> None:
    tmp = out / f"{MANIFEST}.tmp{os.getpid()}"
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, out / MANIFEST)


def _names(names: list[str], most: int = 4) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


@contextlib.contextmanager
def claim(out: Path, command: str, identity: dict, force: bool = False, resume: bool = False,
          own: tuple = (), measured: tuple = ()):
    """check(), then the command's block; the manifest is written when the block ends (also early)."""
    c = check(out, command, identity, force, resume, own, measured=measured)
    try:
        yield c
    finally:
        c.close()
