"""Geometry: batched quaternions, the SE3 type, tangent maps and covariance conventions."""
from .se3 import SE3, exp_at, log_at, weighted_mean
from .covariance import CONVENTIONS, FILE_CONVENTION_TEXT, convert_cov

__all__ = ["SE3", "exp_at", "log_at", "weighted_mean", "CONVENTIONS", "FILE_CONVENTION_TEXT",
           "convert_cov"]
