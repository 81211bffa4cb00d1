"""The demo job (``emse3 demo``): the built-in street loop rendered, then compared.

The loop (``emse3 render --preset demo``) is rendered into ``OUT/sequence`` (kept and reused
while its ``scene.yaml`` matches, :func:`emse3_cli.jobs.render.execute_render`), then one pass
over its frames runs the default selector and the others on the same matches
(:func:`emse3_cli.jobs.compare.execute_compare`), each into ``OUT/<selector>/``, with
compare's figures and tables in ``OUT``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from .compare import CompareOutcome, execute_compare
from .progress import SILENT, Reporter
from .render import RenderOutcome, execute_render, resolve_render_config

__all__ = ["DemoOutcome", "execute_demo", "DEMO_SELECTORS", "DEMO_FILES"]

#: Selectors the demo compares: the default first.
DEMO_SELECTORS = ("em-refine", "em", "ransac", "pnp")
#: what a demo folder holds besides the run folders (one per selector)
DEMO_FILES = ("sequence", "compare.csv", "compare.json", "compare_top.png")


@dataclass(frozen=True, eq=False)
class DemoOutcome:
    """A demo folder the job has written: the rendered (or reused) loop and the comparison.

    Attributes
    ----------
    compare : CompareOutcome   the comparison in the folder
    render : RenderOutcome   the loop in ``sequence/``
    wall_s : float   the whole demo's wall time, s
    """

    compare: CompareOutcome
    render: RenderOutcome
    wall_s: float


def execute_demo(out: Path, preset_name: str = "demo", frames: int | None = None, *,
                 selectors=DEMO_SELECTORS, overwrite: bool = False,
                 reporter: Reporter = SILENT, on_stage=None) -> DemoOutcome:
    """Render (or reuse) the loop into ``out/sequence`` and compare ``selectors`` on it.

    ``out`` is an emse3 ``demo`` result folder (:func:`emse3_cli.io.output.prepare_output_dir`);
    with ``overwrite`` an earlier demo there is replaced, its rendered sequence reused when its
    scene.yaml matches. ``on_stage``: called with ``"render"`` before the render, with the
    RenderOutcome before the comparison (the command's headings).
    """
    from ..compare.report import REPORT_FILES
    from ..io.output import prepare_output_dir
    t0 = time.perf_counter()
    cfg = resolve_render_config(preset_name, None, frames, None, None)
    od = prepare_output_dir(out, "demo", [], overwrite,
                            writes=DEMO_FILES + REPORT_FILES + tuple(selectors))
    seq_dir = od.subdir("sequence")
    if on_stage is not None:
        on_stage("render")
    rs = execute_render(cfg, seq_dir, reuse=True, overwrite=True, reporter=reporter)
    if on_stage is not None:
        on_stage(rs)
    result = execute_compare(str(seq_dir), list(selectors), out=str(out), overwrite=overwrite,
                             od=od, reporter=reporter)
    return DemoOutcome(result, rs, time.perf_counter() - t0)
