# Research input (docs/bench.md §4b, "Measured, not adopted"): config/units/bench_unit_design.yaml
# with FS0, FD0 scaled by 1 + a_f z1 and BL0, BLmax moved by z2 (BLmax - BL0), z the zero point
# of benchmarks/results/bench_seeded/zero_unit (the last four lines), so that a recalibration on
# I fits the other parameters around the unit's zero.
# The bench unit as designed: what its data sheet states (docs/bench.md, "Data sheet").
# A unit file states only what differs from the nominal set (docs/models.md §2); every key
# written here is a design value that the calibration keeps fixed. The rest of the candidate
# set (mfdi_core/fdi/parameter_model.py CANDIDATES: motor, transmission, load, the remaining
# sensor and controller timing) is calibrated on the healthy runs, as far as they identify it
# (mfdi calibrate --bag HEALTHY --design config/units/bench_unit_design.yaml --out unit.yaml).
vdc: 270.0                 # [V] DC link, 270 V nominal
comparator_period: 1.0e-5  # [s] digital current control: comparators evaluated at 100 kHz
device_drop: 2.0           # [V] IGBT/diode forward drop, data sheet typical (1.5-2.5 V)
adc_bits: 12               # [bit] current sensing: 12-bit ...
adc_full_scale: 25.0       # [A] ... over +-25 A
tau_lvdt: 1.0e-7           # [s] LVDT bandwidth > 10 kHz: no lag worth modelling (the model
                           #     needs tau > 0; 0.1 us against the 1 us HF step is none)
fs0: 0.1017099996106397
fd0: 0.061025999766383815
backlash0: 0.0003159827282551051
backlash_max: 0.005128791914267898
