"""The click options several commands share (one definition, one help text each) and the
checks of option combinations that say which option to drop."""
from __future__ import annotations

import click

from ..errors import UserError

#: Options `run` shares with `compare` (one definition, one help text).
CALIB_OPTION = click.option(
    "--calib", type=click.Path(dir_okay=False), default=None,
    help="emse3 calibration YAML replacing the dataset's (see configs/calib_*.yaml).")
GT_OPTION = click.option(
    "--gt", type=click.Path(dir_okay=False), default=None,
    help="Ground truth (KITTI poses or TUM) to score against; found automatically for KITTI "
         "odometry and EuRoC when present.")
#: --overwrite, shared by every command that writes a result folder.
OVERWRITE_OPTION = click.option(
    "--overwrite", is_flag=True, default=False,
    help="Replace an earlier emse3 result in the output folder (only the files emse3 wrote, "
         "listed in its .emse3.json), or write into a non-empty folder beside its files "
         "(never replacing them).")


def source_options(func):
    """The bag and video options `run` and `compare` share (one definition, one help text)."""
    opts = [
        click.option("--left-topic", default=None, metavar="TOPIC",
                     help="Bag: the left camera's image topic (sensor_msgs/Image or "
                          "CompressedImage) [default: detected; the image topics are listed "
                          "when it is ambiguous]."),
        click.option("--right-topic", default=None, metavar="TOPIC",
                     help="Bag: the right camera's image topic [default: detected]."),
        click.option("--gt-topic", default=None, metavar="TOPIC",
                     help="Bag: ground truth from a pose topic (geometry_msgs/PoseStamped, "
                          "PoseWithCovarianceStamped, TransformStamped or nav_msgs/Odometry: "
                          "the left camera's pose), associated by header stamp."),
        click.option("--stamp-tolerance", "stamp_tolerance_s", type=float, default=None,
                     metavar="S", help="Bag: largest difference of a left and a right header "
                     "stamp paired into one stereo frame, seconds [default: 0.005]."),
        click.option("--stereo-layout", type=click.Choice(["side-by-side", "top-bottom"]),
                     default=None, help="Video: both cameras in each frame, the left camera in "
                     "the left (side-by-side) or top (top-bottom) half; needs --calib."),
        click.option("--right-video", type=click.Path(dir_okay=False), default=None,
                     help="Video: the right camera's video (SEQUENCE is then the left's), frame "
                          "k with frame k; needs --calib."),
    ]
    for o in reversed(opts):
        func = o(func)
    return func


def cli_names(source: dict) -> dict:
    """click's parameter names of the source options -> their option names (for messages)."""
    return {("stamp_tolerance" if k == "stamp_tolerance_s" else k): v for k, v in source.items()}


def source_dict(left_topic=None, right_topic=None, gt_topic=None, stamp_tolerance_s=None,
                stereo_layout=None, right_video=None) -> dict:
    """The given bag and video options as open_sequence keywords (None values dropped)."""
    d = dict(left_topic=left_topic, right_topic=right_topic, gt_topic=gt_topic,
             stamp_tolerance_s=stamp_tolerance_s, stereo_layout=stereo_layout,
             right_video=right_video)
    return {k: v for k, v in d.items() if v is not None}


def dask_options(what: str, workers_help: str):
    """``--workers N`` and ``--scheduler ADDRESS`` of a command that runs ``what`` on Dask
    (run --chunks, batch, synth): one definition, each command's own words."""
    def deco(f):
        f = click.option("--scheduler", default=None, metavar="ADDRESS",
                         help=f"Run {what} on an existing Dask cluster (e.g. "
                              "tcp://10.0.0.5:8786) instead of a local one; its workers need "
                              "the same emse3 and the files at the same paths.")(f)
        return click.option("--workers", type=click.IntRange(min=0), default=None,
                            help=workers_help)(f)
    return deco


def local_or_remote(scheduler: str | None, workers: int | None, what: str) -> None:
    """click.UsageError when both --scheduler and --workers are given."""
    if scheduler is not None and workers is not None:
        raise click.UsageError(f"--workers sizes the local cluster; with --scheduler the "
                               f"cluster's own workers run {what} (drop --workers)")


WINDOW_OPTION = click.option(
    "--window", "window", type=click.IntRange(min=0), default=None, metavar="K",
    help="Refine the last K frames jointly with their landmark tracks (a sliding-window stereo "
         "bundle adjustment on GTSAM, K >= 2; not resumable) [default: the config's "
         "window.frames, 0: off, frame to frame].")

ALLOW_BRIDGED_OPTION = click.option(
    "--allow-bridged", is_flag=True, default=False,
    help="Exit 0 even when more frames than max_bridged_share (config) were bridged with the "
         "prediction (default: a loud warning and exit code 1).")


def resume_alone(what: str, **given) -> None:
    """click.UsageError unless ``--resume`` came alone: it continues ``what`` as it was
    started. ``given``: option name (``_`` for ``-``; upper case for an argument) -> value
    (None or False when not given)."""
    named = [n if n.isupper() else "--" + n.replace("_", "-")
             for n, v in given.items() if not (v is None or v is False or v == ())]
    if named:
        raise click.UsageError(f"--resume OUT continues {what} as it was started; drop "
                               f"{', '.join(named)}")


def _check_threads(ctx, param, value):
    """--threads N: N >= 1 (a one-line error otherwise, exit 2)."""
    if value is not None and value < 1:
        raise UserError(f"--threads {value}: a run needs at least 1 thread (--threads 1: strictly "
                        "single-threaded; leave it out for the default)")
    return value


#: --threads N of run, compare and batch: the threads of each run (emse3_cli.allocator).
THREADS_OPTION = click.option(
    "--threads", type=int, default=None, metavar="N", callback=_check_threads,
    help="Threads of each run: OpenCV's, the BLAS libraries' and the pass's own (prefetch, "
         "left and right detection); 1 = strictly single-threaded, what a batch of one worker "
         "per core wants [default: OpenCV's one per core (a batch or chunk worker: 1), BLAS as "
         "it loaded, prefetch as the config says]. Results do not depend on it.")
