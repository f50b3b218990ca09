"""First compression stage: DMD over the fault-snapshot matrix (own numpy implementation).

This module *is* the paper's algorithm (Di Fiore, Berri, Mainini, §III.A.1), written for the
project rather than wrapped from a library; PyDMD is used only as a test-time oracle.

Notation (``docs/compression.md`` §4.1): ``Y ∈ R^{n_e × n_s}`` holds one HF signal per fault
condition ``k_j`` in its columns, ``x ∈ R^{n_e}`` is the common sample grid.

1. *Rank by cumulative energy.* With the thin SVD ``Y_c = U S Vᵀ`` (``Y_c = Y − ȳ 1ᵀ`` when
   centred, ``ȳ = 0`` otherwise) the retained fraction of information with ``r`` modes is

   ``E_r = Σ_{i≤r} s_i² / Σ_i s_i²``                                        (paper, §III.A.1)

   and ``n_w = min{r : E_r ≥ energy}``, clipped to ``[1, n_s − 1]`` (a DMD over ``n_s`` snapshots
   has ``n_s − 1`` pairs).
2. *Operator.* With ``X0 = Y_c[:, :-1]``, ``X1 = Y_c[:, 1:]`` and the rank-``n_w`` SVD
   ``X0 ≈ U_r S_r V_rᵀ`` (``B = U_r`` in the paper), the projected snapshot matrices are
   ``B* X0 = S_r V_rᵀ``, ``B* X1`` and the informative matrix of eq. (4),

   ``A = (B* X1)(B* X0)⁺ = U_rᵀ X1 V_r S_r⁻¹``                               (eqs. 3–4)

3. *Modes.* ``A W = W Λ``; projected modes ``Φ = U_r W`` (the paper's lifting by ``B``; PyDMD
   ``exact=False``) or exact modes ``Φ = X1 V_r S_r⁻¹ W`` (Tu et al. 2014; PyDMD ``exact=True``).
4. *Real features* [A] (``docs/compression.md`` §3.5): a real ``A`` has real eigenvalues and
   conjugate pairs; a pair contributes ``[Re φ, Im φ]`` of its member with ``Im λ > 0`` and a
   real eigenvalue ``Re φ``, so exactly ``n_w`` real columns span the same real subspace.
   Groups are ordered by decreasing amplitude ``|b|``, ``b = Φ⁺ y_1`` (first snapshot), and
   each mode's phase/sign is fixed so its largest-modulus entry is real positive: the result
   is deterministic.

DMD across a Latin hypercube of faults has no dynamical meaning (``docs/compression.md`` §3):
eigenvalues depend on the column order, which therefore is fixed and stored (the database
order). ``basis='pod'`` (``V = U[:, :n_w]``) is offered as the ablation
``docs/compression.md`` recommends.

Sources: Schmid, J. Fluid Mech. 656 (2010); Tu et al., J. Comput. Dyn. 1(2) (2014); Di Fiore,
Berri, Mainini (seed paper) eqs. (2)–(4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

#: Default cumulative-energy threshold for the rank n_w [A]: the paper gives no value; 0.95 keeps
#: the coherent fault modes of the HF current and drops the switching-ripple tail (see encoder).
DEFAULT_ENERGY = 0.95

BASES = ("dmd", "pod")
DMD_KINDS = ("projected", "exact")
CENTRES = ("mean", "none")


def thin_svd(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD ``Y = U diag(s) Vt`` (LAPACK ``gesdd``, falling back to ``gesvd``)."""
    try:
        return scipy.linalg.svd(Y, full_matrices=False, lapack_driver="gesdd")
    except np.linalg.LinAlgError:  # pragma: no cover - gesdd convergence failure is rare
        return scipy.linalg.svd(Y, full_matrices=False, lapack_driver="gesvd")


def cumulative_energy(s: np.ndarray) -> np.ndarray:
    """``E_r = Σ_{i≤r} s_i² / Σ s_i²`` for r = 1..len(s) (paper §III.A.1)."""
    s2 = np.asarray(s, dtype=float) ** 2
    total = s2.sum()
    if not np.isfinite(total) or total <= 0.0:
        raise ValueError("cumulative_energy: the snapshot matrix has zero (or non-finite) energy; "
                         "all signals are identical after centring")
    return np.cumsum(s2) / total


def energy_rank(s: np.ndarray, energy: float = DEFAULT_ENERGY, max_rank: int | None = None) -> int:
    """Smallest ``r`` with ``E_r ≥ energy``, clipped to ``[1, max_rank]``.

    A tiny relative tolerance (1e-12) absorbs round-off when ``E_r`` equals the threshold exactly.
    """
    if not 0.0 < energy <= 1.0:
        raise ValueError(f"energy threshold must be in (0, 1], got {energy}")
    E = cumulative_energy(s)
    r = int(np.searchsorted(E, energy - 1e-12, side="left")) + 1
    r = min(r, len(E))
    if max_rank is not None:
        r = min(r, int(max_rank))
    return max(1, r)


@dataclass(frozen=True)
class DMDResult:
    """Outcome of :func:`dmd` (all arrays are new, C-contiguous)."""

    eigenvalues: np.ndarray   #: Λ, complex (n_w,), in the order of ``modes``
    modes: np.ndarray         #: Φ, complex (n_e, n_w), columns normalised as in the module doc
    amplitudes: np.ndarray    #: b = Φ⁺ y_1, complex (n_w,)
    atilde: np.ndarray        #: the reduced operator A (n_w, n_w)
    singular_values: np.ndarray  #: singular values of X0 (all)


def dmd(Y: np.ndarray, rank: int, exact: bool = False) -> DMDResult:
    """DMD of the snapshot sequence ``Y[:, 0], …, Y[:, n_s−1]`` truncated to ``rank``.

    ``A = U_rᵀ X1 V_r S_r⁻¹`` (eq. 4); modes ``U_r W`` (projected) or ``X1 V_r S_r⁻¹ W`` (exact).
    Eigenpairs are returned in decreasing order of ``|b|``; each mode is normalised to unit norm
    with its largest-modulus entry real and positive.
    """
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[1] < 3:
        raise ValueError(f"dmd needs a 2-D snapshot matrix with at least 3 columns, got {Y.shape}")
    X0, X1 = Y[:, :-1], Y[:, 1:]
    U, s, Vt = thin_svd(X0)
    if not 1 <= rank <= len(s):
        raise ValueError(f"dmd rank must be in [1, {len(s)}] (n_s - 1 snapshot pairs), got {rank}")
    if s[rank - 1] <= s[0] * np.finfo(float).eps * max(X0.shape):
        raise ValueError(f"dmd rank {rank} exceeds the numerical rank of the snapshot matrix "
                         f"(singular value {s[rank - 1]:.3g}); lower the energy threshold")
    Ur, sr, Vr = U[:, :rank], s[:rank], Vt[:rank].T
    X1V_Sinv = (X1 @ Vr) / sr
    atilde = Ur.T @ X1V_Sinv
    lam, W = np.linalg.eig(atilde)
    phi = (X1V_Sinv @ W) if exact else (Ur @ W)
    phi = phi.astype(complex)
    # unit norm, largest-modulus entry real positive (removes eig's arbitrary phase)
    phi /= np.linalg.norm(phi, axis=0)
    pivot = np.abs(phi).argmax(axis=0)
    ph = phi[pivot, np.arange(phi.shape[1])]
    phi *= (np.abs(ph) / ph)[None, :]
    b = np.linalg.lstsq(phi, Y[:, 0].astype(complex), rcond=None)[0]
    order = np.lexsort((-lam.imag, -np.round(np.abs(b), 12)))
    return DMDResult(eigenvalues=np.ascontiguousarray(lam[order]),
                     modes=np.ascontiguousarray(phi[:, order]),
                     amplitudes=np.ascontiguousarray(b[order]),
                     atilde=atilde, singular_values=s)


def real_features(res: DMDResult, tol: float = 1e-10) -> np.ndarray:
    """Real feature columns (n_e, n_w) of a DMD: ``[Re φ, Im φ]`` per conjugate pair, ``Re φ``
    per real eigenvalue, in the order of :attr:`DMDResult.modes` (``docs/compression.md``
    §3.5) [A]."""
    lam, phi = res.eigenvalues, res.modes
    scale = max(1.0, float(np.abs(lam).max()))
    cols: list[np.ndarray] = []
    for j in range(len(lam)):
        im = lam[j].imag
        if abs(im) <= tol * scale:
            cols.append(phi[:, j].real)
        elif im > 0:
            cols.extend([phi[:, j].real, phi[:, j].imag])
        # im < 0: the conjugate partner (im > 0) contributes both columns
    V = np.column_stack(cols) if cols else np.zeros((phi.shape[0], 0))
    if V.shape[1] != len(lam):  # unpaired complex eigenvalue: only from a non-real operator
        raise ValueError(f"dmd: {len(lam)} eigenvalues gave {V.shape[1]} real features "
                         "(unpaired complex eigenvalue)")
    # deterministic sign: largest-|.| entry positive
    piv = np.abs(V).argmax(axis=0)
    V = V * np.sign(V[piv, np.arange(V.shape[1])])[None, :]
    return np.ascontiguousarray(V)


@dataclass(frozen=True)
class ModalBasis:
    """The first stage's output: feature columns V (n_e, n_w) and the energy bookkeeping."""

    features: np.ndarray        #: V, real (n_e, n_w): DMD real features or POD modes
    n_w: int                    #: number of modes retained
    energy: np.ndarray          #: cumulative energy E_r of the centred snapshots, r = 1..n_s
    singular_values: np.ndarray  #: s of Y_c
    U: np.ndarray               #: left singular vectors of Y_c (n_e, n_s)
    mean: np.ndarray            #: ȳ (zeros if not centred)
    eigenvalues: np.ndarray | None  #: DMD eigenvalues (None for POD)


def modal_basis(Y: np.ndarray, *, energy: float = DEFAULT_ENERGY, basis: str = "dmd",
                dmd_kind: str = "projected", center: str = "mean",
                rank: int | None = None) -> ModalBasis:
    """Stage 1 of the compression: energy rank ``n_w`` then DMD (or POD) feature columns.

    ``rank`` overrides the energy rule (must not exceed ``n_s − 1``).
    """
    if basis not in BASES:
        raise ValueError(f"basis must be one of {BASES}, got {basis!r}")
    if dmd_kind not in DMD_KINDS:
        raise ValueError(f"dmd must be one of {DMD_KINDS}, got {dmd_kind!r}")
    if center not in CENTRES:
        raise ValueError(f"center must be one of {CENTRES}, got {center!r}")
    Y = np.asarray(Y, dtype=float)
    n_e, n_s = Y.shape
    mean = Y.mean(axis=1) if center == "mean" else np.zeros(n_e)
    Yc = Y - mean[:, None]
    U, s, _ = thin_svd(Yc)
    E = cumulative_energy(s)
    max_rank = n_s - 1
    if rank is None:
        n_w = energy_rank(s, energy, max_rank=max_rank)
    else:
        if not 1 <= int(rank) <= max_rank:
            raise ValueError(f"rank {rank} needs at least {int(rank) + 1} snapshots "
                             f"(fewer samples than modes: n_s = {n_s})")
        n_w = int(rank)
    if basis == "pod":
        V = U[:, :n_w].copy()
        piv = np.abs(V).argmax(axis=0)
        V *= np.sign(V[piv, np.arange(n_w)])[None, :]
        lam = None
    else:
        res = dmd(Yc, n_w, exact=(dmd_kind == "exact"))
        V = real_features(res)
        lam = res.eigenvalues
    return ModalBasis(features=V, n_w=n_w, energy=E, singular_values=s, U=U, mean=mean,
                      eigenvalues=lam)
