"""Selectors: one registry ``name -> Selector`` (:mod:`.registry`), every selector behind one call.

``run_selector(name, Evidence(landmarks, hypotheses, ...), config=..., prior=..., rng=...,
pnp=...) -> MotionEstimate``. The hypothesis selectors (em, ransac, the refits) are in
:mod:`.selectors`, OpenCV's PnP in :mod:`.pnp`, the synthetic references in :mod:`.registry`.
"""
from __future__ import annotations

from .config import EMConfig, Prior, RansacConfig, RefineConfig, SelectConfig
from .pnp import PnpSettings
from .registry import (DEFAULT_SELECTOR, REFERENCES, REGISTRY, RUN_SELECTORS, SYNTH_SELECTORS,
                       Evidence, Selector, get_selector, run_selector)

__all__ = ["REGISTRY", "DEFAULT_SELECTOR", "RUN_SELECTORS", "SYNTH_SELECTORS", "REFERENCES",
           "Evidence", "Selector", "get_selector", "run_selector", "SelectConfig", "EMConfig",
           "RansacConfig", "RefineConfig", "Prior", "PnpSettings"]
