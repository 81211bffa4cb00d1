"""Checkpoints of a pass over a sequence, for ``emse3 run --resume`` and ``emse3 compare --resume``.

A checkpoint (``resume.pkl`` in the result folder) holds two things:

- ``launch``: how the run was started (the sequence, calibration and ground-truth paths, each
  tracker's resolved configuration, the number of frames and the calibration values), so that
  ``--resume OUT`` needs no other argument and can refuse a sequence that changed;
- ``state``: the :class:`~emse3_cli.pipeline.PassState` after the last finished frame (every
  tracker's records, random stream, prior and disparity-offset evidence, and the last frame's
  features), so the resumed pass gives the poses an uninterrupted one gives, bit for bit.

It is written atomically (:func:`~emse3_cli.io.output.atomic_write_bytes`) at most every
``interval_s`` seconds while the run goes, and always when the run stops on an interrupt or an
error; a finished run deletes it. The file is Python pickle: it is read only from a folder emse3
wrote (its manifest lists it), and only trust your own result folders with ``--resume``.
"""
from __future__ import annotations

import pickle
import time
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import UserError, shown
from .output import atomic_write_bytes

__all__ = ["CHECKPOINT_NAME", "Checkpointer", "load_checkpoint"]

CHECKPOINT_NAME = "resume.pkl"
_FORMAT = "emse3-checkpoint-1"


class Checkpointer:
    """Writes the checkpoint of a pass: call :meth:`maybe` at every frame boundary.

    Parameters
    ----------
    path : Path   the checkpoint file (recorded in the output folder's manifest by the caller)
    launch : dict   how the run was started (module docstring)
    interval_s : float   least time between two periodic checkpoints, s (0: every frame)
    """

    def __init__(self, path: Path, launch: dict, interval_s: float = 10.0) -> None:
        self.path = Path(path)
        self.launch = launch
        self.interval_s = float(interval_s)
        self._last = time.monotonic()
        self.frames_saved = 0          # frames covered by the checkpoint on disk

    def save(self, state) -> None:
        """Write ``state`` (a PassState) now, atomically."""
        doc = {"format": _FORMAT, "emse3_version": __version__, "launch": self.launch,
               "state": state}
        atomic_write_bytes(self.path, pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL))
        self.frames_saved = state.next_frame
        self._last = time.monotonic()

    def maybe(self, make_state) -> bool:
        """Write a checkpoint when ``interval_s`` passed since the last one; True if written."""
        if time.monotonic() - self._last < self.interval_s:
            return False
        self.save(make_state())
        return True

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def load_checkpoint(path: Path, command: str) -> tuple[dict, Any]:
    """(launch, PassState) of a checkpoint written by emse3 ``command``.

    Raises
    ------
    UserError   the file is missing, unreadable, not an emse3 checkpoint, of another version, or
        of another command.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{shown(path)}: no checkpoint to resume from (the run finished, or it "
                        "stopped before its first checkpoint; start it again with --overwrite)")
    try:
        doc = pickle.loads(path.read_bytes())
    except Exception as e:   # a truncated or foreign file: pickle raises many kinds
        raise UserError(f"{shown(path)}: is not a readable emse3 checkpoint ({type(e).__name__}; "
                        "start the run again with --overwrite)") from None
    if not (isinstance(doc, dict) and doc.get("format") == _FORMAT):
        raise UserError(f"{shown(path)}: is not an emse3 checkpoint (start the run again with "
                        "--overwrite)")
    if doc.get("emse3_version") != __version__:
        raise UserError(f"{shown(path)}: was written by emse3 {doc.get('emse3_version')}, this "
                        f"is {__version__} (resume with that version, or start again with "
                        "--overwrite)")
    launch = doc["launch"]
    if launch.get("command") != command:
        raise UserError(f"{shown(path)}: is a checkpoint of emse3 {launch.get('command')} "
                        "(resume it with that command)")
    return launch, doc["state"]
