"""Output safety: nothing a user owns is lost or overwritten, and no result file is ever half-written.

Rules (the README's "Output safety" section says the same to users):

- A result folder is marked by a small manifest, ``.emse3.json``: the command that wrote it and
  every file (and sub-folder) it wrote, updated *before* each file is created, so even an
  interrupted run's files are known.
- :func:`prepare_output_dir` accepts a new or empty folder. A folder holding a result of the same
  command needs ``--overwrite``, which deletes the files that manifest lists (never anything else)
  before the new run writes a single file; so an interrupted run never leaves an older complete
  ``report.json`` beside new partial files. Any other non-empty folder is refused; with
  ``--overwrite`` emse3 writes beside the files already there, and refuses a file name that is
  already taken by a file emse3 did not write.
- No output may equal, contain or lie inside an input, and no input may lie inside the output
  (compared on resolved paths): :func:`check_no_overlap`.
- Final files are written atomically: to a temporary name in the same folder, flushed, fsynced and
  moved over the target with ``os.replace`` (:func:`atomic_open` and the helpers beside it).
  A reader sees the old file or the new one, never a part.

Only stdlib and numpy here (no click, no printing): errors are :class:`~emse3_cli.errors.UserError`.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterable, Iterator

import numpy as np

from .. import __version__
from ..errors import UserError, shown

__all__ = ["MANIFEST_NAME", "OutputDir", "prepare_output_dir", "check_no_overlap",
           "named_errors", "atomic_open", "atomic_write_text", "atomic_write_bytes", "atomic_save_npz",
           "atomic_savefig", "shown", "read_manifest", "reopen_output_dir"]

#: The manifest file that marks a folder as an emse3 result.
MANIFEST_NAME = ".emse3.json"
_TMP_TAG = ".emse3-tmp-"


def _resolved(p: str | os.PathLike) -> Path:
    return Path(p).expanduser().resolve()


def check_no_overlap(outputs: Iterable[str | os.PathLike],
                     inputs: Iterable[str | os.PathLike | None]) -> None:
    """Refuse an output that equals, contains or lies inside an input, or an input inside an output.

    Parameters
    ----------
    outputs : paths written (folders or files)
    inputs : paths read (None entries are skipped)

    Raises
    ------
    UserError   naming both paths, on the first overlap found (resolved paths compared).
    """
    ins = [(i, _resolved(i)) for i in inputs if i is not None]
    for o in outputs:
        ro = _resolved(o)
        for i, ri in ins:
            if ro == ri:
                why = "is the input"
            elif ro.is_relative_to(ri):
                why = "lies inside the input"
            elif ri.is_relative_to(ro):
                why = "contains the input"
            else:
                continue
            raise UserError(f"{shown(o)}: the output {why} {shown(i)} (write the results to a "
                            "separate folder, outside the inputs)")


@contextmanager
def named_errors(path: str | os.PathLike) -> Iterator[None]:
    """Re-raise an OSError that names no file (a ``write``, ``flush`` or ``close`` of a file
    already open: a full disk shows there) as the same error naming ``path``, so the one-line
    message says which file, in which folder, could not be written."""
    try:
        yield
    except OSError as e:
        if e.filename is not None:
            raise
        raise OSError(e.errno, e.strerror, os.fspath(path)) from None


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", encoding: str = "utf-8",
                newline: str | None = "\n") -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success flush, fsync and move it over
    ``path`` (``os.replace``); on an exception delete it and leave ``path`` as it was.

    ``mode`` is ``"w"`` (text, ``encoding``, ``newline``) or ``"wb"``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}{_TMP_TAG}", dir=target.parent)
    except OSError as e:         # name the file the user asked for, not the temporary one
        raise OSError(e.errno, e.strerror, os.fspath(target)) from None
    try:
        if mode == "wb":
            fh = os.fdopen(fd, "wb")
        else:
            fh = os.fdopen(fd, "w", encoding=encoding, newline=newline)
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError) and (e.filename is None or e.filename == tmp):
            raise OSError(e.errno, e.strerror, os.fspath(target)) from None
        raise
    _fsync_dir(target.parent)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, os.replace)."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (``\\n`` line ends)."""
    with atomic_open(path, "w", encoding=encoding) as fh:
        fh.write(text)


def atomic_save_npz(path: str | os.PathLike, **arrays) -> None:
    """``numpy.savez`` to ``path`` atomically (the name is kept as given, no ``.npz`` appended)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def atomic_savefig(fig, path: str | os.PathLike, **kwargs) -> None:
    """``fig.savefig`` to ``path`` atomically; the format follows the file suffix (png default)."""
    fmt = kwargs.pop("format", None) or (Path(path).suffix.lstrip(".").lower() or "png")
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format=fmt, **kwargs)


# --------------------------------------------------------------------------------------------
# Result folders
# --------------------------------------------------------------------------------------------

def read_manifest(folder: Path) -> dict | None:
    """The manifest of ``folder`` as a dict, or None when there is none or it is not ours."""
    p = folder / MANIFEST_NAME
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not (isinstance(doc, dict) and doc.get("program") == "emse3"
            and isinstance(doc.get("command"), str) and isinstance(doc.get("files", []), list)):
        return None
    return doc


def _safe_name(name: str) -> bool:
    """A manifest entry names a direct child of the folder (no separators, no '..')."""
    return bool(name) and name not in (".", "..") and "/" not in name and "\\" not in name \
        and name != MANIFEST_NAME


class OutputDir:
    """A result folder being written; every file goes through :meth:`file` (which records it).

    Attributes
    ----------
    path : Path   the folder
    command : str   the emse3 command writing it ("run", "synth", "compare", ...)
    """

    def __init__(self, path: Path, command: str, foreign: set[str] | None = None,
                 files: Iterable[str] = (), dirs: Iterable[str] = ()) -> None:
        self.path = path
        self.command = command
        self._files: list[str] = list(files)
        self._dirs: list[str] = list(dirs)
        self._foreign = set(foreign or ())   # names present that emse3 did not write
        self._write_manifest()

    def _write_manifest(self) -> None:
        doc = {"program": "emse3", "emse3_version": __version__, "command": self.command,
               "files": self._files, "dirs": self._dirs}
        atomic_write_text(self.path / MANIFEST_NAME, json.dumps(doc, indent=2) + "\n")

    def _claim(self, name: str) -> None:
        if not _safe_name(name):
            raise ValueError(f"OutputDir: {name!r} is not a plain file name")
        if name in self._foreign:
            raise UserError(f"{shown(self.path / name)}: exists and was not written by emse3 "
                            f"{self.command}; emse3 never replaces it (move it away, or pass an "
                            "empty or new folder)")

    def file(self, name: str) -> Path:
        """Record ``name`` in the manifest (before it is written) and return its path."""
        self.claim(name)
        return self.path / name

    def claim(self, *names: str) -> None:
        """Record several names in the manifest with one write, before any of them is written
        (each manifest write is an fsynced atomic write: a run's eleven names cost ~0.1 s one
        by one)."""
        for name in names:
            self._claim(name)
        new = [n for n in dict.fromkeys(names) if n not in self._files]
        if new:
            self._files.extend(new)
            self._write_manifest()

    def subdir(self, name: str) -> Path:
        """Record a sub-folder (itself a result folder with its own manifest) and return its path."""
        self._claim(name)
        if name not in self._dirs:
            self._dirs.append(name)
            self._write_manifest()
        return self.path / name

    @property
    def files(self) -> tuple[str, ...]:
        return tuple(self._files)


def _clear_result(folder: Path, manifest: dict) -> None:
    """Delete what an earlier result's manifest lists: its files, temporary files of an
    interrupted atomic write, and its sub-folders' results (recursively; a sub-folder is removed
    once empty, so a smaller ``compare --overwrite`` leaves no stale selector folder, while a
    file a user put into one stays with its folder)."""
    for name in (n for n in manifest.get("files", []) if isinstance(n, str) and _safe_name(n)):
        p = folder / name
        if p.is_file() or p.is_symlink():
            p.unlink()
    for p in folder.iterdir():
        if _TMP_TAG in p.name and p.is_file():
            p.unlink()
    for name in (n for n in manifest.get("dirs", []) if isinstance(n, str) and _safe_name(n)):
        sub = folder / name
        if sub.is_symlink() or not sub.is_dir():
            continue
        inner = read_manifest(sub)
        if inner is None:
            continue
        _clear_result(sub, inner)
        (sub / MANIFEST_NAME).unlink(missing_ok=True)
        try:
            sub.rmdir()
        except OSError:        # the user's own files are in it: keep them and the folder
            pass


def prepare_output_dir(path: str | os.PathLike, command: str,
                       inputs: Iterable[str | os.PathLike | None] = (), overwrite: bool = False,
                       writes: Iterable[str] = ()) -> OutputDir:
    """Make ``path`` ready for a result of ``command``; see the module docstring for the rules.

    Parameters
    ----------
    path : the output folder (created with its parents when missing)
    command : the emse3 command ("run", "synth", "compare", ...), stored in the manifest
    inputs : every path the command reads; none may overlap the output (:func:`check_no_overlap`)
    overwrite : ``--overwrite``: replace an earlier result of ``command`` (only the files its
        manifest lists), or write into a folder holding other files (never replacing them)
    writes : the names the command will write, checked up front against files emse3 did not write

    Returns
    -------
    OutputDir   with a fresh manifest; old emse3 files of ``command`` already deleted.

    Raises
    ------
    UserError   the folder is a file, not empty and not replaceable, overlaps an input, or cannot
        be created.
    """
    out = Path(path).expanduser()
    check_no_overlap([out], inputs)
    if out.exists() and not out.is_dir():
        raise UserError(f"{shown(out)}: is a file, not a folder (pass a folder for the results)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{shown(out)}: cannot create the output folder ({e.strerror}; pass a "
                        "writable folder)") from None
    present = {p.name for p in out.iterdir()}
    # emse3's own temporary files (``.NAME.emse3-tmp-*``) of a write a kill cut short, before
    # any manifest: a folder holding only those is empty, and --overwrite deletes them
    leftovers = {n for n in present if n.startswith(".") and _TMP_TAG in n
                 and (out / n).is_file() and not (out / n).is_symlink()}
    if leftovers and (overwrite or present == leftovers):
        for n in leftovers:
            (out / n).unlink(missing_ok=True)
        present -= leftovers
    if not present:
        return OutputDir(out, command)
    manifest = read_manifest(out)
    if manifest is None and MANIFEST_NAME in present:
        raise UserError(f"{shown(out / MANIFEST_NAME)}: is not a manifest emse3 wrote; emse3 never "
                        "replaces it (move it away, or pass an empty or new folder)")
    if manifest is not None and manifest["command"] != command:
        raise UserError(f"{shown(out)}: holds an emse3 {manifest['command']} result, not a "
                        f"{command} result (pass an empty or new folder)")
    if manifest is not None:
        if not overwrite:
            raise UserError(f"{shown(out)}: holds an earlier emse3 {command} result (pass an empty "
                            "or new folder, or --overwrite to replace emse3's files in it)")
        _clear_result(out, manifest)
        present = {p.name for p in out.iterdir()} - {MANIFEST_NAME}
    elif not overwrite:
        raise UserError(f"{shown(out)}: folder is not empty and is not an emse3 {command} result "
                        "(pass an empty or new folder, or --overwrite to write beside its files)")
    taken = sorted(set(writes) & present)
    if taken:
        raise UserError(f"{shown(out / taken[0])}: exists and was not written by emse3 {command}; "
                        "emse3 never replaces it (move it away, or pass an empty or new folder)")
    return OutputDir(out, command, foreign=present)


def reopen_output_dir(path: str | os.PathLike, command: str) -> OutputDir:
    """The result folder of an interrupted ``command``, to go on writing into (``--resume``).

    The manifest keeps every file it listed; names it does not list stay the user's (never
    written); temporary files of an interrupted atomic write are deleted.

    Raises
    ------
    UserError   the folder is missing or not an emse3 result of ``command``.
    """
    out = Path(path).expanduser()
    if not out.is_dir():
        raise UserError(f"{shown(out)}: no such result folder to resume (pass the --out folder "
                        "of the interrupted run)")
    manifest = read_manifest(out)
    if manifest is None:
        raise UserError(f"{shown(out)}: is not an emse3 result folder (nothing to resume; pass the "
                        "--out folder of the interrupted run)")
    if manifest["command"] != command:
        raise UserError(f"{shown(out)}: holds an emse3 {manifest['command']} result (resume it "
                        f"with emse3 {manifest['command']} --resume)")
    files = [n for n in manifest.get("files", []) if isinstance(n, str) and _safe_name(n)]
    dirs = [n for n in manifest.get("dirs", []) if isinstance(n, str) and _safe_name(n)]
    for p in out.iterdir():
        if _TMP_TAG in p.name and p.is_file():
            p.unlink()
    present = {p.name for p in out.iterdir()} - set(files) - set(dirs) - {MANIFEST_NAME}
    return OutputDir(out, command, foreign=present, files=files, dirs=dirs)
