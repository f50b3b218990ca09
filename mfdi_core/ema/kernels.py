"""Compiled fixed-step kernels of the HF and LF EMA models (numba ``@njit(cache=True)``).

Everything compiled lives in this one file on purpose: numba's on-disk cache is invalidated
by the timestamp of the file that defines a function, not of the helpers it calls in other
files, so keeping helpers and kernels together means an edit can never leave a stale cache.

Both kernels integrate with explicit (forward / semi-implicit) Euler at a fixed step ``dt``,
evaluate the controllers and the hysteresis comparators once per step (spec ``ema_models.md``
§6: stiff or variable-step solvers handle the switching badly) and box-average their outputs
over each output sample of ``sps`` steps (spec §3.4). The equations and their provenance tags
are documented on each function. The parameter vector ``p`` follows :data:`P_FIELDS`; the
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
    "hall_gain_d", "ke0", "tau_hall", "hall_speed",
)
#: Names of the entries of the diagnostics vector returned by both kernels.
DIAG_FIELDS: tuple[str, ...] = (
    "peak_phase_current_a", "max_step_current_change_a", "energy_in_j", "energy_copper_j",
    "energy_mech_j", "energy_magnetic_end_j", "peak_motor_speed_rad_s", "n_steps",
)

TWO_PI = 2.0 * math.pi
SIXTH = math.pi / 6.0
PSI_B = -2.0 * math.pi / 3.0          # phase offsets ψ_A = 0, ψ_B = −2π/3, ψ_C = +2π/3
PSI_C = 2.0 * math.pi / 3.0
COS_PSI = (1.0, math.cos(PSI_B), math.cos(PSI_C))
SIN_PSI = (0.0, math.sin(PSI_B), math.sin(PSI_C))
HALL_SECTOR = math.pi / 3.0


@njit(cache=True)
def trapezoid(x: float) -> float:
    """Ideal 120° flat-top back-EMF shape T(x) on x ∈ [0, 2π) (spec §3.3, standard [R]).

    Rises 0→1 on [0, π/6], +1 on [π/6, 5π/6], falls to −1 on [5π/6, 7π/6], −1 on
    [7π/6, 11π/6], rises back to 0 on [11π/6, 2π).
    """
    if x < SIXTH:
        return x / SIXTH
    if x < 5.0 * SIXTH:
        return 1.0
    if x < 7.0 * SIXTH:
        return 1.0 - (x - 5.0 * SIXTH) / SIXTH
    if x < 11.0 * SIXTH:
        return -1.0
    return -1.0 + (x - 11.0 * SIXTH) / SIXTH


@njit(cache=True)
def commutation(x: float) -> float:
    """120° (six-step) reference pattern F(x) ∈ {+1, 0, −1} on x ∈ [0, 2π) (spec §3.1).

    F = +1 on [π/6, 5π/6), −1 on [7π/6, 11π/6), 0 otherwise.
    """
    if SIXTH <= x < 5.0 * SIXTH:
        return 1.0
    if 7.0 * SIXTH <= x < 11.0 * SIXTH:
        return -1.0
    return 0.0


@njit(cache=True)
def phase_angles(theta_e: float) -> tuple[float, float, float]:
    """(θe + ψ_j) mod 2π for j = A, B, C."""
    x = theta_e % TWO_PI
    xb = x + PSI_B
    if xb < 0.0:
        xb += TWO_PI
    xc = x + PSI_C
    if xc >= TWO_PI:
        xc -= TWO_PI
    return x, xb, xc


@njit(cache=True)
def borello(w: float, ta: float, fs: float, fd: float, j: float, dt: float) -> float:
    """One step of the Borello discontinuous dry-friction model (spec §3.5) → new speed.

    [C] four-case logic of Borello & Dalla Vedova (IJEIT 3(8), 2014): moving → keeps moving
    (Coulomb torque FD opposing ω); moving → stops when the speed would change sign and the
    active torque |Ta| ≤ FS; stopped → stays stopped while |Ta| ≤ FS; stopped → breaks away
    with ω = dt (Ta − FD sign Ta)/J.
    """
    if w != 0.0:
        sw = 1.0 if w > 0.0 else -1.0
        wn = w + dt * (ta - fd * sw) / j
        if wn * sw <= 0.0 and abs(ta) <= fs:
            return 0.0
        return wn
    if abs(ta) <= fs:
        return 0.0
    st = 1.0 if ta > 0.0 else -1.0
    return dt * (ta - fd * st) / j


@njit(cache=True)
def dead_zone(d: float, half: float) -> float:
    """Backlash dead zone δ(Δ) of total width 2·half (spec §3.5, standard model)."""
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
def ku_jinv(ju: float, nr: float, eta: float) -> float:
    """Surface inertia reflected to the motor shaft, Ju / (N² η) [kg·m²]."""
    return ju / (nr * nr * eta)


@njit(cache=True)
def hf_kernel(p: np.ndarray, f: np.ndarray, cmd: np.ndarray, dt: float, sps: int,
              n_out: int, include_hinge: bool, init: np.ndarray):  # noqa: ANN201 - numba tuple
    """High-fidelity EMA (spec §3, Appendix A), one fixed step of ``dt`` per iteration.

    Electrical [standard, Pillay & Krishnan 1989; spec §3.1–3.3]: per-phase hysteresis
    comparators on i*_j = I_ref F_j(θe + ψ_j) with band h and memory; legs v_j0 = s_j Vdc/2;
    floating neutral v_n0 = Σ_j (v_j0 − R_j i_j − e_j)/L_j / Σ_j 1/L_j (valid for unequal
    phases); L_j di_j/dt = v_j0 − v_n0 − R_j i_j − e_j. Coupling k_j(θm) = k_e,j T(θe + ψ_j)
    ε_j(θm) with ε_j = 1 + ζ cos(θm − φ + ψ_j) (E2, [R/A]); e_j = k_j ωm, Tm = Σ k_j i_j
    (energy-consistent). Monitored I = ½ Σ|i_j| sign(Tm) (contract 2).

    Mechanics [spec §3.5]: Δ = θm/N − θu, δ = deadzone(Δ, BL/2), Tt = Kt δ + Ct (ωm/N − ωu)
    [δ ≠ 0]; Jm ω̇m = Tm − Cm ωm − Tt/(N η) − Tf (Borello friction, motor side); Ju ω̇u = Tt −
    Cu ωu + Th; inelastic end stops at ±θmax [R/A]. Hinge moment Th = Hq (C_hα α + C_hδ θu)
    [A] from the linearised F-16 short period (α̇, q̇ with δe in degrees) [C].

    Sensors and control [A, spec §3.6]: LVDT θ = LPF(θu) (τ_lvdt, optional quantisation).
    Speed feedback: ideal ωm by default (``hall_speed = 0``, as the spec §7 checks), or
    (``hall_speed = 1``) a Hall-edge observer: Hall edges every π/3 electrical with angular
    hysteresis give the exact rotor angle at each edge; between edges the estimate is
    predicted from the commanded torque 2 k_e0 I_ref (− a load estimate) over the reflected
    inertia Jm + Ju/(N² η), corrected at each edge by ω̂ += g_w e/Δt, d̂ −= g_d J e/Δt², kept
    inside the current Hall sector (speed bounded by the sector-crossing speed) and low-passed
    (τ_hall). Position PID with dead band, filtered derivative Kd s/(1 + τD s) and clamping
    anti-windup → ω_ref ∈ ±ωmax; speed PI with clamping anti-windup → I_ref ∈ ±Imax.

    Initial state ``init`` = (θm0 [rad], iA0, iB0, iC0 [A]): zeros for the deterministic run;
    a switching realisation (``simulation.realisation_state``) sets them to values far below
    what any sensor resolves.
    """
    vdc = p[0]
    pp = p[1]
    imax = p[2]
    hh = 0.5 * p[3]
    jm = p[4]
    cm = p[5]
    nr = p[6]
    eta = p[7]
    kt = p[8]
    ct = p[9]
    ju = p[10]
    cu = p[11]
    thmax = p[12]
    kp = p[13]
    ki = p[14]
    kd = p[15]
    tau_d = p[16]
    db = p[17]
    wmax = p[18]
    kpw = p[19]
    kiw = p[20]
    a_lvdt = 1.0 - math.exp(-dt / p[21])
    quant = p[22]
    g_w = p[23]
    hall_h = 0.5 * p[24]
    hq = p[25]
    cha = p[26]
    chd = p[27]
    a11 = p[28]
    a12 = p[29]
    b1 = p[30]
    a21 = p[31]
    a22 = p[32]
    b2 = p[33]
    g_d = p[35]
    a_hall = 1.0 if p[37] <= 0.0 else 1.0 - math.exp(-dt / p[37])
    use_hall = p[38] > 0.5
    kt_obs = 2.0 * p[36]                      # controller's nominal kt_eq = 2 k_e0
    j_obs = jm + ku_jinv(p[10], nr, eta)

    r = f[0:3].copy()
    ind = f[3:6].copy()
    ke = f[6:9].copy()
    zeta = f[9]
    phi = f[10]
    fs = f[11]
    fd = f[12]
    half_bl = 0.5 * f[13]
    inv_l = 1.0 / ind
    sum_inv_l = inv_l[0] + inv_l[1] + inv_l[2]
    half_v = 0.5 * vdc
    rad2deg = 180.0 / math.pi

    out_i = np.zeros(n_out)
    out_ph = np.zeros((n_out, 3))
    out_cmd = np.zeros(n_out)
    out_pos = np.zeros(n_out)
    out_tm = np.zeros(n_out)
    diag = np.zeros(8)

    cur = np.zeros(3)
    cur[0] = init[1]
    cur[1] = init[2]
    cur[2] = init[3]
    sw = np.ones(3)
    sw[1] = -1.0
    kc = np.zeros(3)
    fj = np.zeros(3)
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
    peak_i = 0.0
    max_di = 0.0
    peak_w = 0.0

    n_steps = n_out * sps
    k_out = 0
    cnt = 0
    acc_i = 0.0
    acc_a = 0.0
    acc_b = 0.0
    acc_c = 0.0
    acc_cmd = 0.0
    acc_pos = 0.0
    acc_tm = 0.0
    for n in range(n_steps):
        t = n * dt
        th_e = pp * th_m
        x0, x1, x2 = phase_angles(th_e)
        if zeta != 0.0:
            ca = math.cos(th_m - phi)
            sa = math.sin(th_m - phi)
            e0 = 1.0 + zeta * ca
            e1 = 1.0 + zeta * (ca * COS_PSI[1] - sa * SIN_PSI[1])
            e2 = 1.0 + zeta * (ca * COS_PSI[2] - sa * SIN_PSI[2])
        else:
            e0 = 1.0
            e1 = 1.0
            e2 = 1.0
        kc[0] = ke[0] * trapezoid(x0) * e0
        kc[1] = ke[1] * trapezoid(x1) * e1
        kc[2] = ke[2] * trapezoid(x2) * e2
        fj[0] = commutation(x0)
        fj[1] = commutation(x1)
        fj[2] = commutation(x2)

        # --- sensors: LVDT and Hall speed ------------------------------------------------
        lvdt += (th_u - lvdt) * a_lvdt
        pos_meas = lvdt
        if quant > 0.0:
            pos_meas = quant * math.floor(lvdt / quant + 0.5)
        # Hall observer: predict with the commanded torque, correct at each exact edge angle
        w_hat += dt * (kt_obs * i_ref_prev - d_hat) / j_obs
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
                th_edge = (hall_k * HALL_SECTOR + hall_h) / pp
            else:
                th_edge = ((hall_k + 1.0) * HALL_SECTOR - hall_h) / pp
            t_int = t - t_edge
            if t_int < dt:
                t_int = dt
            err = th_edge - th_hat
            th_hat = th_edge
            th_last = th_edge
            w_hat += g_w * err / t_int
            d_hat -= g_d * j_obs * err / (t_int * t_int)
            t_edge = t
        else:
            upper = ((hall_k + 1.0) * HALL_SECTOR + hall_h) / pp
            lower = (hall_k * HALL_SECTOR - hall_h) / pp
            if th_hat > upper:      # no edge yet: the rotor is still inside this sector
                th_hat = upper
                w_bound = (upper - th_last) / max(t - t_edge, dt)
                if w_hat > w_bound:
                    w_hat = w_bound
            elif th_hat < lower:
                th_hat = lower
                w_bound = (lower - th_last) / max(t - t_edge, dt)
                if w_hat < w_bound:
                    w_hat = w_bound
        if use_hall:
            w_hall += (w_hat - w_hall) * a_hall
        else:
            w_hall = w_m

        # --- position PID (dead band, filtered derivative, clamping anti-windup) ----------
        e = cmd[n] - pos_meas
        if abs(e) < db:
            e_db = 0.0
        elif e > 0.0:
            e_db = e - db
        else:
            e_db = e + db
        deriv = (e_db - xf) / tau_d            # Kd s/(1 + τD s) realised as (e − LPF e)/τD
        xf += dt * deriv
        w_u_ref = kp * e_db + ki * ith + kd * deriv
        w_ref = _sat(w_u_ref, wmax)
        if w_ref == w_u_ref or e_db * w_u_ref < 0.0:
            ith += dt * e_db
        # --- speed PI (clamping anti-windup) -------------------------------------------
        ew = w_ref - w_hall
        i_u = kpw * ew + kiw * iw
        i_ref = _sat(i_u, imax)
        if i_ref == i_u or ew * i_u < 0.0:
            iw += dt * ew
        i_ref_prev = i_ref

        # --- hysteresis comparators, inverter, floating-neutral RL phases --------------
        tm = kc[0] * cur[0] + kc[1] * cur[1] + kc[2] * cur[2]
        imon = 0.5 * (abs(cur[0]) + abs(cur[1]) + abs(cur[2]))
        if tm < 0.0:
            imon = -imon
        elif tm == 0.0:
            imon = 0.0
        acc_i += imon
        acc_a += cur[0]
        acc_b += cur[1]
        acc_c += cur[2]
        acc_tm += tm
        acc_cmd += cmd[n]
        acc_pos += th_u

        num = 0.0
        for j in range(3):
            iref = i_ref * fj[j]
            if cur[j] < iref - hh:
                sw[j] = 1.0
            elif cur[j] > iref + hh:
                sw[j] = -1.0
            num += (sw[j] * half_v - r[j] * cur[j] - kc[j] * w_m) * inv_l[j]
        vn = num / sum_inv_l
        for j in range(3):
            v = sw[j] * half_v
            di = dt * (v - vn - r[j] * cur[j] - kc[j] * w_m) * inv_l[j]
            inew = cur[j] + di
            e_in += dt * v * 0.5 * (cur[j] + inew)
            e_cu += dt * r[j] * 0.5 * (cur[j] * cur[j] + inew * inew)
            cur[j] = inew
            if abs(di) > max_di:
                max_di = abs(di)
            if abs(inew) > peak_i:
                peak_i = abs(inew)
        e_mech += dt * tm * w_m

        # --- transmission, friction, surface, end stops, F-16 short period -------------
        dz = dead_zone(th_m / nr - th_u, half_bl)
        tt = kt * dz
        if dz != 0.0:
            tt += ct * (w_m / nr - w_u)
        ta = tm - cm * w_m - tt / (nr * eta)
        w_m_new = borello(w_m, ta, fs, fd, jm, dt)
        th_h = 0.0
        if include_hinge:
            th_h = hq * (cha * alpha + chd * th_u)
        w_u += dt * (tt - cu * w_u + th_h) / ju
        th_u += dt * w_u
        if th_u >= thmax and w_u > 0.0:
            th_u = thmax
            w_u = 0.0
        elif th_u <= -thmax and w_u < 0.0:
            th_u = -thmax
            w_u = 0.0
        w_m = w_m_new
        th_m += dt * w_m
        if abs(w_m) > peak_w:
            peak_w = abs(w_m)
        de = th_u * rad2deg
        alpha_new = alpha + dt * (a11 * alpha + a12 * q + b1 * de)
        q += dt * (a21 * alpha + a22 * q + b2 * de)
        alpha = alpha_new

        cnt += 1
        if cnt == sps:
            inv = 1.0 / sps
            out_i[k_out] = acc_i * inv
            out_ph[k_out, 0] = acc_a * inv
            out_ph[k_out, 1] = acc_b * inv
            out_ph[k_out, 2] = acc_c * inv
            out_cmd[k_out] = acc_cmd * inv
            out_pos[k_out] = acc_pos * inv
            out_tm[k_out] = acc_tm * inv
            k_out += 1
            cnt = 0
            acc_i = 0.0
            acc_a = 0.0
            acc_b = 0.0
            acc_c = 0.0
            acc_cmd = 0.0
            acc_pos = 0.0
            acc_tm = 0.0

    diag[0] = peak_i
    diag[1] = max_di
    diag[2] = e_in
    diag[3] = e_cu
    diag[4] = e_mech
    diag[5] = 0.5 * (ind[0] * cur[0] ** 2 + ind[1] * cur[1] ** 2 + ind[2] * cur[2] ** 2)
    diag[6] = peak_w
    diag[7] = n_steps
    return out_i, out_ph, out_cmd, out_pos, out_tm, diag


@njit(cache=True)
def lf_kernel(p: np.ndarray, f: np.ndarray, cmd: np.ndarray, dt: float, sps: int,
              n_out: int, th_m0: float):  # noqa: ANN201 - numba tuple
    """Low-fidelity "monitor" EMA (spec §4): single-phase equivalent BLDC.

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
    """
    vdc = p[0]
    pp = p[1]
    imax = p[2]
    jm = p[4]
    cm = p[5]
    nr = p[6]
    eta = p[7]
    kt = p[8]
    ct = p[9]
    ju = p[10]
    cu = p[11]
    thmax = p[12]
    kp = p[13]
    ki = p[14]
    kd = p[15]
    tau_d = p[16]
    wmax = p[18]
    kpw = p[19]
    kiw = p[20]
    k_load = p[34]

    r0 = f[0]
    r1 = f[1]
    r2 = f[2]
    l0 = f[3]
    l1 = f[4]
    l2 = f[5]
    k0 = f[6]
    k1 = f[7]
    k2 = f[8]
    zeta = f[9]
    phi = f[10]
    fs = f[11]
    fd = f[12]
    half_bl = 0.5 * f[13]

    out_i = np.zeros(n_out)
    out_cmd = np.zeros(n_out)
    out_pos = np.zeros(n_out)
    out_tm = np.zeros(n_out)
    diag = np.zeros(8)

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

    n_steps = n_out * sps
    k_out = 0
    cnt = 0
    acc_i = 0.0
    acc_cmd = 0.0
    acc_pos = 0.0
    acc_tm = 0.0
    for n in range(n_steps):
        x0, x1, x2 = phase_angles(pp * th_m)
        f0 = commutation(x0)
        f1 = commutation(x1)
        f2 = commutation(x2)
        if zeta != 0.0:
            ca = math.cos(th_m - phi)
            sa = math.sin(th_m - phi)
            e0 = 1.0 + zeta * ca
            e1 = 1.0 + zeta * (ca * COS_PSI[1] - sa * SIN_PSI[1])
            e2 = 1.0 + zeta * (ca * COS_PSI[2] - sa * SIN_PSI[2])
        else:
            e0 = 1.0
            e1 = 1.0
            e2 = 1.0
        a0 = abs(f0)
        a1 = abs(f1)
        a2 = abs(f2)
        r_eq = r0 * a0 + r1 * a1 + r2 * a2
        l_eq = l0 * a0 + l1 * a1 + l2 * a2
        k_eq = (f0 * k0 * trapezoid(x0) * e0 + f1 * k1 * trapezoid(x1) * e1
                + f2 * k2 * trapezoid(x2) * e2)

        e = cmd[n] - th_u
        deriv = (e - xf) / tau_d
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
        acc_cmd += cmd[n]
        acc_pos += th_u
        err = i_ref - cur
        v = vdc if err > 0.0 else (-vdc if err < 0.0 else 0.0)
        di = dt * (v - r_eq * cur - k_eq * w_m) / l_eq
        inew = cur + di
        e_in += dt * v * 0.5 * (cur + inew)
        e_cu += dt * r_eq * 0.5 * (cur * cur + inew * inew)
        e_mech += dt * tm * w_m
        cur = inew
        if abs(di) > max_di:
            max_di = abs(di)
        if abs(cur) > peak_i:
            peak_i = abs(cur)

        dz = dead_zone(th_m / nr - th_u, half_bl)
        tt = kt * dz
        if dz != 0.0:
            tt += ct * (w_m / nr - w_u)
        ta = tm - cm * w_m - tt / (nr * eta)
        w_m = borello(w_m, ta, fs, fd, jm, dt)
        w_u += dt * (tt - cu * w_u - k_load * th_u) / ju
        th_u += dt * w_u
        if th_u >= thmax and w_u > 0.0:
            th_u = thmax
            w_u = 0.0
        elif th_u <= -thmax and w_u < 0.0:
            th_u = -thmax
            w_u = 0.0
        th_m += dt * w_m
        if abs(w_m) > peak_w:
            peak_w = abs(w_m)

        cnt += 1
        if cnt == sps:
            inv = 1.0 / sps
            out_i[k_out] = acc_i * inv
            out_cmd[k_out] = acc_cmd * inv
            out_pos[k_out] = acc_pos * inv
            out_tm[k_out] = acc_tm * inv
            k_out += 1
            cnt = 0
            acc_i = 0.0
            acc_cmd = 0.0
            acc_pos = 0.0
            acc_tm = 0.0

    diag[0] = peak_i
    diag[1] = max_di
    diag[2] = e_in
    diag[3] = e_cu
    diag[4] = e_mech
    diag[5] = 0.5 * l_eq * cur * cur
    diag[6] = peak_w
    diag[7] = n_steps
    return out_i, out_cmd, out_pos, out_tm, diag
