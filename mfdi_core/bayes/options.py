"""The tuning knobs of :class:`~mfdi_core.bayes.loop.MFBO`, grouped by what they tune.

* :class:`SurrogateOptions` — the AR1 Gaussian-process surrogate: observation noise, an output
  transform, and the refit schedule of its hyperparameters (docs/mfbo.md §3.6 items 5–6);
* :class:`SearchOptions` — the acquisition search: batch size, screening and polish sizes,
  the NM-MFEI quadrature and candidate sets, the α2 floor (docs/mfbo.md §1.2, §2.2);
* :class:`StopOptions` — the stop rules other than the budget (docs/mfbo.md §1.3).

``MFBO`` also accepts every field as a flat keyword (``MFBO(..., q=2, acq_tol=1e-3)``), the
form all existing callers use; :func:`route_keywords` sorts such keywords into the groups.
Defaults are the loop's documented choices [A].
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SurrogateOptions:
    """The surrogate GP and when its hyperparameters θ are re-estimated.

    ``noise_std``: known observation-noise std per level (original units, a scalar broadcasts);
    ``fit_noise``: estimate it by MLE instead; ``y_transform``: a monotone map applied to the
    observed values before modelling (the model is then noise-free in its units);
    ``refit_growth``: a warm refit once the data grew by this fraction (>= 0) since the last
    fit; ``restart_growth``: a full refit once N grew by this factor (>= 1).
    """

    noise_std: float | Sequence[float] = 0.0
    fit_noise: bool = False
    y_transform: Callable[[np.ndarray], np.ndarray] | None = None
    refit_growth: float = 0.1
    restart_growth: float = 2.0

    def __post_init__(self) -> None:
        if not (self.refit_growth >= 0 and self.restart_growth >= 1):
            raise ValueError("refit_growth must be >= 0 and restart_growth >= 1, got "
                             f"{self.refit_growth}, {self.restart_growth}")
        object.__setattr__(self, "fit_noise", bool(self.fit_noise))
        object.__setattr__(self, "refit_growth", float(self.refit_growth))
        object.__setattr__(self, "restart_growth", float(self.restart_growth))


@dataclass(frozen=True)
class SearchOptions:
    """Sizes of the acquisition search (module :mod:`mfdi_core.bayes.strategies`).

    ``q``: points per iteration (Kriging believer for q > 1); ``n_random``: uniform screening
    points (None: max(256, 64 d)); ``n_polish``, ``polish_rounds``, ``polish_points``: the
    local polish of the best screening points; ``n_carry``: best candidates per level carried
    to the next iteration; ``n_nodes``: Gauss–Hermite nodes of the NM-MFEI expectation;
    ``n_inner``: uniform points of the NM-MFEI inner candidate set, ``n_inner_top`` best MFEI
    screening points per level added to it; ``n_outer``: outer NM-MFEI candidates per level;
    ``alpha2_floor``: σ of α2 floored at this fraction of the output scale (0: Huang's formula).
    """

    q: int = 1
    n_random: int | None = None
    n_polish: int = 2
    n_nodes: int = 10
    n_inner: int = 128
    n_outer: int = 16
    n_inner_top: int = 32
    n_carry: int = 8
    polish_rounds: int = 3
    polish_points: int = 32
    alpha2_floor: float = 1e-2

    def __post_init__(self) -> None:
        if int(self.q) < 1:
            raise ValueError(f"q must be >= 1, got {self.q}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "alpha2_floor":
                object.__setattr__(self, f.name, float(value))
            elif value is not None:
                object.__setattr__(self, f.name, int(value))

    def screening_size(self, d: int) -> int:
        """Uniform screening points for a d-dimensional box."""
        return self.n_random if self.n_random is not None else max(256, 64 * d)


@dataclass(frozen=True)
class StopOptions:
    """Stop rules besides the budget: ``target`` (best f_L <= target), ``acq_tol``/``patience``
    (top-level EI below ``acq_tol`` times the observed range for ``patience`` iterations; 0
    disables), ``max_iter`` iterations, ``max_wall_s`` seconds of wall time."""

    target: float | None = None
    acq_tol: float = 0.0
    patience: int = 3
    max_iter: int | None = None
    max_wall_s: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "acq_tol", float(self.acq_tol))
        object.__setattr__(self, "patience", int(self.patience))


OPTION_GROUPS = (SurrogateOptions, SearchOptions, StopOptions)


def route_keywords(keywords: dict[str, Any], surrogate: SurrogateOptions | None = None,
                   search: SearchOptions | None = None, stop: StopOptions | None = None
                   ) -> tuple[SurrogateOptions, SearchOptions, StopOptions]:
    """Apply flat keywords (field names of the three groups) on top of the given groups.

    Raises ``TypeError`` naming the keyword that belongs to no group, as a function call with
    an unknown keyword does.
    """
    groups = [surrogate or SurrogateOptions(), search or SearchOptions(), stop or StopOptions()]
    owner = {f.name: i for i, cls in enumerate(OPTION_GROUPS) for f in fields(cls)}
    per_group: list[dict[str, Any]] = [{}, {}, {}]
    for name, value in keywords.items():
        if name not in owner:
            raise TypeError(f"MFBO() got an unexpected keyword argument {name!r}")
        per_group[owner[name]][name] = value
    out = [replace(g, **kw) if kw else g for g, kw in zip(groups, per_group, strict=True)]
    return out[0], out[1], out[2]
