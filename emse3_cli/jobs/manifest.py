"""What a batch is made of (``emse3 batch``, :mod:`emse3_cli.jobs.batch`): its sequences.

:class:`BatchItem` is one sequence to run (its folder, calibration, ground truth, config and
config overrides), found by :func:`discover` in a dataset root or read from a manifest
(:func:`read_manifest`, schema in ``configs/batch_example.yaml`` and the README);
:func:`item_config` is its resolved run config.

No click, no printing here; errors a user can fix are :class:`~emse3_cli.errors.UserError`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import UserError, shown

__all__ = ["BatchItem", "discover", "read_manifest", "item_config", "MANIFEST_KEYS",
           "ITEM_KEYS"]

#: How deep :func:`discover` looks below a dataset root for sequence folders.
MAX_DEPTH = 4
#: keys of a manifest's top level, of ``defaults`` and of a sequence entry
MANIFEST_KEYS = ("emse3_batch", "defaults", "sequences")
ITEM_KEYS = ("path", "name", "calib", "gt", "config", "fast", "selector", "overrides")


@dataclass(frozen=True)
class BatchItem:
    """One sequence of a batch.

    Attributes
    ----------
    name : str   the sub-folder of the batch's output (``DIR/<name>/``) and the table's row
    path : str   the sequence folder (absolute)
    calib, gt : str or None   an emse3 calibration YAML / ground-truth file replacing the
        dataset's (as ``emse3 run --calib/--gt``)
    config : str or None   a run config YAML (as ``--config``)
    fast : bool   ``--fast``
    selector : str or None   ``--selector``
    overrides : dict   config keys applied over the config (nested for ``matcher``)
    where : str   where the item came from (the manifest entry), for messages
    """

    name: str
    path: str
    calib: str | None = None
    gt: str | None = None
    config: str | None = None
    fast: bool = False
    selector: str | None = None
    overrides: dict = field(default_factory=dict, hash=False, compare=False)
    where: str = ""

    @property
    def inputs(self) -> list[str | None]:
        """Every path the item reads (none may overlap the output)."""
        return [self.path, self.calib, self.gt, self.config]


# ------------------------------------------------------------------------------------------
# finding the sequences
# ------------------------------------------------------------------------------------------
def _is_sequence(p: Path) -> bool:
    from ..io.folders import LAYOUTS
    try:
        return any(detect(p) for detect, _ in LAYOUTS.values())
    except OSError:
        return False


def _seq_name(p: Path) -> str:
    return p.parent.name if p.name == "mav0" else p.name


def _natural(p: Path) -> tuple:
    import re
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name))


def _walk(p: Path, depth: int) -> list[Path]:
    if _is_sequence(p):
        return [p]
    if depth >= MAX_DEPTH:
        return []
    try:
        children = sorted((c for c in p.iterdir() if c.is_dir() and not c.name.startswith(".")),
                          key=_natural)
    except OSError:
        return []
    return [s for c in children for s in _walk(c, depth + 1)]


def _check_names(items: list[BatchItem], where: str) -> list[BatchItem]:
    seen: dict[str, BatchItem] = {}
    for it in items:
        if not it.name or it.name in (".", "..") or "/" in it.name or "\\" in it.name \
                or it.name.startswith("."):
            raise UserError(f"{it.where or shown(it.path)}: name {it.name!r} cannot be a folder "
                            "name (give the sequence a plain name without '/')")
        if it.name in seen:
            raise UserError(f"{where}: two sequences are named {it.name!r} ({shown(seen[it.name].path)}"
                            f" and {shown(it.path)}; give them distinct names in a manifest)")
        seen[it.name] = it
    return items


def discover(source: str | Path, config: str | None = None, fast: bool = False,
             selector: str | None = None) -> list[BatchItem]:
    """The sequences of a batch SOURCE, in a stable order.

    A YAML file is a manifest (:func:`read_manifest`; ``config``, ``fast`` and ``selector``
    are its defaults). A folder is a dataset root: every sequence folder ``emse3 run``
    recognises (KITTI odometry ``sequences/NN``, KITTI raw drives, EuRoC sequences, generic
    ``left/ right/`` folders such as ``emse3 render`` writes) at most :data:`MAX_DEPTH` levels
    down, not descending into a sequence; a folder that is itself a sequence is a batch of one.
    Names are the sequences' folder names (KITTI ``06``; an EuRoC ``mav0``'s parent).

    Raises
    ------
    UserError   SOURCE missing, no sequence found, a malformed manifest, or two sequences
        with the same name.
    """
    p = Path(source).expanduser()
    if p.is_file():
        return read_manifest(p, config=config, fast=fast, selector=selector)
    if not p.is_dir():
        raise UserError(f"{shown(p)}: no such dataset folder or manifest (pass a dataset root, "
                        "e.g. a KITTI odometry folder with sequences/, or a YAML manifest)")
    root = p.resolve()
    found = _walk(root, 0)
    if not found:
        raise UserError(f"{shown(p)}: no stereo sequence found in it (expected KITTI odometry "
                        "sequences/NN, KITTI raw drives, EuRoC mav0 folders or left/ + right/ "
                        "folders; or pass a YAML manifest)")
    items = [BatchItem(name=_seq_name(s), path=str(s), config=config, fast=fast,
                       selector=selector, where=shown(s)) for s in found]
    return _check_names(items, shown(p))


def _entry(d: Any, where: str, keys: tuple[str, ...]) -> dict:
    if not isinstance(d, dict):
        raise UserError(f"{where}: expected a mapping with keys {', '.join(keys)}")
    unknown = sorted(set(map(str, d)) - set(keys))
    if unknown:
        raise UserError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(keys)}")
    for k in ("path", "name", "calib", "gt", "config", "selector"):
        if d.get(k) is not None and not isinstance(d[k], str):
            raise UserError(f"{where}.{k}: expected a string, got {d[k]!r}")
    if d.get("fast") is not None and not isinstance(d["fast"], bool):
        raise UserError(f"{where}.fast: expected true or false, got {d['fast']!r}")
    if d.get("overrides") is not None and not isinstance(d["overrides"], dict):
        raise UserError(f"{where}.overrides: expected a mapping of run config keys")
    return d


def read_manifest(path: str | Path, config: str | None = None, fast: bool = False,
                  selector: str | None = None) -> list[BatchItem]:
    """The items of a batch manifest (YAML).

    Schema (``configs/batch_example.yaml``)::

        emse3_batch: 1            # optional marker / schema version (1)
        defaults:                 # optional: every sequence's, each key optional
          config: run.yaml        # run config YAML; relative paths are relative to the manifest
          fast: false
          selector: em-refine
          overrides: {hypotheses: 400}
        sequences:                # required, at least one
          - path: ../data/06      # required: the sequence folder
            name: kitti06         # optional: default the folder's name
            calib: calib.yaml     # optional, as emse3 run --calib
            gt: poses.txt         # optional, as emse3 run --gt
            config: other.yaml    # optional, replaces defaults.config
            fast: true            # optional
            selector: em          # optional
            overrides: {seed: 3}  # optional, merged over defaults.overrides

    ``config``, ``fast`` and ``selector`` (the command line's) are the defaults under the
    manifest's own.
    """
    from ..config import merge_mapping, read_yaml_mapping
    p = Path(path).expanduser()
    data = read_yaml_mapping(p)
    where = shown(p)
    unknown = sorted(set(map(str, data)) - set(MANIFEST_KEYS))
    if unknown:
        raise UserError(f"{where}: unknown key(s) {', '.join(unknown)}; a batch manifest has "
                        f"{', '.join(MANIFEST_KEYS)} (see configs/batch_example.yaml)")
    if data.get("emse3_batch", 1) != 1:
        raise UserError(f"{where}: emse3_batch is {data['emse3_batch']!r}; this emse3 reads "
                        "version 1")
    base = p.resolve().parent

    def rel(v: str | None) -> str | None:
        if v is None:
            return None
        q = Path(v).expanduser()
        return str(q if q.is_absolute() else (base / q))

    dflt = _entry(data.get("defaults") or {}, f"{where}: defaults",
                  ("config", "fast", "selector", "overrides"))
    seqs = data.get("sequences")
    if not isinstance(seqs, list) or not seqs:
        raise UserError(f"{where}: sequences: expected a list of at least one entry with a path "
                        "(see configs/batch_example.yaml)")
    items = []
    for i, e in enumerate(seqs):
        w = f"{where}: sequences[{i}]"
        e = _entry(e, w, ITEM_KEYS)
        if not e.get("path"):
            raise UserError(f"{w}: path missing (give the sequence folder)")
        sp = Path(rel(e["path"]))
        items.append(BatchItem(
            name=e.get("name") or _seq_name(sp), path=str(sp), calib=rel(e.get("calib")),
            gt=rel(e.get("gt")),
            config=rel(e.get("config") or dflt.get("config")) or config,
            fast=bool(e.get("fast", dflt.get("fast", fast))),
            selector=e.get("selector") or dflt.get("selector") or selector,
            overrides=merge_mapping(dflt.get("overrides") or {}, e.get("overrides") or {}), where=w))
    return _check_names(items, where)


def item_config(item: BatchItem):
    """The resolved RunConfig of an item: its config YAML (or the defaults), ``fast``,
    ``selector``, then the overrides (validated as a config file's keys)."""
    from ..config import from_dict, merge_mapping, to_dict
    from ..pipeline.config import RunConfig, load_run_config
    cfg = load_run_config(item.config, item.selector, item.fast)
    if item.overrides:
        cfg = from_dict(RunConfig, merge_mapping(to_dict(cfg), item.overrides),
                        where=f"{item.where}.overrides")
    return cfg
