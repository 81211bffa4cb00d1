"""How a checkpointed job is started again: its launch record and the checks on reopening.

A run, a comparison or a demo saves, in its checkpoint (:mod:`emse3_cli.io.checkpoint`), the
record of how it was started (:func:`launch_record`); ``--resume`` opens the sequence again
from it (:func:`reopen_sequence`) and refuses one that changed in between. The jobs that
continue from there are :func:`emse3_cli.jobs.run.resume_run` and
:func:`emse3_cli.jobs.compare.resume_compare`.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import UserError, shown

__all__ = ["launch_record", "reopen_sequence", "absolute"]


def launch_record(command: str, seq, sequence: str, calib: str | None, gt: str | None,
                  cfgs: list) -> dict:
    """How a run was started, for its checkpoint (:mod:`emse3_cli.io.checkpoint`): absolute
    input paths, the frame source's options (bag topics, video layout), every resolved config,
    the frame count, the frame times' digest and the calibration values."""
    from ..config import to_dict
    return {"command": command, "sequence": absolute(sequence), "calib": absolute(calib),
            "gt": absolute(gt), "source": dict(seq.source_options),
            "configs": [to_dict(cfg) for cfg in cfgs], "frames": len(seq),
            "times_sha256": _times_digest(seq), "calib_values": _calib_values(seq.calib)}


def absolute(p) -> str | None:
    """A given path as an absolute string (None stays None)."""
    return None if p is None else str(Path(p).expanduser().resolve())


def _times_digest(seq) -> str:
    """SHA-256 of the frame times (float64 bytes): another recording of the same length and
    calibration is told apart."""
    import hashlib
    import numpy as np
    return hashlib.sha256(np.ascontiguousarray(seq.timestamps, np.float64).tobytes()).hexdigest()


def _calib_values(c) -> list:
    """The rectified calibration as plain numbers (f, cx, cy, baseline, width, height)."""
    return [float(c.f), float(c.cx), float(c.cy), float(c.baseline), int(c.width), int(c.height)]


def reopen_sequence(launch: dict, where: Path):
    """Open the sequence of a checkpoint's launch record again and check it did not change.

    Returns (sequence, configs). Raises UserError naming ``where`` when the frames or the
    calibration differ from those the run started with.
    """
    from ..config import from_dict
    from ..io.open import open_sequence
    from ..pipeline.config import RunConfig
    seq = open_sequence(launch["sequence"], calib_path=launch["calib"], gt_path=launch["gt"],
                        **launch.get("source", {}))
    if (len(seq) != launch["frames"] or _calib_values(seq.calib) != list(launch["calib_values"])
            or launch.get("times_sha256", _times_digest(seq)) != _times_digest(seq)):
        raise UserError(f"{shown(launch['sequence'])}: has changed since the run in "
                        f"{shown(where)} started ({launch['frames']} frames then, {len(seq)} "
                        "now, or other frame times or another calibration); start it again "
                        "with --overwrite")
    cfgs = [from_dict(RunConfig, d, where=f"{where}/resume.pkl") for d in launch["configs"]]
    refuse_windowed(cfgs, where)
    return seq, cfgs


def refuse_windowed(cfgs: list, where) -> None:
    """UserError for a windowed run (``window.frames`` > 0): the smoother's state is not in the
    checkpoint yet, so it cannot continue byte for byte."""
    k = max((c.window.frames for c in cfgs), default=0)
    if k:
        raise UserError(f"{shown(where)}: a windowed run (--window {k}) cannot be resumed (the "
                        "window's smoother is not checkpointed); start it again with --overwrite")
