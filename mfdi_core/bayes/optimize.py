"""Acquisition maximisation over the unit box [0, 1]^d: screening plus multi-start L-BFGS-B.

Strategy [A] (documented choice; mirrors the "one optimiser per level, then compare" practice of
mfpml/Huang, docs/mfbo.md §2.2, with a cheaper optimiser than DE):

1. **Screening**: evaluate the (vectorised) acquisition on ``n_random`` uniform points plus
   ``local`` points — Gaussian perturbations (σ = 0.02 and 0.1) around "anchors" such as the
   incumbent x** and the best sampled points, which matter in 7-D where EI is almost zero on
   most of the box.
2. **Polish** (default ``polish="local"``): from each of the ``n_polish`` best distinct
   screening points, ``rounds`` rounds of vectorised local random search — 64 Gaussian
   perturbations with σ = 0.05·0.3^r, keep the best — i.e. one batch call per round instead of
   hundreds of scalar calls of a finite-difference gradient (the acquisition is cheap per point
   but expensive per Python call). ``polish="lbfgsb"`` runs bounded L-BFGS-B (finite-difference
   gradient) on −log(acq) instead, at most ``maxiter`` iterations.
3. Return the best point seen (screening or polish) and its value.

Used for EI/MFEI per level and for the outer maximisation of NM-MFEI.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import minimize

_FLOOR = 1e-300


def local_points(anchors: np.ndarray, n_per_anchor: int, rng: np.random.Generator,
                 scales: tuple[float, ...] = (0.02, 0.1)) -> np.ndarray:
    """Gaussian perturbations of each anchor, clipped to the unit box."""
    anchors = np.atleast_2d(anchors)
    if anchors.size == 0 or n_per_anchor <= 0:
        return np.empty((0, anchors.shape[1] if anchors.ndim == 2 else 0))
    out = []
    for s in scales:
        noise = rng.normal(0.0, s, size=(anchors.shape[0], n_per_anchor, anchors.shape[1]))
        out.append((anchors[:, None, :] + noise).reshape(-1, anchors.shape[1]))
    return np.clip(np.vstack(out), 0.0, 1.0)


def maximize(fn: Callable[[np.ndarray], np.ndarray], d: int, rng: np.random.Generator,
             n_random: int = 1000, extra: np.ndarray | None = None, n_polish: int = 3,
             maxiter: int = 30, polish: str = "local", rounds: int = 4, n_local: int = 64
             ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Maximise a batch function ``fn((B, d)) -> (B,)`` on [0, 1]^d.

    Returns ``(x_best, f_best, screen_x, screen_f)``; the screening set is returned so callers
    (NM-MFEI) can reuse the best candidates.
    """
    pts = [rng.random((n_random, d))]
    if extra is not None and np.size(extra):
        pts.append(np.clip(np.atleast_2d(extra), 0.0, 1.0))
    xs = np.vstack(pts)
    fs = np.asarray(fn(xs), float)
    x, f = polish_from(fn, xs, fs, rng, n_polish=n_polish, maxiter=maxiter, polish=polish,
                       rounds=rounds, n_local=n_local)
    return x, f, xs, np.where(np.isfinite(fs), fs, -np.inf)


def polish_from(fn: Callable[[np.ndarray], np.ndarray], xs: np.ndarray, fs: np.ndarray,
                rng: np.random.Generator, n_polish: int = 3, maxiter: int = 30,
                polish: str = "local", rounds: int = 4, n_local: int = 64
                ) -> tuple[np.ndarray, float]:
    """Steps 2–3 of :func:`maximize` on an already evaluated screening set ``(xs, fs)``.

    Lets several acquisitions that share one posterior evaluation of the screening set (MFEI
    at every level) polish their own optimum without re-evaluating it.
    """
    d = xs.shape[1]
    fs = np.where(np.isfinite(fs), np.asarray(fs, float), -np.inf)
    order = np.argsort(-fs)
    best_x, best_f = xs[order[0]].copy(), float(fs[order[0]])
    starts: list[np.ndarray] = []
    start_f: list[float] = []
    for i in order:
        if len(starts) >= n_polish:
            break
        if all(np.max(np.abs(xs[i] - s)) > 1e-3 for s in starts):
            starts.append(xs[i])
            start_f.append(float(fs[i]))

    def neg_log(x: np.ndarray) -> float:
        v = float(fn(np.clip(x, 0.0, 1.0)[None, :])[0])
        return -np.log(max(v, _FLOOR)) if np.isfinite(v) else 1e300

    if polish == "local":
        for x0, f0 in zip(starts, start_f, strict=True):
            xc, fc = x0.copy(), f0
            for r in range(rounds):
                cand = np.clip(xc + rng.normal(0.0, 0.05 * 0.3**r, size=(n_local, d)), 0.0, 1.0)
                fv = np.asarray(fn(cand), float)
                fv = np.where(np.isfinite(fv), fv, -np.inf)
                j = int(np.argmax(fv))
                if fv[j] > fc:
                    xc, fc = cand[j], float(fv[j])
            if fc > best_f:
                best_x, best_f = xc, fc
    elif polish == "lbfgsb" and maxiter > 0:
        for x0 in starts:
            if not best_f > 0:
                break
            try:
                res = minimize(neg_log, x0, method="L-BFGS-B", bounds=[(0.0, 1.0)] * d,
                               options={"maxiter": maxiter, "eps": 1e-7})
            except (ValueError, FloatingPointError, np.linalg.LinAlgError):
                continue
            x = np.clip(res.x, 0.0, 1.0)
            f = float(fn(x[None, :])[0])
            if np.isfinite(f) and f > best_f:
                best_x, best_f = x, f
    return best_x, best_f


def polish_levels(fn_all: Callable[[np.ndarray], np.ndarray], xs: np.ndarray, fs_all: np.ndarray,
                  rng: np.random.Generator, n_polish: int = 2, rounds: int = 4, n_local: int = 64
                  ) -> list[tuple[np.ndarray, float]]:
    """The local polish of :func:`polish_from` for L acquisitions evaluated together.

    ``fn_all((B, d)) -> (L, B)`` returns every level's acquisition from one posterior
    evaluation (MFEI); ``fs_all`` ``(L, m)`` are its values on the screening set ``xs``. Each of
    the ``n_polish`` best distinct screening points of every level runs the same local random
    search as ``polish="local"`` (σ = 0.05·0.3^r), but all starts of one round are evaluated in
    one batch call. Returns the best point and value per level (screening included).
    """
    fs_all = np.where(np.isfinite(fs_all), np.asarray(fs_all, float), -np.inf)
    n_levels, d = fs_all.shape[0], xs.shape[1]
    best: list[tuple[np.ndarray, float]] = []
    starts: list[list] = []            # [level, x, f]
    for lv in range(n_levels):
        order = np.argsort(-fs_all[lv])
        best.append((xs[order[0]].copy(), float(fs_all[lv, order[0]])))
        chosen: list[np.ndarray] = []
        for i in order:
            if len(chosen) >= n_polish:
                break
            if all(np.max(np.abs(xs[i] - c)) > 1e-3 for c in chosen):
                chosen.append(xs[i])
                starts.append([lv, xs[i].copy(), float(fs_all[lv, i])])
    if not starts:
        return best
    for r in range(rounds):
        cand = np.vstack([np.clip(st[1] + rng.normal(0.0, 0.05 * 0.3**r, size=(n_local, d)),
                                  0.0, 1.0) for st in starts])
        vals = np.asarray(fn_all(cand), float)
        vals = np.where(np.isfinite(vals), vals, -np.inf)
        for k, st in enumerate(starts):
            v = vals[st[0], k * n_local:(k + 1) * n_local]
            j = int(np.argmax(v))
            if v[j] > st[2]:
                st[1], st[2] = cand[k * n_local + j].copy(), float(v[j])
    for lv, x, f in starts:
        if f > best[lv][1]:
            best[lv] = (x, f)
    return best
