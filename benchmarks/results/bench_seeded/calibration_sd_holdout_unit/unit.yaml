# mfdi unit calibration (2026-12-21): 3 healthy manoeuvres of /work/shared/bench/healthy_unit
# design /work/wt/campaign/config/units/bench_unit_design.yaml (fixed): vdc = 270, comparator_period = 1e-05, device_drop = 2, adc_bits = 12, adc_full_scale = 25, tau_lvdt = 1e-07
# calibrated (value +- sd, deviation from the design or nominal):
#   l0: 0.00233594 +- 3.3e-05  (-6.56 % +- 1.32 %)
#   ke0: 0.195167 +- 0.00012  (-2.42 % +- 0.06 %)
#   hyst_band: 0.974131 +- 0.014  (-2.59 % +- 1.38 %)
#   kt: 136110 +- 2.6e+03  (-9.26 % +- 1.71 %)
#   efficiency: 0.847144 +- 0.015  (-5.87 % +- 1.71 %)
#   ju: 0.989371 +- 0.021  (-1.06 % +- 2.07 %)
#   cu: 13.459 +- 0.98  (+34.59 % +- 9.81 %)
#   hinge_hq: 1482.49 +- 28  (-1.17 % +- 1.84 %)
#   tau_d: 0.00194449 +- 0.00019  (-2.78 % +- 9.73 %)
#   cm: 0.0002 +- 1.5e-05  (+0.00 % +- 7.26 %)
# left at the design or nominal value (fixed, or not told apart by the healthy current):
#   r0: relative Cramér–Rao sd 0.00929 > 0.005 with the others kept
#   jm: correlation +0.994 with ke0 (|C| > 0.9)
#   fs0: relative Cramér–Rao sd 0.0113 > 0.005 with the others kept
#   fd0: relative Cramér–Rao sd 0.00737 > 0.005 with the others kept
#   ct: relative Cramér–Rao sd 0.0058 > 0.005 with the others kept
#   backlash0: relative Cramér–Rao sd 0.00525 > 0.005 with the others kept
#   c_h_alpha: relative Cramér–Rao sd 0.00622 > 0.005 with the others kept
# fit: chi2/nu 1.824 (nominal set 22.486), 1768 HF runs; sensor noise 0.0512 A
# healthy baseline: applied: chi2/n of the discrepancy current 1.89, phase 9.49 (p = 0), 3 manoeuvres against 64 HF runs
# zero of the fault laws: friction 0.0000 ± 0.0122, backlash 0.0202 ± 0.0047 (fused diagnosis of the calibration's 3 healthy manoeuvres (1, 2, 3))
# held-out adequacy chi2/n per manoeuvre (leave-one-out): 1.55, 1.41, 1.05
# side-car: <this file's stem>.calibration.json; the unit's encoding map: <stem>.map.json
# mfdi EMA parameters (docs/models.md §2); a key left out takes the nominal value.
vdc: 270.0  # [V] [A] DC-link voltage (calibratable): each HF leg switches ±Vdc/2, the LF applies ±Vdc; also sets the HF and LF step limits
pole_pairs: 4  # [-] [A] pole pairs p; θe = p θm
r0: 1.2  # [Ω] [A] nominal phase resistance R0
l0: 0.0023359364196813147  # [H] [A] nominal effective phase inductance L0 = L − M
ke0: 0.19516660188168397  # [V·s/rad] [A] nominal flat-top phase coupling k_e0 (= N·m/A); kt_eq = 2 k_e0
i_max: 12.0  # [A] [A] current reference limit Imax
hyst_band: 0.9741306966420169  # [A] [A] total hysteresis band h of each phase comparator
jm: 0.0004  # [kg·m²] [A] motor-side inertia Jm (rotor + pinion)
cm: 0.0002  # [N·m·s/rad] [A] motor-side viscous coefficient Cm
fs0: 0.1  # [N·m] [A] nominal static (breakaway) friction FS0, motor side
fd0: 0.06  # [N·m] [A] nominal dynamic (Coulomb) friction FD0, motor side
gear_ratio: 250.0  # [-] [A] overall ratio N = θm/θu
efficiency: 0.847144456086067  # [-] [A] transmission efficiency η
kt: 136109.9722060011  # [N·m/rad] [A] output-side transmission stiffness Kt
ct: 77.0  # [N·m·s/rad] [A] output-side transmission damping Ct
backlash0: 0.0002  # [rad] [A] nominal total backlash BL0 (output side)
backlash_max: 0.005  # [rad] [A] total backlash at k2 = 1, BLmax
ju: 0.989370616589968  # [kg·m²] [A] surface (user) inertia Ju about the hinge
cu: 13.459046372655273  # [N·m·s/rad] [A] surface viscous coefficient Cu
theta_max: 0.47123889803846897  # [rad] [A] end-stop angle θmax (±27°; command range ±25°)
kp: 6250.0  # [(rad/s)/rad] [A] position PID proportional gain → ω_ref
ki: 0.0  # [(rad/s)/(rad·s)] [A] position PID integral gain
kd: 10.0  # [(rad/s)/(rad/s)] [A] position PID derivative gain
tau_d: 0.0019444941294178518  # [s] [A] position PID derivative filter time constant τD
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
hinge_hq: 1482.4926783612727  # [N·m] [A] hinge-moment scale Hq = q̄ S_e c_e (scaled)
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
