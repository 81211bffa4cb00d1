"""Feature matching (METHOD.md section 1): the public names of :mod:`emse3_cli.features`.

The matcher lives in ``emse3_cli/features/`` (one module per feature kind behind one interface);
this module keeps ``from emse3_cli.matcher import ...`` working.
"""
from __future__ import annotations

from .features import (DETECTORS, KINDS, FeatureKind, FrameFeatures, KltTrack, MatcherConfig,
                       Prediction, carry_forward, extract_frame, grammian_at, grammian_covariance,
                       match_frames, refine_disparity, sample_grammian, structure_tensor)

__all__ = ["MatcherConfig", "FrameFeatures", "extract_frame", "match_frames", "carry_forward",
           "structure_tensor", "sample_grammian", "grammian_at", "grammian_covariance", "refine_disparity",
           "DETECTORS", "KINDS", "FeatureKind", "KltTrack", "Prediction"]
