"""The fast mode's corner bucketing (emse3_cli.features.klt.bucket) against a plain loop."""
from __future__ import annotations

import numpy as np
import pytest

from emse3_cli.features.klt import bucket
from emse3_cli.matcher import MatcherConfig


def _bucket_reference(pts, size, per_bucket):
    """Obviously right: walk the points in order, count per bucket, keep while under the cap."""
    seen: dict = {}
    keep = []
    for i, (x, y) in enumerate(pts):
        key = (int(np.floor(x / size)), int(np.floor(y / size)))
        if seen.get(key, 0) < per_bucket:
            keep.append(i)
        seen[key] = seen.get(key, 0) + 1
    return np.array(keep, dtype=np.int64)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("size,per_bucket", [(50.0, 1), (50.0, 3), (17.5, 2), (400.0, 8)])
def test_bucket_equals_the_reference(seed, size, per_bucket):
    rng = np.random.default_rng(seed)
    pts = rng.uniform([0, 0], [1226, 370], size=(int(rng.integers(0, 800)), 2))
    got = bucket(pts, size, per_bucket)
    assert np.array_equal(got, _bucket_reference(pts, size, per_bucket))
    # each bucket holds at most per_bucket of the kept points, and the first ones in order
    cells = np.floor(pts[got] / size).astype(int)
    _, counts = np.unique(cells, axis=0, return_counts=True)
    assert counts.size == 0 or counts.max() <= per_bucket


def test_bucket_keeps_everything_when_the_cap_is_not_reached():
    pts = np.array([[1.0, 1.0], [60.0, 1.0], [1.0, 60.0], [2.0, 2.0]])
    assert bucket(pts, 50.0, 2).tolist() == [0, 1, 2, 3]
    assert bucket(pts, 50.0, 1).tolist() == [0, 1, 2]
    assert bucket(np.zeros((0, 2)), 50.0, 1).tolist() == []


@pytest.mark.parametrize("key,value", [("klt_bucket_px", 0.0), ("klt_bucket_max", 0),
                                       ("klt_temporal_levels", -1), ("klt_lk_iterations", 0),
                                       ("klt_lk_epsilon_px", 0.0)])
def test_klt_knobs_are_validated(key, value):
    with pytest.raises(ValueError, match=key):
        MatcherConfig(detector="klt", **{key: value})
