"""Range checks for the configuration dataclasses (pure Python: core modules may use it).

:func:`require` raises a ValueError that starts with the field name, so
:func:`emse3_cli.config.from_dict` can prefix it with the file and the key path:
``run.yaml: select.ransac.chunk is 0; set it to an integer >= 1``.
"""
from __future__ import annotations

import math

__all__ = ["require", "positive", "non_negative", "at_least", "in_open_unit", "optional_positive"]


def require(ok: bool, key: str, value, rule: str) -> None:
    """Raise ``ValueError("<key> is <value>; set it to <rule>")`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{key} is {value!r}; set it to {rule}")


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def positive(obj, *keys: str) -> None:
    """Every ``obj.<key>`` a finite number > 0."""
    for k in keys:
        v = getattr(obj, k)
        require(_finite(v) and v > 0, k, v, "a number > 0")


def non_negative(obj, *keys: str) -> None:
    """Every ``obj.<key>`` a finite number >= 0."""
    for k in keys:
        v = getattr(obj, k)
        require(_finite(v) and v >= 0, k, v, "a number >= 0")


def at_least(obj, low: int, *keys: str) -> None:
    """Every ``obj.<key>`` an integer >= ``low``."""
    for k in keys:
        v = getattr(obj, k)
        require(isinstance(v, int) and not isinstance(v, bool) and v >= low, k, v,
                f"an integer >= {low}")


def in_open_unit(obj, *keys: str) -> None:
    """Every ``obj.<key>`` a number strictly between 0 and 1."""
    for k in keys:
        v = getattr(obj, k)
        require(_finite(v) and 0 < v < 1, k, v, "a number between 0 and 1 (exclusive)")


def optional_positive(obj, *keys: str) -> None:
    """Every ``obj.<key>`` None (no limit) or a finite number > 0."""
    for k in keys:
        v = getattr(obj, k)
        require(v is None or (_finite(v) and v > 0), k, v, "a number > 0, or null for no limit")
