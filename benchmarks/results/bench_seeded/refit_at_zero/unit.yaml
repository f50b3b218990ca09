# mfdi unit calibration (2026-12-21): 6 healthy manoeuvres of ../shared/bench/healthy_unit
# design /tmp/zp/designC.yaml (fixed): vdc = 270, comparator_period = 1e-05, device_drop = 2, adc_bits = 12, adc_full_scale = 25, tau_lvdt = 1e-07, fs0 = 0.10171, fd0 = 0.061026, backlash0 = 0.000315983, backlash_max = 0.00512879
# calibrated (value +- sd, deviation from the design or nominal):
#   l0: 0.00240453 +- 3.7e-05  (-3.82 % +- 1.50 %)
#   ke0: 0.194488 +- 0.00017  (-2.76 % +- 0.08 %)
#   hyst_band: 0.843038 +- 0.014  (-15.70 % +- 1.36 %)
#   kt: 100766 +- 4.6e+03  (-32.82 % +- 3.08 %)
#   ct: 77.8466 +- 5.8  (+1.10 % +- 7.56 %)
#   efficiency: 0.70693 +- 0.024  (-21.45 % +- 2.69 %)
#   ju: 0.766257 +- 0.021  (-23.37 % +- 2.13 %)
#   hinge_hq: 1239.1 +- 44  (-17.39 % +- 2.91 %)
#   r0: 1.25147 +- 0.08  (+4.29 % +- 6.69 %)
#   tau_d: 0.00172711 +- 0.00018  (-13.64 % +- 8.96 %)
# left at the design or nominal value (fixed, or not told apart by the healthy current):
#   jm: correlation +0.994 with ke0 (|C| > 0.9)
#   cm: relative Cramér–Rao sd 0.00699 > 0.005 with the others kept
#   cu: relative Cramér–Rao sd 0.0269 > 0.005 with the others kept
#   c_h_alpha: relative Cramér–Rao sd 0.0173 > 0.005 with the others kept
# fit: chi2/nu 2.752 (nominal set 33.111), 1664 HF runs; sensor noise 0.0659 A
# healthy baseline: applied: chi2/n of the discrepancy current 3.13, phase 34.31 (p = 0), 6 manoeuvres against 64 HF runs
# zero of the fault laws: friction 0.0015 ± 0.0030, backlash 0.0000 ± 0.0006 (fused diagnosis of the calibration's 6 healthy manoeuvres (1, 2, 3, 4, 5, 6))
# held-out adequacy chi2/n per manoeuvre (leave-one-out): 1.53, 1.29, 1.19, 1.42, 1.25, 1.48
# side-car: <this file's stem>.calibration.json; the unit's encoding map: <stem>.map.json
# mfdi EMA parameters (docs/models.md §2); a key left out takes the nominal value.
vdc: 270.0  # [V] [A] DC-link voltage (calibratable): each HF leg switches ±Vdc/2, the LF applies ±Vdc; also sets the HF and LF step limits
pole_pairs: 4  # [-] [A] pole pairs p; θe = p θm
r0: 1.251466936457299  # [Ω] [A] nominal phase resistance R0
l0: 0.0024045288609104492  # [H] [A] nominal effective phase inductance L0 = L − M
ke0: 0.1944883940886889  # [V·s/rad] [A] nominal flat-top phase coupling k_e0 (= N·m/A); kt_eq = 2 k_e0
i_max: 12.0  # [A] [A] current reference limit Imax
hyst_band: 0.8430381185208509  # [A] [A] total hysteresis band h of each phase comparator
jm: 0.0004  # [kg·m²] [A] motor-side inertia Jm (rotor + pinion)
cm: 0.0002  # [N·m·s/rad] [A] motor-side viscous coefficient Cm
fs0: 0.1017099996106397  # [N·m] [A] nominal static (breakaway) friction FS0, motor side
fd0: 0.061025999766383815  # [N·m] [A] nominal dynamic (Coulomb) friction FD0, motor side
gear_ratio: 250.0  # [-] [A] overall ratio N = θm/θu
efficiency: 0.7069296415687361  # [-] [A] transmission efficiency η
kt: 100766.30291886759  # [N·m/rad] [A] output-side transmission stiffness Kt
ct: 77.84663695833609  # [N·m·s/rad] [A] output-side transmission damping Ct
backlash0: 0.0003159827282551051  # [rad] [A] nominal total backlash BL0 (output side)
backlash_max: 0.005128791914267898  # [rad] [A] total backlash at k2 = 1, BLmax
ju: 0.7662573400221192  # [kg·m²] [A] surface (user) inertia Ju about the hinge
cu: 10.0  # [N·m·s/rad] [A] surface viscous coefficient Cu
theta_max: 0.47123889803846897  # [rad] [A] end-stop angle θmax (±27°; command range ±25°)
kp: 6250.0  # [(rad/s)/rad] [A] position PID proportional gain → ω_ref
ki: 0.0  # [(rad/s)/(rad·s)] [A] position PID integral gain
kd: 10.0  # [(rad/s)/(rad/s)] [A] position PID derivative gain
tau_d: 0.0017271140714568505  # [s] [A] position PID derivative filter time constant τD
pos_deadband: 5e-05  # [rad] [A] position-error dead band db (HF only)
omega_max: 500.0  # [rad/s] [A] speed reference saturation ωmax
kpw: 0.312  # [A/(rad/s)] [A] speed PI proportional gain
kiw: 23.4  # [A/rad] [A] speed PI integral gain
tau_lvdt: 1e-07  # [s] [A] LVDT position low-pass time constant (0.2–0.5 ms, docs/models.md §3.6)
lvdt_quant: 0.0  # [rad] [A] LVDT quantisation step (0 = off; §3.6 option 1e-5)
hall_gain_w: 0.5  # [-] [A] Hall speed observer: speed correction gain per edge
hall_gain_d: 0.0  # [-] [A] Hall speed observer: load-torque correction gain per edge
hall_speed: 0.0  # [-] [A] speed feedback: 1 = Hall-edge observer, 0 = ideal ω
tau_hall: 0.0003  # [s] [A] low-pass time constant on the Hall speed estimate (0 = none)
hall_hyst: 0.03490658503988659  # [rad (electrical)] [A] angular hysteresis of the Hall switching edges
hinge_hq: 1239.1003804272138  # [N·m] [A] hinge-moment scale Hq = q̄ S_e c_e (scaled)
c_h_alpha: -0.25  # [1/rad] [A] hinge-moment derivative C_hα
c_h_delta: -0.5  # [1/rad] [A] hinge-moment derivative C_hδ
f16_a11: -1.01887  # [1/s] [C] F-16 short period dα/dt ← α (Stevens & Lewis)
f16_a12: 0.90506  # [-] [C] F-16 short period dα/dt ← q
f16_b1: -0.00215  # [1/(s·deg)] [C] F-16 short period dα/dt ← δe [deg]
f16_a21: 0.82225  # [1/s²] [C] F-16 short period dq/dt ← α
f16_a22: -1.07741  # [1/s] [C] F-16 short period dq/dt ← q
f16_b2: -0.17555  # [1/(s²·deg)] [C] F-16 short period dq/dt ← δe [deg]
k_load_lf: 750.0  # [N·m/rad] [A] LF load stiffness K_L = Hq |C_hδ|
friction_gain: 9.0  # [-] [A] a_f: friction factor 1 + a_f k1
n_short_max: 0.5  # [-] [A] Nmax: shorted-turn fraction at k = 1
ecc_max: 0.5  # [-] [A] ζmax: eccentricity at k6 = 1
comparator_period: 1e-05  # [s] [A] digital current control: the hysteresis comparators are evaluated every T_c and the gate state is held in between (e.g. 1e-5 for 100 kHz; 0 = every step, continuous); a multiple of the HF step
device_drop: 2.0  # [V] [A] forward drop V_f of a conducting inverter device (IGBT or diode): v_j0 = s_j Vdc/2 − V_f sign(i_j) (e.g. about 2 V; 0 = ideal switches)
adc_bits: 12  # [bit] [A] resolution of the current ADC that digitises the measured phase currents and I (e.g. 12; 0 = no quantisation)
adc_full_scale: 25.0  # [A] [A] current ADC input range ±full scale; LSB = 2 full scale / 2^bits
dt_hf: 1e-06  # [s] [A] HF step: ≤ h L_eq/(10 Vdc) ≈ 1.9 µs resolves each band excursion
dt_lf: 1e-05  # [s] [A] LF step (sign-function chattering ≈ Vdc dt / L_eq)
