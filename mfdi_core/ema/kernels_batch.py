"""Batched HF kernel: ``LANES`` runs in lock step, one SIMD lane each (numba, ``cache=True``).

The lanes share the parameters ``p``, the manoeuvre ``cmd`` and the step; each has its own
faulted physics (fault vector k) and initial state (switching realisation). Every state
variable of every lane lives in one flat array at ``row + lane`` (rows are multiples of
``LANES``, so every offset is a compile-time constant), and every data-dependent branch of
:func:`mfdi_core.ema.kernels.hf_kernel` is written as a select, so that the compiler turns
each loop over the lanes into vector instructions (``LANES`` = 8 doubles fill one AVX-512
register). Branches on values shared by all lanes (Hall observer on or off, diagnostics asked
for) stay branches around whole lane loops.

Same equations, same arithmetic, same order of operations as the scalar kernel, so each lane
equals the scalar run of its k and realisation (docs/models.md §3 and Appendix A; the
equations and their provenance are on :func:`mfdi_core.ema.kernels.hf_kernel`).

The constants unpacked from ``p``, the eccentricity factors and the rotation of (cos, sin) are
the scalar kernel's own helpers (:mod:`mfdi_core.ema.kernels`, inlined). numba's on-disk cache
of a function is keyed by the content of its own file only, not by the helpers it compiles in
from another file; so this file carries :data:`SHARED_HELPERS_DIGEST`, a digest of those helpers'
source, and importing it fails while the digest is out of date: an edit of a helper then has to
change this file as well, which recompiles this kernel instead of loading a stale cache.
"""
from __future__ import annotations

import hashlib
import inspect
import math

import numpy as np
from numba import njit

from mfdi_core.ema.kernels import (
    comparator_steps,
    eccentricity_factors,
    hf_constants,
    ku_jinv,
    loop_constants,
    rotate,
)

#: The numba functions of kernels.py compiled into :func:`hf_kernel_batch`.
SHARED_HELPERS = (loop_constants, hf_constants, ku_jinv, comparator_steps,
                  eccentricity_factors, rotate)
#: First 16 hex digits of the sha256 of their source (see :func:`shared_helpers_digest`).
SHARED_HELPERS_DIGEST = "33a413be4cb1cba3"


def shared_helpers_digest() -> str:
    """sha256 (16 hex digits) of the source of :data:`SHARED_HELPERS`, in that order."""
    src = "".join(inspect.getsource(fn.py_func) for fn in SHARED_HELPERS)
    return hashlib.sha256(src.encode()).hexdigest()[:16]


def check_shared_helpers(expected: str = SHARED_HELPERS_DIGEST) -> None:
    """Raise RuntimeError when the shared helpers' source no longer matches ``expected``.

    Without the source (a build that ships bytecode only) there is nothing to compare: no check.
    """
    try:
        actual = shared_helpers_digest()
    except OSError:
        return
    if actual != expected:
        raise RuntimeError(
            f"the numba helpers that mfdi_core/ema/kernels_batch.py compiles in from "
            f"kernels.py changed (source digest {actual}, this file records {expected}); set "
            f"SHARED_HELPERS_DIGEST = \"{actual}\" in kernels_batch.py so that the batched "
            f"kernel is recompiled instead of loaded from a stale cache")


check_shared_helpers()

#: Runs per batch kernel call (8 doubles = one AVX-512 vector; more lanes add nothing).
LANES = 8

TWO_PI = 2.0 * math.pi
SIXTH = math.pi / 6.0
INV_SIXTH = 6.0 / math.pi
RAD2DEG = 180.0 / math.pi
PSI_B = -2.0 * math.pi / 3.0
PSI_C = 2.0 * math.pi / 3.0
COS_PSI_B = math.cos(PSI_B)
SIN_PSI_B = math.sin(PSI_B)
COS_PSI_C = math.cos(PSI_C)
SIN_PSI_C = math.sin(PSI_C)
HALL_SECTOR = math.pi / 3.0

# --- rows of the state array (offsets in units of LANES) --------------------------------
(_IA, _IB, _IC, _SA, _SB, _SC, _THM, _WM, _THU, _WU, _AL, _Q, _LVDT, _XF, _ITH, _IW, _REV,
 _REVOFF, _CA, _SN, _IREFP, _WHALL, _HK, _TEDGE, _THHAT, _THLAST, _WHAT, _DHAT,
 _ACCI, _ACCA, _ACCB, _ACCC, _ACCTM, _ACCPOS,
 _OIA, _OIB, _OIC, _DA, _DB, _DC, _TM, _WOLD,
 _EIN, _ECU, _EMECH, _PKI, _MDI, _PKW, _EDEV,
 # per-lane constants of the faulted physics (in the same array: one base pointer, so the
 # compiler sees that no two rows overlap)
 _R0, _R1, _R2, _IL0, _IL1, _IL2, _DTL0, _DTL1, _DTL2, _ISUM, _KE0, _KE1, _KE2, _ZETA, _ZC1,
 _ZS1, _ZC2, _ZS2, _PHI, _FS, _FD, _HBL) = [LANES * i for i in range(71)]
N_ROWS = 71
#: Size of the diagnostics vector (as kernels.N_DIAG).
N_DIAG = 9


@njit(cache=True, error_model="numpy")
def _trapezoid(x: float) -> float:
    """T(x) of docs/models.md §3.3 as a chain of selects (same values as kernels.trapezoid)."""
    return (x * INV_SIXTH if x < SIXTH else
            (1.0 if x < 5.0 * SIXTH else
             ((1.0 - (x - 5.0 * SIXTH) * INV_SIXTH) if x < 7.0 * SIXTH else
              (-1.0 if x < 11.0 * SIXTH else -1.0 + (x - 11.0 * SIXTH) * INV_SIXTH))))


@njit(cache=True, error_model="numpy")
def _commutation(x: float) -> float:
    """F(x) of docs/models.md §3.1 as selects (same values as kernels.commutation)."""
    return 1.0 if (x >= SIXTH) & (x < 5.0 * SIXTH) else (
        -1.0 if (x >= 7.0 * SIXTH) & (x < 11.0 * SIXTH) else 0.0)


@njit(cache=True, error_model="numpy")
def _sign(x: float) -> float:
    """sign(x) ∈ {−1, 0, +1} as selects."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True, error_model="numpy")
def _lane_physics(lp: np.ndarray, fb: np.ndarray, dt: float) -> None:
    """Per-lane constants from the faulted physics rows ``fb`` (LANES, 14), as hf_kernel."""
    for b in range(LANES):
        f = fb[b]
        il0, il1, il2 = 1.0 / f[3], 1.0 / f[4], 1.0 / f[5]
        lp[_R0 + b], lp[_R1 + b], lp[_R2 + b] = f[0], f[1], f[2]
        lp[_IL0 + b], lp[_IL1 + b], lp[_IL2 + b] = il0, il1, il2
        lp[_DTL0 + b], lp[_DTL1 + b], lp[_DTL2 + b] = dt * il0, dt * il1, dt * il2
        lp[_ISUM + b] = 1.0 / (il0 + il1 + il2)
        lp[_KE0 + b], lp[_KE1 + b], lp[_KE2 + b] = f[6], f[7], f[8]
        zeta = f[9]
        lp[_ZETA + b] = zeta
        lp[_ZC1 + b], lp[_ZS1 + b] = zeta * COS_PSI_B, zeta * SIN_PSI_B
        lp[_ZC2 + b], lp[_ZS2 + b] = zeta * COS_PSI_C, zeta * SIN_PSI_C
        lp[_PHI + b], lp[_FS + b], lp[_FD + b] = f[10], f[11], f[12]
        lp[_HBL + b] = 0.5 * f[13]


@njit(cache=True, error_model="numpy")
def hf_kernel_batch(p: np.ndarray, fb: np.ndarray, cmd: np.ndarray, dt: float, sps: int,
                    n_out: int, include_hinge: bool, init: np.ndarray,
                    want_diag: bool):  # noqa: ANN201 - numba tuple
    """``LANES`` HF runs in lock step (docs/models.md §3, Appendix A; see module docstring).

    ``fb`` (LANES, 14): faulted physics of each lane (``FaultedPhysics.as_vector``); ``init``
    (LANES, 4): (θm0, iA0, iB0, iC0) of each lane. Returns, lane last: I (n_out, LANES), phase
    currents (n_out, 3, LANES), the box-averaged command (n_out,), θu (n_out, LANES), Tm
    (n_out, LANES) and the diagnostics (N_DIAG, LANES) of ``kernels.DIAG_FIELDS``. The drive
    as built (comparator period, device drops) as in ``kernels.hf_kernel``.
    """
    (vdc, pp, imax, cm, kt, ct, cu, thmax, kp, ki, kd, wmax, kpw, kiw, dt_jm, dt_ju, inv_nr,
     inv_nr_eta, inv_tau_d) = loop_constants(p, dt)
    (hh, db, a_lvdt, quant, inv_quant, g_w, hall_h, hq_a, hq_d, dt_a11, dt_a12, dt_b1, dt_a21,
     dt_a22, dt_b2, g_d, a_hall, use_hall, kt_obs, j_obs, dt_jobs, inv_pp, n_cmp,
     v_f) = hf_constants(p, dt, include_hinge)
    quantised = quant > 0.0
    half_v = 0.5 * vdc
    inv_sps = 1.0 / sps

    st = np.zeros(N_ROWS * LANES)
    _lane_physics(st, fb, dt)
    lp = st
    for b in range(LANES):
        st[_IA + b], st[_IB + b], st[_IC + b] = init[b, 1], init[b, 2], init[b, 3]
        st[_SA + b], st[_SB + b], st[_SC + b] = 1.0, -1.0, 1.0
        st[_THM + b] = init[b, 0]
        rev = math.floor(pp * init[b, 0] / TWO_PI)
        st[_REV + b] = rev
        st[_REVOFF + b] = rev * TWO_PI
    out_i = np.zeros(n_out * LANES)
    out_ph = np.zeros(n_out * 3 * LANES)
    out_pos = np.zeros(n_out * LANES)
    out_tm = np.zeros(n_out * LANES)
    out_cmd = np.zeros(n_out)
    c_cnt = 0

    for k_out in range(n_out):
        for b in range(LANES):             # exact cos/sin of θm − φ at every output sample
            st[_CA + b] = math.cos(st[_THM + b] - lp[_PHI + b])
            st[_SN + b] = math.sin(st[_THM + b] - lp[_PHI + b])
            st[_ACCI + b] = 0.0
            st[_ACCA + b] = 0.0
            st[_ACCB + b] = 0.0
            st[_ACCC + b] = 0.0
            st[_ACCTM + b] = 0.0
            st[_ACCPOS + b] = 0.0
        acc_cmd = 0.0
        for s in range(sps):
            n = k_out * sps + s
            c_n = cmd[n]
            acc_cmd += c_n
            # comparators evaluated every n_cmp steps; in between an infinite half band holds
            # every gate state (a lane-uniform value, not a branch inside the lane loop)
            band = hh if c_cnt == 0 else math.inf
            c_cnt += 1
            if c_cnt == n_cmp:
                c_cnt = 0
            if use_hall:
                _hall_lanes(st, n * dt, dt, pp, inv_pp, hall_h, g_w, g_d, j_obs, dt_jobs,
                            kt_obs, a_hall)
            for b in range(LANES):
                # --- angles, coupling --------------------------------------------------
                th_m = st[_THM + b]
                w_m = st[_WM + b]
                th_e = pp * th_m
                rev = st[_REV + b]
                x0 = th_e - st[_REVOFF + b]
                rev = rev + 1.0 if x0 >= TWO_PI else (rev - 1.0 if x0 < 0.0 else rev)
                rev_off = rev * TWO_PI
                x0 = th_e - rev_off
                x1 = x0 + PSI_B
                x1 = x1 + TWO_PI if x1 < 0.0 else x1
                x2 = x0 + PSI_C
                x2 = x2 - TWO_PI if x2 >= TWO_PI else x2
                ca = st[_CA + b]
                sn = st[_SN + b]
                e0, e1, e2 = eccentricity_factors(ca, sn, lp[_ZETA + b], lp[_ZC1 + b],
                                                  lp[_ZS1 + b], lp[_ZC2 + b], lp[_ZS2 + b])
                kc0 = lp[_KE0 + b] * _trapezoid(x0) * e0
                kc1 = lp[_KE1 + b] * _trapezoid(x1) * e1
                kc2 = lp[_KE2 + b] * _trapezoid(x2) * e2
                # --- LVDT, position PID, speed PI -------------------------------------
                th_u = st[_THU + b]
                w_u = st[_WU + b]
                lvdt = st[_LVDT + b] + (th_u - st[_LVDT + b]) * a_lvdt
                pos_meas = quant * math.floor(lvdt * inv_quant + 0.5) if quantised else lvdt
                w_hall = st[_WHALL + b] if use_hall else w_m
                e = c_n - pos_meas
                e_db = 0.0 if abs(e) < db else (e - db if e > 0.0 else e + db)
                xf = st[_XF + b]
                deriv = (e_db - xf) * inv_tau_d
                xf += dt * deriv
                ith = st[_ITH + b]
                w_u_ref = kp * e_db + ki * ith + kd * deriv
                w_ref = wmax if w_u_ref > wmax else (-wmax if w_u_ref < -wmax else w_u_ref)
                ith = ith + dt * e_db if (w_ref == w_u_ref) | (e_db * w_u_ref < 0.0) else ith
                iw = st[_IW + b]
                ew = w_ref - w_hall
                i_u = kpw * ew + kiw * iw
                i_ref = imax if i_u > imax else (-imax if i_u < -imax else i_u)
                iw = iw + dt * ew if (i_ref == i_u) | (ew * i_u < 0.0) else iw
                # --- monitored current, comparators, phases ---------------------------
                ia = st[_IA + b]
                ib = st[_IB + b]
                ic = st[_IC + b]
                tm = kc0 * ia + kc1 * ib + kc2 * ic
                imon = 0.5 * (abs(ia) + abs(ib) + abs(ic))
                imon = -imon if tm < 0.0 else (0.0 if tm == 0.0 else imon)
                st[_ACCI + b] += imon
                st[_ACCA + b] += ia
                st[_ACCB + b] += ib
                st[_ACCC + b] += ic
                st[_ACCTM + b] += tm
                st[_ACCPOS + b] += th_u
                sa = st[_SA + b]
                sb = st[_SB + b]
                sc = st[_SC + b]
                ref = i_ref * _commutation(x0)
                sa = 1.0 if ia < ref - band else (-1.0 if ia > ref + band else sa)
                ref = i_ref * _commutation(x1)
                sb = 1.0 if ib < ref - band else (-1.0 if ib > ref + band else sb)
                ref = i_ref * _commutation(x2)
                sc = 1.0 if ic < ref - band else (-1.0 if ic > ref + band else sc)
                a0 = (sa * half_v - v_f * _sign(ia)) - lp[_R0 + b] * ia - kc0 * w_m
                a1 = (sb * half_v - v_f * _sign(ib)) - lp[_R1 + b] * ib - kc1 * w_m
                a2 = (sc * half_v - v_f * _sign(ic)) - lp[_R2 + b] * ic - kc2 * w_m
                vn = (a0 * lp[_IL0 + b] + a1 * lp[_IL1 + b] + a2 * lp[_IL2 + b]) * lp[_ISUM + b]
                da = (a0 - vn) * lp[_DTL0 + b]
                dbb = (a1 - vn) * lp[_DTL1 + b]
                dc = (a2 - vn) * lp[_DTL2 + b]
                # --- transmission, Borello friction, surface, end stops, F-16 ---------
                dz = th_m * inv_nr - th_u
                hbl = lp[_HBL + b]
                dz = dz - hbl if dz > hbl else (dz + hbl if dz < -hbl else 0.0)
                tt = kt * dz
                tt = tt + ct * (w_m * inv_nr - w_u) if dz != 0.0 else tt
                ta = tm - cm * w_m - tt * inv_nr_eta
                fs = lp[_FS + b]
                fd = lp[_FD + b]
                sgn = 1.0 if w_m > 0.0 else -1.0
                w_mov = w_m + dt_jm * (ta - fd * sgn)
                w_mov = 0.0 if (w_mov * sgn <= 0.0) & (abs(ta) <= fs) else w_mov
                w_brk = 0.0 if abs(ta) <= fs else dt_jm * (ta - (fd if ta > 0.0 else -fd))
                w_new = w_mov if w_m != 0.0 else w_brk
                alpha = st[_AL + b]
                q = st[_Q + b]
                w_u += dt_ju * (tt - cu * w_u + hq_a * alpha + hq_d * th_u)
                th_u += dt * w_u
                hit_hi = (th_u >= thmax) & (w_u > 0.0)
                hit_lo = (th_u <= -thmax) & (w_u < 0.0)
                th_u = thmax if hit_hi else (-thmax if hit_lo else th_u)
                w_u = 0.0 if hit_hi | hit_lo else w_u
                d_th = dt * w_new
                ca_new, sn_new = rotate(ca, sn, d_th)
                # --- store ------------------------------------------------------------
                st[_OIA + b] = ia
                st[_OIB + b] = ib
                st[_OIC + b] = ic
                st[_DA + b] = da
                st[_DB + b] = dbb
                st[_DC + b] = dc
                st[_TM + b] = tm
                st[_WOLD + b] = w_m
                st[_IA + b] = ia + da
                st[_IB + b] = ib + dbb
                st[_IC + b] = ic + dc
                st[_SA + b] = sa
                st[_SB + b] = sb
                st[_SC + b] = sc
                st[_THM + b] = th_m + d_th
                st[_WM + b] = w_new
                st[_THU + b] = th_u
                st[_WU + b] = w_u
                st[_AL + b] = alpha + (dt_a11 * alpha + dt_a12 * q + dt_b1 * th_u)
                st[_Q + b] = q + (dt_a21 * alpha + dt_a22 * q + dt_b2 * th_u)
                st[_LVDT + b] = lvdt
                st[_XF + b] = xf
                st[_ITH + b] = ith
                st[_IW + b] = iw
                st[_REV + b] = rev
                st[_REVOFF + b] = rev_off
                st[_CA + b] = ca_new
                st[_SN + b] = sn_new
                st[_IREFP + b] = i_ref
            if want_diag:
                _diag_lanes(st, dt, half_v, v_f)

        out_cmd[k_out] = acc_cmd * inv_sps
        for b in range(LANES):
            o = k_out * LANES + b
            out_i[o] = st[_ACCI + b] * inv_sps
            out_pos[o] = st[_ACCPOS + b] * inv_sps
            out_tm[o] = st[_ACCTM + b] * inv_sps
            o = 3 * k_out * LANES + b
            out_ph[o] = st[_ACCA + b] * inv_sps
            out_ph[o + LANES] = st[_ACCB + b] * inv_sps
            out_ph[o + 2 * LANES] = st[_ACCC + b] * inv_sps

    diag = np.zeros((N_DIAG, LANES))
    for b in range(LANES):
        if want_diag:
            diag[0, b] = st[_PKI + b]
            diag[1, b] = st[_MDI + b]
            diag[2, b] = st[_EIN + b]
            diag[3, b] = st[_ECU + b]
            diag[4, b] = st[_EMECH + b]
            ia, ib, ic = st[_IA + b], st[_IB + b], st[_IC + b]
            diag[5, b] = 0.5 * (fb[b, 3] * ia * ia + fb[b, 4] * ib * ib + fb[b, 5] * ic * ic)
            diag[6, b] = st[_PKW + b]
            diag[8, b] = st[_EDEV + b]
        diag[7, b] = n_out * sps
    return (out_i.reshape((n_out, LANES)), out_ph.reshape((n_out, 3, LANES)), out_cmd,
            out_pos.reshape((n_out, LANES)), out_tm.reshape((n_out, LANES)), diag)


@njit(cache=True, error_model="numpy")
def _hall_lanes(st: np.ndarray, t: float, dt: float, pp: float, inv_pp: float, hall_h: float,
                g_w: float, g_d: float, j_obs: float, dt_jobs: float, kt_obs: float,
                a_hall: float) -> None:
    """One step of the Hall-edge speed observer of every lane (kernels.hf_kernel, as selects)."""
    for b in range(LANES):
        th_e = pp * st[_THM + b]
        hall_k = st[_HK + b]
        t_edge = st[_TEDGE + b]
        th_last = st[_THLAST + b]
        d_hat = st[_DHAT + b]
        w_hat = st[_WHAT + b] + dt_jobs * (kt_obs * st[_IREFP + b] - d_hat)
        th_hat = st[_THHAT + b] + dt * w_hat
        up = th_e >= (hall_k + 1.0) * HALL_SECTOR + hall_h
        down = (th_e < hall_k * HALL_SECTOR - hall_h) & (not up)
        edge = up | down
        hall_k = hall_k + 1.0 if up else (hall_k - 1.0 if down else hall_k)
        th_edge = ((hall_k * HALL_SECTOR + hall_h) * inv_pp if up
                   else ((hall_k + 1.0) * HALL_SECTOR - hall_h) * inv_pp)
        t_int = max(t - t_edge, dt)
        err = th_edge - th_hat
        upper = ((hall_k + 1.0) * HALL_SECTOR + hall_h) * inv_pp
        lower = (hall_k * HALL_SECTOR - hall_h) * inv_pp
        above = th_hat > upper
        below = (th_hat < lower) & (not above)
        w_bound = ((upper if above else lower) - th_last) / t_int
        w_clamped = (min(w_hat, w_bound) if above else
                     (max(w_hat, w_bound) if below else w_hat))
        th_clamped = upper if above else (lower if below else th_hat)
        w_hat = w_hat + g_w * err / t_int if edge else w_clamped
        st[_DHAT + b] = d_hat - g_d * j_obs * err / (t_int * t_int) if edge else d_hat
        st[_THHAT + b] = th_edge if edge else th_clamped
        st[_THLAST + b] = th_edge if edge else th_last
        st[_TEDGE + b] = t if edge else t_edge
        st[_HK + b] = hall_k
        st[_WHAT + b] = w_hat
        st[_WHALL + b] = st[_WHALL + b] + (w_hat - st[_WHALL + b]) * a_hall


@njit(cache=True, error_model="numpy")
def _diag_lanes(st: np.ndarray, dt: float, half_v: float, v_f: float) -> None:
    """Energy terms and peaks of the step just taken, every lane (as kernels.hf_kernel)."""
    for b in range(LANES):
        ia, ib, ic = st[_OIA + b], st[_OIB + b], st[_OIC + b]
        na, nb, nc = st[_IA + b], st[_IB + b], st[_IC + b]
        va = st[_SA + b] * half_v
        vb = st[_SB + b] * half_v
        vc = st[_SC + b] * half_v
        st[_EIN + b] += 0.5 * dt * (va * (ia + na) + vb * (ib + nb) + vc * (ic + nc))
        st[_ECU + b] += 0.5 * dt * (st[_R0 + b] * (ia * ia + na * na)
                                    + st[_R1 + b] * (ib * ib + nb * nb)
                                    + st[_R2 + b] * (ic * ic + nc * nc))
        st[_EMECH + b] += dt * st[_TM + b] * st[_WOLD + b]
        ga = v_f * _sign(ia)
        gb = v_f * _sign(ib)
        gc = v_f * _sign(ic)
        st[_EDEV + b] += 0.5 * dt * (ga * (ia + na) + gb * (ib + nb) + gc * (ic + nc))
        st[_MDI + b] = max(st[_MDI + b], abs(st[_DA + b]), abs(st[_DB + b]), abs(st[_DC + b]))
        st[_PKI + b] = max(st[_PKI + b], abs(na), abs(nb), abs(nc))
        st[_PKW + b] = max(st[_PKW + b], abs(st[_WM + b]))
