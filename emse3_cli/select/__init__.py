"""Selectors: one registry ``name -> selector``; each takes the same hypotheses and landmarks.

``run_selector(name, hyps, lms, config=..., prior=..., rng=...) -> MotionEstimate``.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..types import Hypotheses, Landmarks, MotionEstimate
from .config import EMConfig, Prior, RansacConfig, RefineConfig, SelectConfig
from .selectors import select_em, select_em_refine, select_ransac, select_ransac_refine

__all__ = ["REGISTRY", "DEFAULT_SELECTOR", "run_selector", "SelectConfig", "EMConfig",
           "RansacConfig", "RefineConfig", "Prior"]

Selector = Callable[..., MotionEstimate]

REGISTRY: dict[str, Selector] = {
    "em": select_em,
    "ransac": select_ransac,
    "em-refine": select_em_refine,
    "ransac-refine": select_ransac_refine,
}

#: The selector `emse3 run` uses unless told otherwise (EM-SE(3)-based).
DEFAULT_SELECTOR = "em-refine"


def run_selector(name: str, hyps: Hypotheses, lms: Landmarks, *,
                 config: SelectConfig = SelectConfig(), prior: Prior | None = None,
                 rng: np.random.Generator | None = None) -> MotionEstimate:
    """Run the selector registered as ``name``; unknown names raise KeyError listing the known."""
    try:
        fn = REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown selector {name!r}; known: {', '.join(REGISTRY)}") from None
    return fn(hyps, lms, config=config, prior=prior, rng=rng)
