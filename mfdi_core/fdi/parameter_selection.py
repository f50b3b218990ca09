"""Which of a unit's parameters the healthy current can tell apart (Cramér–Rao selection).

J = ∂μ/∂θ of every candidate at θ = 0, Fisher information F = Jᵀ Σ⁻¹ J with the J-noise
correction (:func:`~mfdi_core.fdi.identifiability.fisher_information`), Cramér–Rao sd of θ_i
sqrt((F⁻¹)_ii) and correlations C_ij = (F⁻¹)_ij / (sd_i sd_j) (:func:`crlb_correlation`).
Backward elimination (:func:`select_identifiable`): while some kept θ_i has sd > ``max_rel_sd``
or |C_ij| > ``max_corr``, drop the one of largest sd (of the most correlated pair, if that is
the reason) and recompute on the rest. The dropped parameters stay nominal.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.fdi.fit_covariance import inverse_information
from mfdi_core.fdi.identifiability import fisher_information

#: Selection thresholds [A]: relative Cramér–Rao sd (with the M manoeuvres of the data) and
#: correlation above which a parameter is not told apart from the others. Measured on a
#: synthetic unit (4 manoeuvres, I only, 15 candidates): at 2 % / 0.95, 10 were kept and the
#: fit wandered along the ill-conditioned directions (cu +50 %, χ²/ν 2.0 after 6 iterations);
#: at 0.5 % / 0.9, 4 were kept and χ²/ν reached 0.85. A tolerance of several percent is only
#: worth calibrating if the data pin it to a fraction of a percent.
MAX_REL_SD = 0.005
MAX_CORR = 0.9

@dataclass
class Selection:
    """Outcome of :func:`select_identifiable`: kept and dropped parameters with the reasons."""

    candidates: tuple[str, ...]
    kept: tuple[str, ...]
    dropped: dict[str, str]
    rel_sd_all: dict[str, float]
    rel_sd_kept: dict[str, float]
    corr_kept: np.ndarray
    max_rel_sd: float
    max_corr: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON."""
        return {"candidates": list(self.candidates), "kept": list(self.kept),
                "dropped": dict(self.dropped), "rel_crlb_sd_all": self.rel_sd_all,
                "rel_crlb_sd_kept": self.rel_sd_kept,
                "corr_kept": np.round(self.corr_kept, 4).tolist(),
                "max_rel_sd": self.max_rel_sd, "max_corr": self.max_corr}


def crlb_correlation(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cramér–Rao sd sqrt((F⁻¹)_ii) and correlations (F⁻¹)_ij / (sd_i sd_j) (1 where a
    direction is unreached)."""
    cov = inverse_information(F)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    corr = np.where(np.isfinite(corr), corr, 1.0)
    return sd, corr


def select_identifiable(J: np.ndarray, sd: np.ndarray, names: Sequence[str], *,
                        jacobian_noise: np.ndarray | None = None,
                        max_rel_sd: float = MAX_REL_SD, max_corr: float = MAX_CORR
                        ) -> Selection:
    """Backward elimination on the Cramér–Rao sd and correlations of θ (module doc, step 1).

    ``J`` (n × p) is ∂μ/∂θ, ``sd`` the per-value noise of the data the fit will see (so the
    bound includes the M manoeuvres), ``jacobian_noise`` the per-value variance of J's columns.
    """
    names = tuple(names)
    JJ = np.asarray(J, float)
    jv = None if jacobian_noise is None else np.asarray(jacobian_noise, float)
    keep = list(range(len(names)))
    dropped: dict[str, str] = {}

    def bound(idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        F = fisher_information(JJ[:, idx], sd, None if jv is None else jv[:, idx])
        return crlb_correlation(F)

    sd_all, _ = bound(keep)
    while keep:
        s, corr = bound(keep)
        off = np.abs(corr - np.eye(len(keep)))
        worst = int(np.argmax(s))
        if s[worst] > max_rel_sd:
            dropped[names[keep[worst]]] = (f"relative Cramér–Rao sd {s[worst]:.3g} > "
                                           f"{max_rel_sd:g} with the others kept")
        elif len(keep) > 1 and off.max() > max_corr:
            i, j = np.unravel_index(int(np.argmax(off)), off.shape)
            worst = int(i if s[i] >= s[j] else j)
            other = int(j if worst == i else i)
            dropped[names[keep[worst]]] = (f"correlation {corr[i, j]:+.3f} with "
                                           f"{names[keep[other]]} (|C| > {max_corr:g})")
        else:
            break
        keep.pop(worst)
    s, corr = bound(keep) if keep else (np.zeros(0), np.zeros((0, 0)))
    return Selection(candidates=names, kept=tuple(names[i] for i in keep), dropped=dropped,
                     rel_sd_all={n: float(v) for n, v in zip(names, sd_all, strict=True)},
                     rel_sd_kept={names[i]: float(v) for i, v in zip(keep, s, strict=True)},
                     corr_kept=corr, max_rel_sd=float(max_rel_sd), max_corr=float(max_corr))


