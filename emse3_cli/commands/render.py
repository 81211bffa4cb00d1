"""``emse3 render``: a photometric stereo sequence of the built-in street loop with exact ground
truth (the job: :func:`emse3_cli.jobs.render.execute_render`).
"""
from __future__ import annotations

from pathlib import Path

import click

from .. import __version__
from ..errors import UserError
from ..jobs.render import execute_render, resolve_render_config
from .console import RichReporter


@click.command("render")
@click.option("--out", type=click.Path(file_okay=False), required=True,
              help="Output folder (created): left/, right/, calib.yaml, groundtruth_kitti.txt, "
                   "groundtruth_tum.txt, scene.yaml.")
@click.option("--preset", "preset_name", type=click.Choice(["demo", "long", "hard", "hard-long"]),
              default="demo", show_default=True,
              help="demo: a 175 m block loop; long: a ~1.1 km loop; hard, hard-long: the same "
                   "loops with the imperfections of real rigs and streets (see "
                   "emse3_cli/render/config.py and imperfections.py).")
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
    rp = RichReporter()
    try:
        if frames is not None and frames < 2:
            raise UserError(f"--frames {frames}: render at least 2 frames")
        if seed is not None and seed < 0:
            raise UserError(f"--seed {seed}: give a seed >= 0")
        cfg = resolve_render_config(preset_name, config_path, frames, seed, disparity_bias)
        outdir = Path(out)
        rp.console.print(f"emse3 {__version__} render: preset {cfg.preset}, seed {cfg.seed}, "
                  f"{cfg.camera.width}x{cfg.camera.height} px, baseline {cfg.camera.baseline} m, "
                  f"{cfg.drive.rate_hz:g} Hz, disparity bias {cfg.camera.disparity_bias_px} px "
                  f"-> {outdir}")
    except UserError as e:
        raise click.ClickException(str(e)) from None
    s = execute_render(cfg, outdir, workers=workers, overwrite=overwrite, inputs=[config_path],
                       reporter=rp).summary
    click.echo(f"rendered {s['frames']} frames of a {s['loop_length_m']:.1f} m loop "
               f"({s['path_length_m']:.1f} m driven) in {s['wall_s']:.1f} s; "
               f"moving objects cover {100 * s['moving_share_mean']:.1f} % of the left images; "
               f"wrote {outdir}")
