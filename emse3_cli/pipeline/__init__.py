"""The image pipeline of ``emse3 run``: a stereo sequence in, chained motions with covariances out.

Four rooms, LIBVISO2's split (METHOD.md sections 1-3, Algorithm 1):

- :mod:`.frontend`  frames -> evidence: load, extract, match (shared by the trackers of a pass),
  landmarks at a tracker's disparity offset;
- :mod:`.tracker`   evidence -> motions: one :class:`Tracker` per selector config (selector and
  fallback from :data:`emse3_cli.select.REGISTRY`, bridging, chaining, the offset estimate);
- :mod:`.passes`    the pass over a sequence: threads, prefetch, checkpoints (:class:`PassState`);
- :mod:`.report`    :class:`FrameRecord`, :class:`RunResult`, :func:`build_report`;

and :mod:`.config` (:class:`RunConfig`, YAML -> frozen dataclasses). A window smoother plugs in
after the tracker: it takes a :class:`RunResult`. No printing and no files here.
"""
from __future__ import annotations

from .config import (DEFAULT_CONFIG, FAST_CONFIG, PnpConfig, RunConfig, effective_config_path,
                     fast_matcher, load_run_config, with_mode)
from .frontend import rectification_summary
from .passes import PassState, results_from_state, run_sequence, run_trackers
from .report import STAGES, FrameRecord, RunResult, build_report
from .tracker import Tracker

__all__ = ["run_sequence", "run_trackers", "results_from_state", "PassState", "Tracker",
           "FrameRecord", "RunResult", "STAGES", "build_report", "rectification_summary",
           "RunConfig", "PnpConfig", "load_run_config", "with_mode", "fast_matcher",
           "effective_config_path", "DEFAULT_CONFIG", "FAST_CONFIG"]
