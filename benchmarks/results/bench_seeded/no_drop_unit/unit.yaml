# mfdi unit calibration (2026-12-21): 6 healthy manoeuvres of /work/shared/bench/healthy_unit
# design /tmp/ut/design_v2.yaml (fixed): vdc = 270, comparator_period = 1e-05, adc_bits = 12, adc_full_scale = 25, tau_lvdt = 1e-07
# calibrated (value +- sd, deviation from the design or nominal):
#   r0: 1.26972 +- 0.042  (+5.81 % +- 3.53 %)
#   l0: 0.00241409 +- 3.6e-05  (-3.44 % +- 1.45 %)
#   ke0: 0.195199 +- 0.00017  (-2.40 % +- 0.09 %)
#   hyst_band: 1.00736 +- 0.016  (+0.74 % +- 1.59 %)
#   cm: 0.000230979 +- 8.4e-06  (+15.49 % +- 4.19 %)
#   fs0: 0.101 +- 0.0052  (+1.00 % +- 5.24 %)
#   kt: 132962 +- 4e+03  (-11.36 % +- 2.69 %)
#   ct: 79.4576 +- 4.2  (+3.19 % +- 5.50 %)
#   backlash0: 0.000195099 +- 8.5e-06  (-2.45 % +- 4.24 %)
#   efficiency: 0.81342 +- 0.021  (-9.62 % +- 2.34 %)
#   ju: 0.976707 +- 0.028  (-2.33 % +- 2.76 %)
#   cu: 11.3457 +- 0.5  (+13.46 % +- 5.01 %)
#   hinge_hq: 1455.29 +- 38  (-2.98 % +- 2.53 %)
#   c_h_alpha: -0.270941 +- 0.0098  (+8.38 % +- 3.93 %)
#   tau_d: 0.00200572 +- 7.7e-05  (+0.29 % +- 3.86 %)
#   fd0: 0.0559382 +- 0.0024  (-6.77 % +- 4.01 %)
# left at the design or nominal value (fixed, or not told apart by the healthy current):
#   jm: correlation +0.993 with ke0 (|C| > 0.9)
#   device_drop: 0 in the base set: a relative deviation needs another value (state it in the unit's design to use it)
# fit: chi2/nu 1.559 (nominal set 36.879), 1848 HF runs; sensor noise 0.0000 A
# healthy baseline: applied: chi2/n of the discrepancy current 2.04, phase 19.94 (p = 0), 6 manoeuvres against 64 HF runs
# side-car: <this file's stem>.calibration.json; the unit's encoding map: <stem>.map.json
# mfdi EMA parameters (docs/models.md §2); a key left out takes the nominal value.
vdc: 270.0  # [V] [A] DC-link voltage (calibratable): each HF leg switches ±Vdc/2, the LF applies ±Vdc; also sets the HF and LF step limits
pole_pairs: 4  # [-] [A] pole pairs p; θe = p θm
r0: 1.269724072378137  # [Ω] [A] nominal phase resistance R0
l0: 0.002414088453765579  # [H] [A] nominal effective phase inductance L0 = L − M
ke0: 0.19519891935937006  # [V·s/rad] [A] nominal flat-top phase coupling k_e0 (= N·m/A); kt_eq = 2 k_e0
i_max: 12.0  # [A] [A] current reference limit Imax
hyst_band: 1.0073560702679651  # [A] [A] total hysteresis band h of each phase comparator
jm: 0.0004  # [kg·m²] [A] motor-side inertia Jm (rotor + pinion)
cm: 0.0002309789855360351  # [N·m·s/rad] [A] motor-side viscous coefficient Cm
fs0: 0.10100021574120924  # [N·m] [A] nominal static (breakaway) friction FS0, motor side
fd0: 0.05593822385044811  # [N·m] [A] nominal dynamic (Coulomb) friction FD0, motor side
gear_ratio: 250.0  # [-] [A] overall ratio N = θm/θu
efficiency: 0.8134198334938573  # [-] [A] transmission efficiency η
kt: 132961.53654061892  # [N·m/rad] [A] output-side transmission stiffness Kt
ct: 79.45760428144868  # [N·m·s/rad] [A] output-side transmission damping Ct
backlash0: 0.0001950988822443302  # [rad] [A] nominal total backlash BL0 (output side)
backlash_max: 0.005  # [rad] [A] total backlash at k2 = 1, BLmax
ju: 0.9767072250491393  # [kg·m²] [A] surface (user) inertia Ju about the hinge
cu: 11.345661140862152  # [N·m·s/rad] [A] surface viscous coefficient Cu
theta_max: 0.47123889803846897  # [rad] [A] end-stop angle θmax (±27°; command range ±25°)
kp: 6250.0  # [(rad/s)/rad] [A] position PID proportional gain → ω_ref
ki: 0.0  # [(rad/s)/(rad·s)] [A] position PID integral gain
kd: 10.0  # [(rad/s)/(rad/s)] [A] position PID derivative gain
tau_d: 0.002005721919392386  # [s] [A] position PID derivative filter time constant τD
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
hinge_hq: 1455.2851039077932  # [N·m] [A] hinge-moment scale Hq = q̄ S_e c_e (scaled)
c_h_alpha: -0.2709412604188709  # [1/rad] [A] hinge-moment derivative C_hα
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
device_drop: 0.0  # [V] [A] forward drop V_f of a conducting inverter device (IGBT or diode): v_j0 = s_j Vdc/2 − V_f sign(i_j) (e.g. about 2 V; 0 = ideal switches)
adc_bits: 12  # [bit] [A] resolution of the current ADC that digitises the measured phase currents and I (e.g. 12; 0 = no quantisation)
adc_full_scale: 25.0  # [A] [A] current ADC input range ±full scale; LSB = 2 full scale / 2^bits
dt_hf: 1e-06  # [s] [A] HF step: ≤ h L_eq/(10 Vdc) ≈ 1.9 µs resolves each band excursion
dt_lf: 1e-05  # [s] [A] LF step (sign-function chattering ≈ Vdc dt / L_eq)
