"""Compiled fixed-step kernels of the HF and LF EMA models (numba ``@njit(cache=True)``).

Everything compiled for one run lives in this one file on purpose: numba's on-disk cache is
keyed by the content of the file that defines a function, not of the helpers it calls in other
files, so keeping helpers and kernels together means an edit can never leave a stale cache. The
batched HF kernel (:mod:`mfdi_core.ema.kernels_batch`) compiles in some helpers of this file
(:func:`loop_constants`, :func:`hf_constants`, :func:`eccentricity_factors`, :func:`rotate`
and what they call) and records a digest of their source, which its import checks: editing one
of them means updating that digest too.

Both kernels integrate with explicit (forward / semi-implicit) Euler at a fixed step ``dt``,
evaluate the controllers and the hysteresis comparators once per step (``docs/models.md`` §6:
stiff or variable-step solvers handle the switching badly) and box-average their outputs over
each output sample of ``sps`` steps (docs/models.md §3.4). The equations and their provenance
tags are documented on each function. The parameter vector ``p`` follows :data:`P_FIELDS`; the
faulted physics vector ``f`` follows ``FaultedPhysics.as_vector`` (R[3], L[3], ke[3], ζ, φ,
FS, FD, BL).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Order of the parameter vector read by the kernels (names of EMAParameters fields).
P_FIELDS: tuple[str, ...] = (
    "vdc", "pole_pairs", "i_max", "hyst_band", "jm", "cm", "gear_ratio", "efficiency", "kt",
    "ct", "ju", "cu", "theta_max", "kp", "ki", "kd", "tau_d", "pos_deadband", "omega_max",
    "kpw", "kiw", "tau_lvdt", "lvdt_quant", "hall_gain_w", "hall_hyst", "hinge_hq", "c_h_alpha",
    "c_h_delta", "f16_a11", "f16_a12", "f16_b1", "f16_a21", "f16_a22", "f16_b2", "k_load_lf",
    "hall_gain_d", "ke0", "tau_hall", "hall_speed", "comparator_period", "device_drop",
)
#: Names of the entries of the diagnostics vector returned by both kernels.
DIAG_FIELDS: tuple[str, ...] = (
    "peak_phase_current_a", "max_step_current_change_a", "energy_in_j", "energy_copper_j",
    "energy_mech_j", "energy_magnetic_end_j", "peak_motor_speed_rad_s", "n_steps",
    "energy_device_j",
)
#: Size of the diagnostics vector.
N_DIAG = 9

TWO_PI = 2.0 * math.pi
SIXTH = math.pi / 6.0
PSI_B = -2.0 * math.pi / 3.0          # phase offsets ψ_A = 0, ψ_B = −2π/3, ψ_C = +2π/3
PSI_C = 2.0 * math.pi / 3.0
COS_PSI = (1.0, math.cos(PSI_B), math.cos(PSI_C))
SIN_PSI = (0.0, math.sin(PSI_B), math.sin(PSI_C))
HALL_SECTOR = math.pi / 3.0
INV_SIXTH = 6.0 / math.pi
RAD2DEG = 180.0 / math.pi


@njit(cache=True)
def trapezoid(x: float) -> float:
    """Ideal 120° flat-top back-EMF shape T(x) on x ∈ [0, 2π) (docs/models.md §3.3, standard [R]).

    Rises 0→1 on [0, π/6], +1 on [π/6, 5π/6], falls to −1 on [5π/6, 7π/6], −1 on
    [7π/6, 11π/6], rises back to 0 on [11π/6, 2π).
    """
    if x < SIXTH:
        return x * INV_SIXTH
    if x < 5.0 * SIXTH:
        return 1.0
    if x < 7.0 * SIXTH:
        return 1.0 - (x - 5.0 * SIXTH) * INV_SIXTH
    if x < 11.0 * SIXTH:
        return -1.0
    return -1.0 + (x - 11.0 * SIXTH) * INV_SIXTH


@njit(cache=True)
def commutation(x: float) -> float:
    """120° (six-step) reference pattern F(x) ∈ {+1, 0, −1} on x ∈ [0, 2π) (docs/models.md §3.1).

    F = +1 on [π/6, 5π/6), −1 on [7π/6, 11π/6), 0 otherwise.
    """
    if SIXTH <= x < 5.0 * SIXTH:
        return 1.0
    if 7.0 * SIXTH <= x < 11.0 * SIXTH:
        return -1.0
    return 0.0


@njit(cache=True)
def borello(w: float, ta: float, fs: float, fd: float, dt_j: float) -> float:
    """One step of the Borello discontinuous dry-friction model (docs/models.md §3.5) → new speed.

    [C] four-case logic of Borello & Dalla Vedova (IJEIT 3(8), 2014): moving → keeps moving
    (Coulomb torque FD opposing ω); moving → stops when the speed would change sign and the
    active torque |Ta| ≤ FS; stopped → stays stopped while |Ta| ≤ FS; stopped → breaks away
    with ω = dt (Ta − FD sign Ta)/J. ``dt_j`` = dt/J.
    """
    if w != 0.0:
        sw = 1.0 if w > 0.0 else -1.0
        wn = w + dt_j * (ta - fd * sw)
        if wn * sw <= 0.0 and abs(ta) <= fs:
            return 0.0
        return wn
    if abs(ta) <= fs:
        return 0.0
    st = 1.0 if ta > 0.0 else -1.0
    return dt_j * (ta - fd * st)


@njit(cache=True)
def dead_zone(d: float, half: float) -> float:
    """Backlash dead zone δ(Δ) of total width 2·half (docs/models.md §3.5, standard model)."""
    if d > half:
        return d - half
    if d < -half:
        return d + half
    return 0.0


@njit(cache=True)
def _sat(x: float, lim: float) -> float:
    if x > lim:
        return lim
    if x < -lim:
        return -lim
    return x


@njit(cache=True)
def _sign(x: float) -> float:
    """sign(x) ∈ {−1, 0, +1}."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@njit(cache=True)
def comparator_steps(period: float, dt: float) -> int:
    """Steps between two evaluations of the current comparators: max(1, round(T_c/dt)).

    T_c = 0 (continuous) gives 1: every step. The caller checks that T_c is a multiple of dt.
    """
    if period <= 0.0:
        return 1
    return max(1, int(math.floor(period / dt + 0.5)))


@njit(cache=True)
def ku_jinv(ju: float, nr: float, eta: float) -> float:
    """Surface inertia reflected to the motor shaft, Ju / (N² η) [kg·m²]."""
    return ju / (nr * nr * eta)


@njit(cache=True, inline="always")
def loop_constants(p: np.ndarray, dt: float):  # noqa: ANN201 - numba tuple
    """Constants of the drive, the two-mass mechanics and the position / speed loops (every kernel).

    From the parameter vector ``p`` (:data:`P_FIELDS`) and the step ``dt``: (Vdc, pole pairs,
    Imax, Cm, Kt, Ct, Cu, θmax, Kp, Ki, Kd, ωmax, Kpw, Kiw, dt/Jm, dt/Ju, 1/N, 1/(N η), 1/τD),
    the divisions of docs/models.md §3.5–3.6 done once as reciprocals. Inlined into each kernel
    (``inline="always"``: the same code as the unpacking written out in place).
    """
    nr = p[6]
    return (p[0], p[1], p[2], p[5], p[8], p[9], p[11], p[12], p[13], p[14], p[15], p[18],
            p[19], p[20], dt / p[4], dt / p[10], 1.0 / nr, 1.0 / (nr * p[7]), 1.0 / p[16])


@njit(cache=True, inline="always")
def hf_constants(p: np.ndarray, dt: float, include_hinge: bool):  # noqa: ANN201 - numba tuple
    """Constants of the HF sensors, Hall observer, hinge load and drive as built (HF kernels).

    (h/2, dead band, LVDT filter gain 1 − e^(−dt/τ_lvdt), quantum q, 1/q (0 without
    quantisation), g_w, Hall hysteresis/2, Hq C_hα, Hq C_hδ (0 without the hinge), dt·(a11,
    a12, b1·180/π, a21, a22, b2·180/π) of the F-16 short period, g_d, Hall filter gain (1
    without filter), Hall speed on, 2 k_e0, J_obs = Jm + Ju/(N² η), dt/J_obs, 1/pole pairs,
    comparator steps n_c, device drop V_f) for docs/models.md §3.1 and §3.6. Used by
    :func:`hf_kernel` and ``kernels_batch.hf_kernel_batch`` (inlined, as
    :func:`loop_constants`).
    """
    quant = p[22]
    hq = p[25] if include_hinge else 0.0
    j_obs = p[4] + ku_jinv(p[10], p[6], p[7])
    return (0.5 * p[3], p[17], 1.0 - math.exp(-dt / p[21]), quant,
            1.0 / quant if quant > 0.0 else 0.0, p[23], 0.5 * p[24], hq * p[26], hq * p[27],
            dt * p[28], dt * p[29], dt * p[30] * RAD2DEG, dt * p[31], dt * p[32],
            dt * p[33] * RAD2DEG, p[35], 1.0 if p[37] <= 0.0 else 1.0 - math.exp(-dt / p[37]),
            p[38] > 0.5, 2.0 * p[36], j_obs, dt / j_obs, 1.0 / p[1],
            comparator_steps(p[39], dt), p[40])


@njit(cache=True, inline="always")
def electrical_angles(th_e: float, rev: float, rev_off: float):  # noqa: ANN201 - numba tuple
    """Phase angles x_j = (θe + ψ_j) mod 2π of docs/models.md §3.1 by a revolution counter.

    ``rev`` counts whole electrical revolutions (``rev_off`` = 2π rev); θe moves by far less
    than 2π per step, so one increment or decrement replaces ``%``. Returns (x_A, x_B, x_C,
    rev, rev_off).
    """
    x0 = th_e - rev_off
    if x0 >= TWO_PI:
        rev += 1.0
        rev_off = rev * TWO_PI
        x0 = th_e - rev_off
    elif x0 < 0.0:
        rev -= 1.0
        rev_off = rev * TWO_PI
        x0 = th_e - rev_off
    x1 = x0 + PSI_B
    if x1 < 0.0:
        x1 += TWO_PI
    x2 = x0 + PSI_C
    if x2 >= TWO_PI:
        x2 -= TWO_PI
    return x0, x1, x2, rev, rev_off


@njit(cache=True, inline="always")
def eccentricity_factors(ca: float, sn: float, zeta: float, zc1: float, zs1: float, zc2: float,
                         zs2: float):  # noqa: ANN201 - numba tuple
    """ε_j = 1 + ζ cos(θm − φ + ψ_j) (docs/models.md §3.3, E2) from cos and sin of θm − φ.

    cos(a + ψ) = cos a cos ψ − sin a sin ψ, with ``zc_j`` = ζ cos ψ_j, ``zs_j`` = ζ sin ψ_j.
    """
    return 1.0 + zeta * ca, 1.0 + (ca * zc1 - sn * zs1), 1.0 + (ca * zc2 - sn * zs2)


@njit(cache=True, inline="always")
def rotate(ca: float, sn: float, d_th: float):  # noqa: ANN201 - numba tuple
    """(cos, sin) of θm − φ advanced by dθm: cos dθ to dθ⁴, sin dθ to dθ³ (see hf_kernel)."""
    d2 = d_th * d_th
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0))
    sd = d_th * (1.0 - d2 * (1.0 / 6.0))
    return ca * cd - sn * sd, sn * cd + ca * sd


@njit(cache=True, error_model="numpy")
def hf_kernel(p: np.ndarray, f: np.ndarray, cmd: np.ndarray, dt: float, sps: int,
              n_out: int, include_hinge: bool, init: np.ndarray,
              want_diag: bool = True):  # noqa: ANN201 - numba tuple
    """High-fidelity EMA (docs/models.md §3, Appendix A), one fixed step of ``dt`` per iteration.

    Electrical [standard, Pillay & Krishnan 1989; docs/models.md §3.1–3.3]: per-phase hysteresis
    comparators on i*_j = I_ref F_j(θe + ψ_j) with band h and memory; legs v_j0 = s_j Vdc/2;
    floating neutral v_n0 = Σ_j (v_j0 − R_j i_j − e_j)/L_j / Σ_j 1/L_j (valid for unequal
    phases); L_j di_j/dt = v_j0 − v_n0 − R_j i_j − e_j. Coupling k_j(θm) = k_e,j T(θe + ψ_j)
    ε_j(θm) with ε_j = 1 + ζ cos(θm − φ + ψ_j) (E2, [R/A]); e_j = k_j ωm, Tm = Σ k_j i_j
    (energy-consistent). Monitored I = ½ Σ|i_j| sign(Tm) (contract 2).

    Mechanics [docs/models.md §3.5]: Δ = θm/N − θu, δ = deadzone(Δ, BL/2), Tt = Kt δ + Ct (ωm/N
    − ωu) [δ ≠ 0]; Jm ω̇m = Tm − Cm ωm − Tt/(N η) − Tf (Borello friction, motor side); Ju ω̇u =
    Tt − Cu ωu + Th; inelastic end stops at ±θmax [R/A]. Hinge moment Th = Hq (C_hα α + C_hδ
    θu) [A] from the linearised F-16 short period (α̇, q̇ with δe in degrees) [C].

    Sensors and control [A, docs/models.md §3.6]: LVDT θ = LPF(θu) (τ_lvdt, optional
    quantisation). Speed feedback: ideal ωm by default (``hall_speed = 0``, as the §7 checks
    do), or (``hall_speed = 1``) a Hall-edge observer: Hall edges every π/3 electrical with
    angular hysteresis give the exact rotor angle at each edge; between edges the estimate is
    predicted from the commanded torque 2 k_e0 I_ref (− a load estimate) over the reflected
    inertia Jm + Ju/(N² η), corrected at each edge by ω̂ += g_w e/Δt, d̂ −= g_d J e/Δt², kept
    inside the current Hall sector (speed bounded by the sector-crossing speed) and low-passed
    (τ_hall). Position PID with dead band, filtered derivative Kd s/(1 + τD s) and clamping
    anti-windup → ω_ref ∈ ±ωmax; speed PI with clamping anti-windup → I_ref ∈ ±Imax.

    Drive as built [A] (defaults: the ideal drive above): digital current control evaluates
    the comparators only every ``comparator_period`` T_c (every n_c = T_c/dt steps, from step
    0) and holds the gate states s_j in between; a conducting device (IGBT or diode) drops
    V_f = ``device_drop`` against the phase current, v_j0 = s_j Vdc/2 − V_f sign(i_j).
    Diagnostics: ``energy_in_j`` is the DC-link energy ∫Σ s_j (Vdc/2) i_j dt,
    ``energy_device_j`` = ∫Σ V_f sign(i_j) i_j dt the devices' conduction loss (trapezoidal
    in time, as every energy term), so E_in = E_cu + E_mech + ΔE_mag + E_device.

    Initial state ``init`` = (θm0 [rad], iA0, iB0, iC0 [A]): zeros for the deterministic run;
    a switching realisation (``simulation.realisation_state``) sets them to values far below
    what any sensor resolves. ``want_diag`` = False skips the run-wide diagnostics (the
    returned vector is then zero but for ``n_steps``).

    Implementation (same equations, written for a short step-to-step dependency chain): the
    electrical angle is reduced by a revolution counter instead of ``%``; every constant
    division is a multiplication by a reciprocal computed once; cos/sin of the eccentricity
    angle θm − φ are advanced each step by the rotation through dθm = ωm dt (cos to dθ⁴, sin to
    dθ³: relative error ≤ dθ⁴/120 ≈ 5e-16 per step at ωmax and 1 µs) and recomputed exactly
    at every output sample; the Hall observer runs only when it is the speed feedback; the
    three phases are scalars.
    """
    (vdc, pp, imax, cm, kt, ct, cu, thmax, kp, ki, kd, wmax, kpw, kiw, dt_jm, dt_ju, inv_nr,
     inv_nr_eta, inv_tau_d) = loop_constants(p, dt)
    (hh, db, a_lvdt, quant, inv_quant, g_w, hall_h, hq_a, hq_d, dt_a11, dt_a12, dt_b1, dt_a21,
     dt_a22, dt_b2, g_d, a_hall, use_hall, kt_obs, j_obs, dt_jobs, inv_pp, n_cmp,
     v_f) = hf_constants(p, dt, include_hinge)
    has_drop = v_f != 0.0

    r0, r1, r2 = f[0], f[1], f[2]
    ke0, ke1, ke2 = f[6], f[7], f[8]
    zeta = f[9]
    phi = f[10]
    fs = f[11]
    fd = f[12]
    half_bl = 0.5 * f[13]
    il0, il1, il2 = 1.0 / f[3], 1.0 / f[4], 1.0 / f[5]
    inv_sum_il = 1.0 / (il0 + il1 + il2)
    dtl0, dtl1, dtl2 = dt * il0, dt * il1, dt * il2
    half_v = 0.5 * vdc
    inv_sps = 1.0 / sps
    zc1, zs1 = zeta * COS_PSI[1], zeta * SIN_PSI[1]
    zc2, zs2 = zeta * COS_PSI[2], zeta * SIN_PSI[2]
    has_ecc = zeta != 0.0

    out_i = np.zeros(n_out)
    out_ph = np.zeros((n_out, 3))
    out_cmd = np.zeros(n_out)
    out_pos = np.zeros(n_out)
    out_tm = np.zeros(n_out)
    diag = np.zeros(N_DIAG)

    ia = init[1]
    ib = init[2]
    ic = init[3]
    sa_ = 1.0
    sb_ = -1.0
    sc_ = 1.0
    th_m = init[0]
    w_m = 0.0
    th_u = 0.0
    w_u = 0.0
    alpha = 0.0
    q = 0.0
    lvdt = 0.0
    xf = 0.0
    ith = 0.0
    iw = 0.0
    hall_k = 0.0
    t_edge = 0.0
    w_hall = 0.0
    th_hat = 0.0
    th_last = 0.0
    w_hat = 0.0
    d_hat = 0.0
    i_ref_prev = 0.0
    e_in = 0.0
    e_cu = 0.0
    e_mech = 0.0
    e_dev = 0.0
    peak_i = 0.0
    max_di = 0.0
    peak_w = 0.0
    rev = math.floor(pp * th_m / TWO_PI)
    rev_off = rev * TWO_PI
    e0 = 1.0
    e1 = 1.0
    e2 = 1.0
    ca = 1.0
    sn = 0.0
    c_cnt = 0
    ga = 0.0
    gb = 0.0
    gc = 0.0

    for k_out in range(n_out):
        if has_ecc:                       # exact cos/sin at every output sample
            ca = math.cos(th_m - phi)
            sn = math.sin(th_m - phi)
        acc_i = 0.0
        acc_a = 0.0
        acc_b = 0.0
        acc_c = 0.0
        acc_cmd = 0.0
        acc_pos = 0.0
        acc_tm = 0.0
        for s in range(sps):
            n = k_out * sps + s
            th_e = pp * th_m
            x0, x1, x2, rev, rev_off = electrical_angles(th_e, rev, rev_off)
            if has_ecc:
                e0, e1, e2 = eccentricity_factors(ca, sn, zeta, zc1, zs1, zc2, zs2)
            kc0 = ke0 * trapezoid(x0) * e0
            kc1 = ke1 * trapezoid(x1) * e1
            kc2 = ke2 * trapezoid(x2) * e2

            # --- sensors: LVDT and Hall speed --------------------------------------------
            lvdt += (th_u - lvdt) * a_lvdt
            pos_meas = lvdt
            if quant > 0.0:
                pos_meas = quant * math.floor(lvdt * inv_quant + 0.5)
            if use_hall:
                # Hall observer: predict with the commanded torque, correct at each edge
                t = n * dt
                w_hat += dt_jobs * (kt_obs * i_ref_prev - d_hat)
                th_hat += dt * w_hat
                edge = 0.0
                if th_e >= (hall_k + 1.0) * HALL_SECTOR + hall_h:
                    hall_k += 1.0
                    edge = 1.0
                elif th_e < hall_k * HALL_SECTOR - hall_h:
                    hall_k -= 1.0
                    edge = -1.0
                if edge != 0.0:
                    if edge > 0.0:
                        th_edge = (hall_k * HALL_SECTOR + hall_h) * inv_pp
                    else:
                        th_edge = ((hall_k + 1.0) * HALL_SECTOR - hall_h) * inv_pp
                    t_int = max(t - t_edge, dt)
                    err = th_edge - th_hat
                    th_hat = th_edge
                    th_last = th_edge
                    w_hat += g_w * err / t_int
                    d_hat -= g_d * j_obs * err / (t_int * t_int)
                    t_edge = t
                else:
                    upper = ((hall_k + 1.0) * HALL_SECTOR + hall_h) * inv_pp
                    lower = (hall_k * HALL_SECTOR - hall_h) * inv_pp
                    if th_hat > upper:    # no edge yet: the rotor is still inside this sector
                        th_hat = upper
                        w_bound = (upper - th_last) / max(t - t_edge, dt)
                        if w_hat > w_bound:
                            w_hat = w_bound
                    elif th_hat < lower:
                        th_hat = lower
                        w_bound = (lower - th_last) / max(t - t_edge, dt)
                        if w_hat < w_bound:
                            w_hat = w_bound
                w_hall += (w_hat - w_hall) * a_hall
            else:
                w_hall = w_m

            # --- position PID (dead band, filtered derivative, clamping anti-windup) ------
            c_n = cmd[n]
            e = c_n - pos_meas
            if abs(e) < db:
                e_db = 0.0
            elif e > 0.0:
                e_db = e - db
            else:
                e_db = e + db
            deriv = (e_db - xf) * inv_tau_d    # Kd s/(1 + τD s) realised as (e − LPF e)/τD
            xf += dt * deriv
            w_u_ref = kp * e_db + ki * ith + kd * deriv
            w_ref = _sat(w_u_ref, wmax)
            if w_ref == w_u_ref or e_db * w_u_ref < 0.0:
                ith += dt * e_db
            # --- speed PI (clamping anti-windup) ---------------------------------------
            ew = w_ref - w_hall
            i_u = kpw * ew + kiw * iw
            i_ref = _sat(i_u, imax)
            if i_ref == i_u or ew * i_u < 0.0:
                iw += dt * ew
            i_ref_prev = i_ref

            # --- hysteresis comparators, inverter, floating-neutral RL phases ----------
            tm = kc0 * ia + kc1 * ib + kc2 * ic
            imon = 0.5 * (abs(ia) + abs(ib) + abs(ic))
            if tm < 0.0:
                imon = -imon
            elif tm == 0.0:
                imon = 0.0
            acc_i += imon
            acc_a += ia
            acc_b += ib
            acc_c += ic
            acc_tm += tm
            acc_cmd += c_n
            acc_pos += th_u

            if c_cnt == 0:                     # comparators evaluated (every n_cmp steps)
                ref = i_ref * commutation(x0)
                if ia < ref - hh:
                    sa_ = 1.0
                elif ia > ref + hh:
                    sa_ = -1.0
                ref = i_ref * commutation(x1)
                if ib < ref - hh:
                    sb_ = 1.0
                elif ib > ref + hh:
                    sb_ = -1.0
                ref = i_ref * commutation(x2)
                if ic < ref - hh:
                    sc_ = 1.0
                elif ic > ref + hh:
                    sc_ = -1.0
            c_cnt += 1
            if c_cnt == n_cmp:
                c_cnt = 0
            va = sa_ * half_v
            vb = sb_ * half_v
            vc = sc_ * half_v
            if has_drop:                       # device forward drops against the current
                ga = v_f * _sign(ia)
                gb = v_f * _sign(ib)
                gc = v_f * _sign(ic)
                a0 = (va - ga) - r0 * ia - kc0 * w_m
                a1 = (vb - gb) - r1 * ib - kc1 * w_m
                a2 = (vc - gc) - r2 * ic - kc2 * w_m
            else:
                a0 = va - r0 * ia - kc0 * w_m
                a1 = vb - r1 * ib - kc1 * w_m
                a2 = vc - r2 * ic - kc2 * w_m
            vn = (a0 * il0 + a1 * il1 + a2 * il2) * inv_sum_il
            da = (a0 - vn) * dtl0
            dbb = (a1 - vn) * dtl1
            dc = (a2 - vn) * dtl2
            na = ia + da
            nb = ib + dbb
            nc = ic + dc
            if want_diag:                      # sums scaled by their constants at the end
                e_in += sa_ * (ia + na) + sb_ * (ib + nb) + sc_ * (ic + nc)
                e_cu += r0 * (ia * ia) + r1 * (ib * ib) + r2 * (ic * ic)
                e_mech += tm * w_m
                e_dev += ga * (ia + na) + gb * (ib + nb) + gc * (ic + nc)
                max_di = max(max_di, max(max(abs(da), abs(dbb)), abs(dc)))
                peak_i = max(peak_i, max(max(abs(na), abs(nb)), abs(nc)))
            ia = na
            ib = nb
            ic = nc

            # --- transmission, friction, surface, end stops, F-16 short period ---------
            dz = dead_zone(th_m * inv_nr - th_u, half_bl)
            tt = kt * dz
            if dz != 0.0:
                tt += ct * (w_m * inv_nr - w_u)
            ta = tm - cm * w_m - tt * inv_nr_eta
            w_m_new = borello(w_m, ta, fs, fd, dt_jm)
            w_u += dt_ju * (tt - cu * w_u + hq_a * alpha + hq_d * th_u)
            th_u += dt * w_u
            if th_u >= thmax and w_u > 0.0:
                th_u = thmax
                w_u = 0.0
            elif th_u <= -thmax and w_u < 0.0:
                th_u = -thmax
                w_u = 0.0
            w_m = w_m_new
            d_th = dt * w_m
            th_m += d_th
            if has_ecc:                        # rotate (cos, sin) of θm − φ by dθm
                ca, sn = rotate(ca, sn, d_th)
            if want_diag:
                peak_w = max(peak_w, abs(w_m))
            alpha_new = alpha + (dt_a11 * alpha + dt_a12 * q + dt_b1 * th_u)
            q += dt_a21 * alpha + dt_a22 * q + dt_b2 * th_u
            alpha = alpha_new

        out_i[k_out] = acc_i * inv_sps
        out_ph[k_out, 0] = acc_a * inv_sps
        out_ph[k_out, 1] = acc_b * inv_sps
        out_ph[k_out, 2] = acc_c * inv_sps
        out_cmd[k_out] = acc_cmd * inv_sps
        out_pos[k_out] = acc_pos * inv_sps
        out_tm[k_out] = acc_tm * inv_sps

    if want_diag:
        diag[0] = peak_i
        diag[1] = max_di
        # trapezoidal energy terms: E_in = dt/2 Σ_n Σ_j s_j Vdc/2 (i_j,n + i_j,n+1); the
        # copper term's sum Σ_n (S_n + S_n+1), S_n = Σ_j R_j i_j,n², is 2 Σ_n<N S_n − S_0 + S_N
        cu_0 = r0 * init[1] * init[1] + r1 * init[2] * init[2] + r2 * init[3] * init[3]
        cu_end = r0 * ia * ia + r1 * ib * ib + r2 * ic * ic
        diag[2] = e_in * (0.5 * dt * half_v)
        diag[3] = 0.5 * dt * (2.0 * e_cu - cu_0 + cu_end)
        diag[4] = e_mech * dt
        diag[5] = 0.5 * (f[3] * ia * ia + f[4] * ib * ib + f[5] * ic * ic)
        diag[6] = peak_w
        diag[8] = 0.5 * dt * e_dev
    diag[7] = n_out * sps
    return out_i, out_ph, out_cmd, out_pos, out_tm, diag


@njit(cache=True, error_model="numpy")
def lf_kernel(p: np.ndarray, f: np.ndarray, cmd: np.ndarray, dt: float, sps: int,
              n_out: int, th_m0: float, want_diag: bool = True):  # noqa: ANN201 - numba tuple
    """Low-fidelity "monitor" EMA (docs/models.md §4): single-phase equivalent BLDC.

    Electrical [R/A]: L_eq(θ) dI/dt = V − R_eq(θ) I − k_eq(θ) ωm, Tm = k_eq(θ) I, with the
    project's physically derived modulating functions [A] R_eq = Σ_j R_j |F_j(θe)|, L_eq =
    Σ_j L_j |F_j(θe)|, k_eq = Σ_j F_j(θe) k_e,j T(θe + ψ_j) ε_j(θm) (same R_j, L_j, k_e,j, ε_j
    as HF, so the same k means the same physical fault). Ideal sign-function current control
    V = Vdc sign(I_ref − I) [R]. Monitored I_LF = I (already signed).

    Mechanics and control [R/A]: the same two-mass transmission with backlash dead zone and
    Borello friction as HF; ideal position and speed feedback; linear position PID (filtered
    derivative, no dead band) and speed PI. Deviation [A], documented: the ±ωmax and ±Imax
    saturations keep the clamping anti-windup of HF — without it the speed integrator winds
    up during every current-limited slew and the LF overshoots by several degrees, which is
    not the paper's intent of a cheaper model of the same actuator. Load proportional to
    deflection T_L = −K_L θu [A]; no F-16 dynamics; the same inelastic end stops as HF.

    The drive as built (comparator update period, device drops) is HF only: the LF keeps its
    ideal sign-function current control (it reads Vdc; ``energy_device_j`` stays 0).

    Implementation as :func:`hf_kernel` (revolution counter, reciprocals, rotated
    eccentricity, diagnostics only when ``want_diag``).
    """
    (vdc, pp, imax, cm, kt, ct, cu, thmax, kp, ki, kd, wmax, kpw, kiw, dt_jm, dt_ju, inv_nr,
     inv_nr_eta, inv_tau_d) = loop_constants(p, dt)
    k_load = p[34]

    r0, r1, r2 = f[0], f[1], f[2]
    l0, l1, l2 = f[3], f[4], f[5]
    k0, k1, k2 = f[6], f[7], f[8]
    zeta = f[9]
    phi = f[10]
    fs = f[11]
    fd = f[12]
    half_bl = 0.5 * f[13]
    zc1, zs1 = zeta * COS_PSI[1], zeta * SIN_PSI[1]
    zc2, zs2 = zeta * COS_PSI[2], zeta * SIN_PSI[2]
    has_ecc = zeta != 0.0
    inv_sps = 1.0 / sps

    out_i = np.zeros(n_out)
    out_cmd = np.zeros(n_out)
    out_pos = np.zeros(n_out)
    out_tm = np.zeros(n_out)
    diag = np.zeros(N_DIAG)

    cur = 0.0
    th_m = th_m0
    w_m = 0.0
    th_u = 0.0
    w_u = 0.0
    xf = 0.0
    ith = 0.0
    iw = 0.0
    e_in = 0.0
    e_cu = 0.0
    e_mech = 0.0
    peak_i = 0.0
    max_di = 0.0
    peak_w = 0.0
    l_eq = l0 + l1
    rev = math.floor(pp * th_m / TWO_PI)
    rev_off = rev * TWO_PI
    e0 = 1.0
    e1 = 1.0
    e2 = 1.0
    ca = 1.0
    sn = 0.0

    for k_out in range(n_out):
        if has_ecc:
            ca = math.cos(th_m - phi)
            sn = math.sin(th_m - phi)
        acc_i = 0.0
        acc_cmd = 0.0
        acc_pos = 0.0
        acc_tm = 0.0
        for s in range(sps):
            n = k_out * sps + s
            th_e = pp * th_m
            x0, x1, x2, rev, rev_off = electrical_angles(th_e, rev, rev_off)
            f0 = commutation(x0)
            f1 = commutation(x1)
            f2 = commutation(x2)
            if has_ecc:
                e0, e1, e2 = eccentricity_factors(ca, sn, zeta, zc1, zs1, zc2, zs2)
            a0 = abs(f0)
            a1 = abs(f1)
            a2 = abs(f2)
            r_eq = r0 * a0 + r1 * a1 + r2 * a2
            l_eq = l0 * a0 + l1 * a1 + l2 * a2
            k_eq = (f0 * k0 * trapezoid(x0) * e0 + f1 * k1 * trapezoid(x1) * e1
                    + f2 * k2 * trapezoid(x2) * e2)

            c_n = cmd[n]
            e = c_n - th_u
            deriv = (e - xf) * inv_tau_d
            xf += dt * deriv
            w_u_ref = kp * e + ki * ith + kd * deriv
            w_ref = _sat(w_u_ref, wmax)
            if w_ref == w_u_ref or e * w_u_ref < 0.0:
                ith += dt * e
            ew = w_ref - w_m
            i_u = kpw * ew + kiw * iw
            i_ref = _sat(i_u, imax)
            if i_ref == i_u or ew * i_u < 0.0:
                iw += dt * ew

            tm = k_eq * cur
            acc_i += cur
            acc_tm += tm
            acc_cmd += c_n
            acc_pos += th_u
            err = i_ref - cur
            v = vdc if err > 0.0 else (-vdc if err < 0.0 else 0.0)
            di = dt * (v - r_eq * cur - k_eq * w_m) / l_eq
            inew = cur + di
            if want_diag:
                e_in += dt * v * 0.5 * (cur + inew)
                e_cu += dt * r_eq * 0.5 * (cur * cur + inew * inew)
                e_mech += dt * tm * w_m
                max_di = max(max_di, abs(di))
                peak_i = max(peak_i, abs(inew))
            cur = inew

            dz = dead_zone(th_m * inv_nr - th_u, half_bl)
            tt = kt * dz
            if dz != 0.0:
                tt += ct * (w_m * inv_nr - w_u)
            ta = tm - cm * w_m - tt * inv_nr_eta
            w_m = borello(w_m, ta, fs, fd, dt_jm)
            w_u += dt_ju * (tt - cu * w_u - k_load * th_u)
            th_u += dt * w_u
            if th_u >= thmax and w_u > 0.0:
                th_u = thmax
                w_u = 0.0
            elif th_u <= -thmax and w_u < 0.0:
                th_u = -thmax
                w_u = 0.0
            d_th = dt * w_m
            th_m += d_th
            if has_ecc:
                ca, sn = rotate(ca, sn, d_th)
            if want_diag:
                peak_w = max(peak_w, abs(w_m))

        out_i[k_out] = acc_i * inv_sps
        out_cmd[k_out] = acc_cmd * inv_sps
        out_pos[k_out] = acc_pos * inv_sps
        out_tm[k_out] = acc_tm * inv_sps

    if want_diag:
        diag[0] = peak_i
        diag[1] = max_di
        diag[2] = e_in
        diag[3] = e_cu
        diag[4] = e_mech
        diag[5] = 0.5 * l_eq * cur * cur
        diag[6] = peak_w
    diag[7] = n_out * sps
    return out_i, out_cmd, out_pos, out_tm, diag
