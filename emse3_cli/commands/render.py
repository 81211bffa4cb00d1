"""``emse3 render``: a photometric stereo sequence of the built-in street loop, exact ground truth.

Thin over :func:`emse3_cli.render.render_sequence`; the folder is the generic layout that
``emse3 run`` reads, with ``groundtruth_kitti.txt`` (found by ``run``) and ``scene.yaml``.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .. import __version__
from ..errors import UserError

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console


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


def execute_render(cfg, out: Path, err: Console, workers: int = 2, reuse: bool = False,
                   overwrite: bool = False, inputs=()) -> dict:
    """Render ``cfg`` into ``out`` with a progress bar; with ``reuse`` a complete render of the
    same config is kept as it is. ``out`` must be new, empty or an earlier render (replaced with
    ``overwrite``; :func:`emse3_cli.io.output.prepare_output_dir`). Returns the render summary
    (plus ``reused``, ``wall_s``)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from ..io.output import prepare_output_dir, read_manifest
    from ..render import render_sequence, rendered_frames
    from ..render.path import LoopPath
    man = read_manifest(Path(out)) if Path(out).is_dir() else None
    n = rendered_frames(out, cfg) if reuse and man is not None and man.get("command") == "render" \
        else 0
    if n:
        err.print(f"using the rendered sequence in {out} (its scene.yaml matches)")
        return {"frames": n, "loop_length_m": LoopPath.from_config(cfg.loop).length,
                "reused": True, "wall_s": 0.0, "rate_hz": cfg.drive.rate_hz}
    od = prepare_output_dir(out, "render", inputs, overwrite, writes=RENDER_FILES)
    for name in RENDER_FILES:
        (od.subdir if name in ("left", "right") else od.file)(name)
    t0 = time.perf_counter()
    try:
        with Progress(TextColumn("[bold]render[/]"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("frames"), TimeElapsedColumn(), console=err) as prog:
            task = prog.add_task("render", total=None)

            def on_frame(done, total):
                prog.update(task, completed=done, total=total)

            summary = render_sequence(cfg, out, workers=workers, on_frame=on_frame)
    except OSError as e:
        raise UserError(f"{out}: cannot write the rendered sequence ({e.strerror or e}); "
                        "choose a writable --out") from None
    summary["reused"] = False
    summary["wall_s"] = time.perf_counter() - t0
    return summary


@click.command("render")
@click.option("--out", type=click.Path(file_okay=False), required=True,
              help="Output folder (created): left/, right/, calib.yaml, groundtruth_kitti.txt, "
                   "groundtruth_tum.txt, scene.yaml.")
@click.option("--preset", "preset_name", type=click.Choice(["demo", "long"]), default="demo",
              show_default=True,
              help="demo: a ~275 m block loop; long: a ~1.1 km loop (see emse3_cli/render/config.py).")
@click.option("--frames", type=int, default=None,
              help="Render only the first N frames of the preset's loop.")
@click.option("--seed", type=int, default=None, help="Seed of textures, buildings, traffic, noise.")
@click.option("--disparity-bias", "disparity_bias", type=float, default=None,
              help="px: every measured disparity is this much smaller than the true one (the "
                   "right image shifted right); emse3 run should then estimate an offset of +PX.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="A render YAML (keys of emse3_cli/render/config.py, e.g. a scene.yaml written "
                   "by an earlier render); the flags above override it.")
@click.option("--workers", type=click.IntRange(1, 64), default=2, show_default=True,
              help="Processes rendering frames in parallel (the images do not depend on it).")
@click.option("--overwrite", is_flag=True, default=False,
              help="Replace an earlier render in --out (only the files emse3 wrote).")
def render_cmd(out, preset_name, frames, seed, disparity_bias, config_path, workers,
               overwrite) -> None:
    """Render a stereo sequence of the built-in street loop with exact ground truth."""
    from rich.console import Console
    err = Console(stderr=True)
    try:
        if frames is not None and frames < 2:
            raise UserError(f"--frames {frames}: render at least 2 frames")
        if seed is not None and seed < 0:
            raise UserError(f"--seed {seed}: give a seed >= 0")
        cfg = resolve_render_config(preset_name, config_path, frames, seed, disparity_bias)
        outdir = Path(out)
        err.print(f"emse3 {__version__} render: preset {cfg.preset}, seed {cfg.seed}, "
                  f"{cfg.camera.width}x{cfg.camera.height} px, baseline {cfg.camera.baseline} m, "
                  f"{cfg.drive.rate_hz:g} Hz, disparity bias {cfg.camera.disparity_bias_px} px "
                  f"-> {outdir}")
    except UserError as e:
        raise click.ClickException(str(e)) from None
    s = execute_render(cfg, outdir, err, workers=workers, overwrite=overwrite,
                       inputs=[config_path])
    click.echo(f"rendered {s['frames']} frames of a {s['loop_length_m']:.1f} m loop "
               f"({s['path_length_m']:.1f} m driven) in {s['wall_s']:.1f} s; "
               f"moving objects cover {100 * s['moving_share_mean']:.1f} % of the left images; "
               f"wrote {outdir}")
