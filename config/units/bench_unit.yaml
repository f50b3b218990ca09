# mfdi unit calibration (2026-12-19): 6 healthy manoeuvres of ../shared/bench/healthy_unit
# calibrated (value +- sd, deviation from nominal):
#   ke0: 0.195266 +- 9.4e-05  (-2.37 % +- 0.05 %)
#   kt: 125525 +- 1.4e+03  (-16.32 % +- 0.96 %)
#   ju: 0.956457 +- 0.0063  (-4.35 % +- 0.63 %)
#   hinge_hq: 1577.84 +- 5  (+5.19 % +- 0.33 %)
#   cu: 13.5426 +- 0.19  (+35.43 % +- 1.93 %)
#   r0: 1.10098 +- 0.044  (-8.25 % +- 3.68 %)
#   ct: 86.142 +- 4.9  (+11.87 % +- 6.38 %)
# left nominal (the healthy current does not tell them apart):
#   l0: relative Cramér–Rao sd 0.00535 > 0.005 with the others kept
#   hyst_band: relative Cramér–Rao sd 0.00824 > 0.005 with the others kept
#   jm: correlation +0.996 with ke0 (|C| > 0.9)
#   cm: relative Cramér–Rao sd 0.0212 > 0.005 with the others kept
#   fs0: relative Cramér–Rao sd 0.0161 > 0.005 with the others kept
#   fd0: relative Cramér–Rao sd 0.006 > 0.005 with the others kept
#   backlash0: relative Cramér–Rao sd 0.00739 > 0.005 with the others kept
#   efficiency: relative Cramér–Rao sd 0.0166 > 0.005 with the others kept
#   c_h_alpha: relative Cramér–Rao sd 0.0252 > 0.005 with the others kept
# fit: chi2/nu 2.540 (nominal set 26.406), 1520 HF runs; sensor noise 0.0525 A
# healthy baseline: applied: chi2/n of the discrepancy current 3.34, phase 114.46 (p = 0), 6 manoeuvres against 64 HF runs
# side-car: <this file's stem>.calibration.json; the unit's encoding map: <stem>.map.json
# mfdi EMA parameters (spec ema_models.md §2); every key is required.
vdc: 270.0  # [V] [A] HVDC bus voltage; each leg switches ±Vdc/2
pole_pairs: 4  # [-] [A] pole pairs p; θe = p θm
r0: 1.1009821280300407  # [Ω] [A] nominal phase resistance R0
l0: 0.0025  # [H] [A] nominal effective phase inductance L0 = L − M
ke0: 0.19526646252180097  # [V·s/rad] [A] nominal flat-top phase coupling k_e0 (= N·m/A); kt_eq = 2 k_e0
i_max: 12.0  # [A] [A] current reference limit Imax
hyst_band: 1.0  # [A] [A] total hysteresis band h of each phase comparator
jm: 0.0004  # [kg·m²] [A] motor-side inertia Jm (rotor + pinion)
cm: 0.0002  # [N·m·s/rad] [A] motor-side viscous coefficient Cm
fs0: 0.1  # [N·m] [A] nominal static (breakaway) friction FS0, motor side
fd0: 0.06  # [N·m] [A] nominal dynamic (Coulomb) friction FD0, motor side
gear_ratio: 250.0  # [-] [A] overall ratio N = θm/θu
efficiency: 0.9  # [-] [A] transmission efficiency η
kt: 125525.20853008999  # [N·m/rad] [A] output-side transmission stiffness Kt
ct: 86.14203353110945  # [N·m·s/rad] [A] output-side transmission damping Ct
backlash0: 0.0002  # [rad] [A] nominal total backlash BL0 (output side)
backlash_max: 0.005  # [rad] [A] total backlash at k2 = 1, BLmax
ju: 0.9564570359053333  # [kg·m²] [A] surface (user) inertia Ju about the hinge
cu: 13.542587976910143  # [N·m·s/rad] [A] surface viscous coefficient Cu
theta_max: 0.47123889803846897  # [rad] [A] end-stop angle θmax (±27°; command range ±25°)
kp: 6250.0  # [(rad/s)/rad] [A] position PID proportional gain → ω_ref
ki: 0.0  # [(rad/s)/(rad·s)] [A] position PID integral gain
kd: 10.0  # [(rad/s)/(rad/s)] [A] position PID derivative gain
tau_d: 0.002  # [s] [A] position PID derivative filter time constant τD
pos_deadband: 5e-05  # [rad] [A] position-error dead band db (HF only)
omega_max: 500.0  # [rad/s] [A] speed reference saturation ωmax
kpw: 0.312  # [A/(rad/s)] [A] speed PI proportional gain
kiw: 23.4  # [A/rad] [A] speed PI integral gain
tau_lvdt: 0.0003  # [s] [A] LVDT position low-pass time constant (spec 0.2–0.5 ms)
lvdt_quant: 0.0  # [rad] [A] LVDT quantisation step (0 = off; spec option 1e-5)
hall_gain_w: 0.5  # [-] [A] Hall speed observer: speed correction gain per edge
hall_gain_d: 0.0  # [-] [A] Hall speed observer: load-torque correction gain per edge
hall_speed: 0.0  # [-] [A] speed feedback: 1 = Hall-edge observer, 0 = ideal ω
tau_hall: 0.0003  # [s] [A] low-pass time constant on the Hall speed estimate (0 = none)
hall_hyst: 0.03490658503988659  # [rad (electrical)] [A] angular hysteresis of the Hall switching edges
hinge_hq: 1577.8365318019999  # [N·m] [A] hinge-moment scale Hq = q̄ S_e c_e (scaled)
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
dt_hf: 1e-06  # [s] [A] HF step: ≤ h L_eq/(10 Vdc) ≈ 1.9 µs resolves each band excursion
dt_lf: 1e-05  # [s] [A] LF step (sign-function chattering ≈ Vdc dt / L_eq)
