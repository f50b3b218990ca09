"""The fault vector k ∈ [0, 1]^7 and its mapping to physical parameters — the one home.

Contract (docs/models.md §1, docs/contracts.md §1): order and meaning are
fixed, k = 0 is the nominal actuator, k = 1 full failure, and the same mapping feeds the HF and
the LF model. The mapping is the project's [A] linear, monotone law with physically bounded end
points (the paper's exact mapping is not available):

==================  =======================================  ===============================
k                   physical quantity                        law
==================  =======================================  ===============================
k1 friction         static / dynamic friction FS, FD         FS = FS0 (1 + a_f k1), same FD [A]
k2 backlash         total output-side free play BL           BL = BL0 + k2 (BLmax − BL0) [A]
k3, k4, k5          shorted-turn fraction of phase A, B, C   N_j = Nmax k_j [A]
k6 eccentricity     eccentricity ζ (fraction of air gap)     ζ = ζmax k6 [A]
k7 ecc. phase       eccentricity phase φ                     φ = 2π k7 (angular) [A]
==================  =======================================  ===============================

with a_f, BL0, BLmax, Nmax, ζmax from :class:`~mfdi_core.ema.params.EMAParameters` (§2:
9, 0.2 mrad, 5 mrad, 0.5, 0.5). The shorted turns act on phase j through the turn-count
scaling [R] (§3.3): R_j = R0 (1 − N_j), L_j = L0 (1 − N_j)², k_e,j = k_e0 (1 − N_j); the
eccentricity through ε_j(θm) = 1 + ζ cos(θm − φ + ψ_j) (option E2, [R/A]), evaluated inside the
compiled kernels.

:data:`FAULT_SIGNATURES` documents, per fault, the measured direction of its effect on the
monitored current I and the minimum effect a single fault of 0.5 must produce on the default
manoeuvre (pinned by ``tests/core/test_ema.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from mfdi_core.ema.params import EMAParameters

#: Names of the fault vector components, in contract order.
FAULT_NAMES: tuple[str, ...] = (
    "friction",
    "backlash",
    "short_circuit_a",
    "short_circuit_b",
    "short_circuit_c",
    "eccentricity",
    "eccentricity_phase",
)
#: Length of the fault vector.
N_FAULTS: int = 7

FAULT_SIGNATURES: dict[str, dict[str, object]] = {
    # measured (HF, dt 1 µs, commit of MODEL_VERSION ema-1): ΔI_rms 0.88 A, mean|I| 1.91→2.15 A
    "friction": {"metric": "mean_abs", "direction": +1, "min_rms_change_a": 0.5,
                 "why": "more dry friction torque must be supplied by the motor: mean |I| grows"},
    # measured ΔI_rms 0.17 A (of the order of the HF–LF discrepancy, docs/models.md §7)
    "backlash": {"metric": "rms_change", "direction": +1, "min_rms_change_a": 0.10,
                 "why": "free play delays the output at each reversal: I departs from nominal"},
    # measured ΔI_rms 0.72 / 0.85 / 0.79 A, mean|I| 1.91→2.04 A
    "short_circuit_a": {"metric": "mean_abs", "direction": +1, "min_rms_change_a": 0.4,
                        "why": "k_e of the shorted phase drops: more current per unit torque"},
    "short_circuit_b": {"metric": "mean_abs", "direction": +1, "min_rms_change_a": 0.4,
                        "why": "k_e of the shorted phase drops: more current per unit torque"},
    "short_circuit_c": {"metric": "mean_abs", "direction": +1, "min_rms_change_a": 0.4,
                        "why": "k_e of the shorted phase drops: more current per unit torque"},
    # measured ΔI_rms 0.18 A
    "eccentricity": {"metric": "rms_change", "direction": +1, "min_rms_change_a": 0.10,
                     "why": "once-per-revolution modulation of k_j changes I along the rotation"},
    # measured ΔI_rms 0.29 A between k7 = 0 and 0.5 at k6 = 0.5; exactly 0 when k6 = 0
    "eccentricity_phase": {"metric": "rms_change", "direction": +1, "min_rms_change_a": 0.15,
                           "why": "moves the once-per-revolution modulation (only when k6 > 0)"},
}
"""Per-fault documented signature. ``metric``: ``mean_abs`` — mean |I| over the manoeuvre
grows (direction +1); ``rms_change`` — I departs from the reference run by at least
``min_rms_change_a`` RMS (reference: nominal, or k6 = 0.5, k7 = 0 for the phase). Each single
fault is evaluated at 0.5 (k7 with k6 = 0.5) on the default manoeuvre, HF model."""


def _as_float_array(k: object, what: str) -> np.ndarray:
    try:
        arr = np.asarray(k, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be numeric, got {k!r}") from exc
    return arr


def _check_range(arr: np.ndarray, what: str) -> None:
    """Raise ValueError naming the first offending component of ``arr`` (..., 7)."""
    bad = ~np.isfinite(arr) | (arr < 0.0) | (arr > 1.0)
    if bad.any():
        idx = np.argwhere(bad)[0]
        j = int(idx[-1])
        where = f"{what}[{', '.join(str(int(i)) for i in idx)}]"
        raise ValueError(
            f"{where} (k{j + 1} '{FAULT_NAMES[j]}') = {arr[tuple(idx)]!r} is outside the allowed "
            f"range [0, 1] (finite values only)")


def validate_fault_vector(k: object) -> np.ndarray:
    """Return ``k`` as a fresh float64 array of shape (7,), or raise ValueError.

    The error names the offending field (index and fault name) and the allowed range [0, 1].
    """
    arr = _as_float_array(k, "fault vector k")
    if arr.ndim != 1 or arr.shape[0] != N_FAULTS:
        raise ValueError(f"fault vector k must have length {N_FAULTS} {FAULT_NAMES}, "
                         f"got shape {arr.shape}")
    _check_range(arr, "k")
    return arr.copy()


def validate_fault_batch(K: object) -> np.ndarray:
    """Return ``K`` as a float64 array of shape (n, 7), n ≥ 1, or raise ValueError."""
    arr = _as_float_array(K, "fault batch K")
    if arr.ndim != 2 or arr.shape[1] != N_FAULTS or arr.shape[0] < 1:
        raise ValueError(f"fault batch K must have shape (n >= 1, {N_FAULTS}), got {arr.shape}")
    _check_range(arr, "K")
    return arr.copy()


def parse_fault_vector(text: str) -> np.ndarray:
    """Parse ``"0.3,0,0,0,0,0,0"`` (comma and/or space separated) into a validated k."""
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = [float(p) for p in parts]
    except ValueError as exc:
        raise ValueError(f"fault vector k: cannot parse {text!r} as {N_FAULTS} numbers") from exc
    return validate_fault_vector(values)


@dataclass(frozen=True)
class FaultedPhysics:
    """Physical parameters of one actuator with fault vector ``k`` (§1 mapping).

    Per-phase arrays are ordered A, B, C.
    """

    r: np.ndarray        #: phase resistance R_j [Ω] = R0 (1 − N_j)  [R]
    ind: np.ndarray      #: phase inductance L_j [H] = L0 (1 − N_j)²  [R]
    ke: np.ndarray       #: flat-top coupling k_e,j [V·s/rad] = k_e0 (1 − N_j)  [R]
    zeta: float          #: eccentricity ζ = ζmax k6 [-]  [A]
    phi: float           #: eccentricity phase φ = 2π k7 [rad]  [A]
    fs: float            #: static friction FS = FS0 (1 + a_f k1) [N·m]  [A]
    fd: float            #: dynamic friction FD = FD0 (1 + a_f k1) [N·m]  [A]
    backlash: float      #: total backlash BL = BL0 + k2 (BLmax − BL0) [rad]  [A]

    def as_vector(self) -> np.ndarray:
        """Flat float64 vector in the order the compiled kernels read (see kernels.py)."""
        return np.concatenate([self.r, self.ind, self.ke,
                               [self.zeta, self.phi, self.fs, self.fd, self.backlash]])


def physical_parameters(k: object, params: EMAParameters) -> FaultedPhysics:
    """Map a fault vector to physical parameters (docs/models.md §1, a contract; used by HF and LF).

    With k = 0 every value equals its nominal parameter exactly (factors are exactly 1, the
    additive terms exactly 0).
    """
    kk = validate_fault_vector(k)
    n_short = params.n_short_max * kk[2:5]                      # N_j = Nmax k_{3,4,5}
    turns = 1.0 - n_short
    friction_factor = 1.0 + params.friction_gain * kk[0]        # 1 + a_f k1
    return FaultedPhysics(
        r=params.r0 * turns,
        ind=params.l0 * turns * turns,
        ke=params.ke0 * turns,
        zeta=float(params.ecc_max * kk[5]),
        phi=float(2.0 * math.pi * kk[6]),
        fs=float(params.fs0 * friction_factor),
        fd=float(params.fd0 * friction_factor),
        backlash=float(params.backlash0 + kk[1] * (params.backlash_max - params.backlash0)),
    )
