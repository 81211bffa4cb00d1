"""The sweep of the synthetic experiment: every (outlier ratio, trial) of a :class:`SynthConfig`,
in this process or as Dask tasks (:func:`run_sweep`), its summary (:func:`summarize`) and the
Fig. 3 timing (:func:`run_timing`); the experiment is described in :mod:`emse3_cli.synth`."""
from __future__ import annotations

import os
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..hypotheses import generate_hypotheses
from ..select import Evidence, run_selector
from .config import SynthConfig
from ..metrics.motion import CHI2_6_95
from .trials import generate_trial, run_trial, trial_seed, true_motion

__all__ = ["run_sweep", "summarize", "run_timing", "n_workers", "sort_rows", "trial_keys",
           "SUMMARY_COLUMNS", "TIMING_COLUMNS"]


def _trial_task(args) -> list[dict[str, Any]]:
    cfg, ratio, trial, selectors = args
    return run_trial(cfg, ratio, trial, selectors)


def _dask_trial_task(args) -> list[dict[str, Any]]:
    """:func:`_trial_task` on a Dask worker, set up by :func:`allocator.configure_worker_process`
    (OpenCV single-threaded, as the cluster's processes already use the cores; freed memory
    kept; the results depend on neither)."""
    from ..allocator import configure_worker_process
    configure_worker_process()
    return _trial_task(args)


@contextmanager
def _single_threaded_children():
    """BLAS/OpenMP thread counts of 1 for spawned workers (they read it at import)."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def n_workers(requested: int) -> int:
    """``requested``, or all available cores for 0."""
    if requested > 0:
        return requested
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def sort_rows(rows: list[dict[str, Any]], selectors: Sequence[str]) -> list[dict[str, Any]]:
    """``rows`` sorted in place by outlier ratio, trial, then the order of ``selectors``."""
    order = {s: i for i, s in enumerate(selectors)}
    rows.sort(key=lambda r: (r["outlier_ratio"], r["trial"], order.get(r["selector"], 0)))
    return rows


def trial_keys(rows: Iterable[dict[str, Any]]) -> set[tuple[float, int]]:
    """The (outlier_ratio, trial) pairs the rows hold: the finished trials."""
    return {(float(r["outlier_ratio"]), int(r["trial"])) for r in rows}




def run_sweep(cfg: SynthConfig, selectors: Sequence[str], workers: int = 1,
              on_trial: Callable[[list[dict[str, Any]]], None] | None = None,
              skip: Iterable[tuple[float, int]] = (),
              scheduler: str | None = None) -> list[dict[str, Any]]:
    """Run every (ratio, trial) of ``cfg`` with ``selectors``; rows sorted by ratio, trial, selector.

    Parameters
    ----------
    workers : int
        1 runs the trials in this process; more run them as tasks on a Dask LocalCluster of
        that many single-threaded processes (:func:`emse3_cli.cluster.dask_client`). Results do
        not depend on it (seeding per trial, see the module docstring), only ``time_ms`` does.
    on_trial : callable, optional
        Called with the rows of each finished trial as they come in (any order). An exception
        it raises (an interrupt) cancels the trials not started.
    skip : (outlier_ratio, trial) pairs already done (``--resume``): not run, not returned
    scheduler : str, optional
        The address of an existing Dask cluster to run the trials on (``workers`` is then
        ignored); its workers need the same emse3.
    """
    done = {(float(r), int(k)) for r, k in skip}
    tasks = [(cfg, r, k, tuple(selectors)) for r in cfg.ratios for k in range(cfg.trials)
             if (float(r), k) not in done]
    rows: list[dict[str, Any]] = []
    if workers <= 1 and scheduler is None:
        for t in tasks:
            out = _trial_task(t)
            rows.extend(out)
            if on_trial:
                on_trial(out)
        return sort_rows(rows, selectors)
    from ..cluster import dask_client
    # the local workers are spawned here with single-threaded BLAS (dask_client has them
    # ignore SIGINT: the parent decides when to stop, at a trial boundary)
    with _single_threaded_children():
        ctx = dask_client(scheduler, None if scheduler else workers)
        client = ctx.__enter__()
    try:
        from distributed import as_completed
        futures = [client.submit(_dask_trial_task, t, pure=False) for t in tasks]
        try:
            for fut in as_completed(futures):
                out = fut.result()
                rows.extend(out)
                if on_trial:
                    on_trial(out)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        ctx.__exit__(None, None, None)
    return sort_rows(rows, selectors)


SUMMARY_COLUMNS = (
    "selector", "outlier_ratio", "n_trials", "trans_err_mean_pct", "rot_err_mean_pct",
    "trans_err_median_pct", "rot_err_median_pct", "failure_rate", "nees_mean", "nees_median",
    "nees_frac_below_95", "nees_n_finite", "time_ms_median", "time_ms_mean", "inlier_recall_mean",
    "inlier_precision_mean", "n_errors",
)


def _nanmean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _nanmedian(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else float("nan")


def summarize(rows: Iterable[dict[str, Any]], failure_pct: float = 10.0) -> list[dict[str, Any]]:
    """One row per (selector, outlier_ratio), columns :data:`SUMMARY_COLUMNS`.

    Means are over trials (the paper's eq. 21, 22 average); ``failure_rate`` is the share of
    trials with ``trans_err_pct > failure_pct``; ``nees_mean`` / ``nees_median`` over the
    trials with a finite NEES; ``nees_frac_below_95`` the share of *all* trials with NEES below
    :data:`CHI2_6_95` (a missing covariance counts as not below). Selectors keep their first
    appearance order, ratios ascend.
    """
    rows = list(rows)
    sel_order: dict[str, int] = {}
    for r in rows:
        sel_order.setdefault(r["selector"], len(sel_order))
    groups: dict[tuple[str, float], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["selector"], float(r["outlier_ratio"])), []).append(r)
    out = []
    for (sel, ratio) in sorted(groups, key=lambda k: (sel_order[k[0]], k[1])):
        g = groups[(sel, ratio)]
        col = lambda k: np.array([float(x[k]) for x in g], float)  # noqa: E731
        tr, rot, ne, ms = col("trans_err_pct"), col("rot_err_pct"), col("nees"), col("time_ms")
        n = len(g)
        out.append({
            "selector": sel, "outlier_ratio": ratio, "n_trials": n,
            "trans_err_mean_pct": _nanmean(tr), "rot_err_mean_pct": _nanmean(rot),
            "trans_err_median_pct": _nanmedian(tr), "rot_err_median_pct": _nanmedian(rot),
            "failure_rate": float(np.mean(~(tr <= failure_pct))),
            "nees_mean": _nanmean(ne), "nees_median": _nanmedian(ne),
            "nees_frac_below_95": float(np.mean(np.nan_to_num(ne, nan=np.inf) < CHI2_6_95)),
            "nees_n_finite": int(np.isfinite(ne).sum()),
            "time_ms_median": _nanmedian(ms), "time_ms_mean": _nanmean(ms),
            "inlier_recall_mean": _nanmean(col("inlier_recall")) if "inlier_recall" in g[0] else float("nan"),
            "inlier_precision_mean": (_nanmean(col("inlier_precision"))
                                      if "inlier_precision" in g[0] else float("nan")),
            "n_errors": int(sum(1 for x in g if x.get("error"))),
        })
    return out


TIMING_COLUMNS = ("sweep", "selector", "n_hypotheses", "n_landmarks", "trial", "select_ms",
                  "hypgen_ms", "total_ms")


def run_timing(cfg: SynthConfig, selectors: Sequence[str],
               on_point: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Fig. 3: selector time against the number of hypotheses and of landmarks, in this process.

    The hypotheses sweep uses ``cfg.timing.landmarks_fixed`` landmarks, the landmarks sweep
    ``cfg.hypotheses`` hypotheses; both at ``cfg.timing.outlier_ratio`` with the motion of trial
    ``cfg.timing.trial``. ``select_ms`` is the selector call alone (what the paper times);
    ``hypgen_ms`` the shared hypothesis generation; ``total_ms`` their sum.
    """
    tc = cfg.timing
    calib = cfg.camera.calib()
    T = true_motion(cfg.motion, min(tc.trial, cfg.trials - 1), cfg.trials)
    points = ([("hypotheses", h, tc.landmarks_fixed) for h in tc.hypotheses]
              + [("landmarks", cfg.hypotheses, n) for n in tc.landmarks])
    rows = []
    for sweep, n_h, n_l in points:
        for k in range(tc.trials):
            ss = trial_seed(cfg.seed, tc.outlier_ratio, k, n_h, n_l)
            s_data, s_hyp, s_sel = ss.spawn(3)
            data = generate_trial(calib, T, n_l, tc.outlier_ratio, np.random.default_rng(s_data),
                                  volume=cfg.volume, motion_cfg=cfg.motion,
                                  sigma_px=cfg.pixel_sigma_px, bias_correction=cfg.bias_correction)
            t0 = time.perf_counter()
            hyps = generate_hypotheses(data.landmarks, n_h, np.random.default_rng(s_hyp),
                                       k=cfg.sample_size)
            hyp_ms = 1e3 * (time.perf_counter() - t0)
            for name in selectors:
                rng = np.random.default_rng(s_sel)
                t0 = time.perf_counter()
                run_selector(name, Evidence(data.landmarks, hyps), config=cfg.select, prior=None,
                             rng=rng)
                ms = 1e3 * (time.perf_counter() - t0)
                rows.append({"sweep": sweep, "selector": name, "n_hypotheses": len(hyps),
                             "n_landmarks": n_l, "trial": k, "select_ms": ms, "hypgen_ms": hyp_ms,
                             "total_ms": ms + hyp_ms})
        if on_point:
            on_point()
    return rows
