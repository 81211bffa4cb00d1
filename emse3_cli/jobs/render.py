"""The render job (``emse3 render``, :func:`emse3_cli.api.render_loop`): a photometric stereo
sequence of the built-in street loop with exact ground truth, written into a folder.

Thin over :func:`emse3_cli.render.render_sequence`; the folder is the generic layout that
``emse3 run`` reads, with ``groundtruth_kitti.txt`` (found by ``run``) and ``scene.yaml``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import UserError
from .progress import SILENT, ProgressSpec, Reporter

__all__ = ["RenderOutcome", "execute_render", "resolve_render_config", "RENDER_FILES"]


def resolve_render_config(preset_name: str, config_path: str | None, frames: int | None,
                          seed: int | None, disparity_bias: float | None):
    """RenderConfig: the preset, or a YAML (``--config``, e.g. a scene.yaml), then the flags."""
    from ..config import from_dict, read_yaml_mapping, to_dict
    from ..render import RenderConfig, preset, with_overrides
    try:
        base = preset(preset_name)
    except ValueError as e:
        raise UserError(f"--preset: {e}") from None
    if config_path is not None:
        data = to_dict(base)
        user = read_yaml_mapping(config_path)
        for k, v in user.items():          # one level of merging: sections keep their defaults
            if isinstance(v, dict) and isinstance(data.get(k), dict):
                data[k] = {**data[k], **v}
            else:
                data[k] = v
        base = from_dict(RenderConfig, data, where=str(config_path))
    try:
        return with_overrides(base, frames=frames, seed=seed, disparity_bias_px=disparity_bias)
    except ValueError as e:
        raise UserError(f"emse3 render: {e}") from None


#: what a render folder holds
RENDER_FILES = ("left", "right", "calib.yaml", "groundtruth_kitti.txt", "groundtruth_tum.txt",
                "scene.yaml")


@dataclass(frozen=True, eq=False)
class RenderOutcome:
    """A rendered sequence folder, written (or found complete and reused) when it is returned.

    Attributes
    ----------
    out : Path   the folder
    summary : dict   :func:`emse3_cli.render.render_sequence`'s summary (a reused render: only
        ``frames``, ``loop_length_m``, ``rate_hz``), plus ``reused`` and ``wall_s``
    """

    out: Path
    summary: dict

    @property
    def reused(self) -> bool:
        """An earlier render of the same scene was kept."""
        return bool(self.summary["reused"])

    @property
    def frames(self) -> int:
        return int(self.summary["frames"])

    @property
    def loop_length_m(self) -> float:
        return float(self.summary["loop_length_m"])

    @property
    def wall_s(self) -> float:
        return float(self.summary["wall_s"])


def execute_render(cfg, out: Path, *, workers: int = 2, reuse: bool = False,
                   overwrite: bool = False, inputs=(),
                   reporter: Reporter = SILENT) -> RenderOutcome:
    """Render ``cfg`` (:func:`resolve_render_config`) into ``out``, its progress through
    ``reporter``; with ``reuse`` a complete render of the same config is kept as it is.
    ``out`` must be new, empty or an earlier render (replaced with ``overwrite``;
    :func:`emse3_cli.io.output.prepare_output_dir`; ``inputs`` must not lie in it)."""
    from ..io.output import prepare_output_dir, read_manifest
    from ..render import render_sequence, rendered_frames
    from ..render.path import LoopPath
    man = read_manifest(Path(out)) if Path(out).is_dir() else None
    n = rendered_frames(out, cfg) if reuse and man is not None and man.get("command") == "render" \
        else 0
    if n:
        reporter.line(f"using the rendered sequence in {out} (its scene.yaml matches)")
        return RenderOutcome(Path(out), {"frames": n,
                                         "loop_length_m": LoopPath.from_config(cfg.loop).length,
                                         "reused": True, "wall_s": 0.0,
                                         "rate_hz": cfg.drive.rate_hz})
    od = prepare_output_dir(out, "render", inputs, overwrite, writes=RENDER_FILES)
    for name in RENDER_FILES:
        (od.subdir if name in ("left", "right") else od.file)(name)
    t0 = time.perf_counter()
    try:
        with reporter.progress(ProgressSpec("render", unit="frames"), None) as task:

            def on_frame(done, total):
                task.update(completed=done, total=total)

            summary = render_sequence(cfg, out, workers=workers, on_frame=on_frame)
    except OSError as e:
        raise UserError(f"{out}: cannot write the rendered sequence ({e.strerror or e}); "
                        "choose a writable --out") from None
    summary["reused"] = False
    summary["wall_s"] = time.perf_counter() - t0
    return RenderOutcome(Path(out), summary)
