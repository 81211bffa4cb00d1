#!/usr/bin/env python
"""The photometric figures of a real stereo clip that size the ``hard`` preset's sensor defaults.

Measured on the images alone (no estimator), over every frame of the clip:

- **noise**: Immerkaer's estimator (Immerkaer 1996, "Fast noise variance estimation"): the
  response of the 3 x 3 mask ``[[1,-2,1],[-2,4,-2],[1,-2,1]]`` (which cancels every plane and
  every quadratic surface) on flat pixels (Sobel magnitude below its 30th percentile), scaled
  by ``sqrt(pi / 2) / 6`` (mean absolute response of unit Gaussian noise), per bin of the local
  mean intensity (DN); a least-squares line ``sigma^2 = read^2 + shot^2 * I`` through the bins
  splits it into read noise (DN) and the shot-noise factor (DN^0.5: ``sigma_shot = shot *
  sqrt(I)``, I in DN, the render's ``photometry.shot_noise``); flat-patch texture leaks into
  both, so they are upper bounds;
- **exposure between frames**: the frame-to-frame step of the log median intensity (its
  standard deviation; an upper bound on the auto-exposure step: the scene changes too);
- **between the cameras**: the log ratio of the left and right median intensities, per frame
  (nearly the same scene: its median is the constant gain difference, its spread an upper
  bound on the per-frame one).

Usage::

    python scripts/measure_kitti_photometry.py [SEQUENCE] [--frames N]
"""
from __future__ import annotations

import argparse

import cv2
import numpy as np

from emse3_cli.io.open import open_sequence

MASK = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def noise_bins(img: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per intensity bin: sum of |mask response| and count of flat pixels."""
    f = img.astype(np.float32)
    r = np.abs(cv2.filter2D(f, -1, MASK, borderType=cv2.BORDER_REFLECT))[1:-1, 1:-1]
    g = np.hypot(cv2.Sobel(f, -1, 1, 0), cv2.Sobel(f, -1, 0, 1))[1:-1, 1:-1]
    m = cv2.blur(f, (5, 5))[1:-1, 1:-1]
    flat = (g < np.percentile(g, 30)) & (m > 3) & (m < 250)
    b = np.digitize(m[flat], edges) - 1
    ok = (b >= 0) & (b < len(edges) - 1)
    s = np.bincount(b[ok], r[flat][ok], len(edges) - 1)
    c = np.bincount(b[ok], None, len(edges) - 1)
    return s, c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence", nargs="?",
                    default="/work/shared/data/kitti_odometry/sequences/00")
    ap.add_argument("--frames", type=int, default=100)
    a = ap.parse_args()
    seq = open_sequence(a.sequence)
    n = min(a.frames, len(seq))
    edges = np.linspace(0, 256, 17)
    S = np.zeros(16)
    C = np.zeros(16)
    med_l, med_r = [], []
    for k in range(n):
        L, R = seq.load(k)
        s, c = noise_bins(L, edges)
        S += s
        C += c
        med_l.append(np.median(L))
        med_r.append(np.median(R))
    ok = C > 2000
    centre = 0.5 * (edges[:-1] + edges[1:])[ok]
    sig = (S[ok] / C[ok]) * np.sqrt(np.pi / 2) / 6
    A = np.stack([np.ones_like(centre), centre], 1)
    (a0, a1), *_ = np.linalg.lstsq(A, sig ** 2, rcond=None)
    ll, lr = np.log(np.array(med_l)), np.log(np.array(med_r))
    print(f"{a.sequence}, frames 0-{n - 1}")
    for c_, s_ in zip(centre, sig):
        print(f"  noise at {c_:5.1f} DN: sigma {s_:.2f} DN")
    print(f"noise: sigma^2 = {a0:.3f} + {a1:.4f} I  ->  read {np.sqrt(max(a0, 0)):.2f} DN, "
          f"shot factor {np.sqrt(max(a1, 0)):.4f} DN^0.5 "
          "(= the render's photometry.shot_noise)")
    print(f"exposure step between frames (log median): std {np.std(np.diff(ll)):.4f}")
    d = ll - lr
    print(f"left/right gain (log median ratio): median {np.median(d):+.4f}, "
          f"std {np.std(d):.4f}")


if __name__ == "__main__":
    main()
