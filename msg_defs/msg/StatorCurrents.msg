# One chunk of samples from the actuator (simulator, bench, or bag replay).
# All arrays of one message have the same length.
std_msgs/Header header          # stamp = time of the first sample in this chunk
uint32 manoeuvre_id             # id of the diagnostic manoeuvre these samples belong to; 0 = none
uint32 first_sample             # index of the first sample since the manoeuvre started
float64 sample_rate_hz
string manoeuvre                # name/version of the command profile, e.g. "default@1" (mfdi addition)
uint32 total_samples            # samples in the whole manoeuvre; 0 = unknown (mfdi addition)
float32[] phase_a               # A, stator phase currents
float32[] phase_b
float32[] phase_c
float32[] equivalent_current    # A, I = 0.5(|ia|+|ib|+|ic|)·sign(Tm), box-averaged per sample
float32[] position_command      # rad, surface position command
float32[] position              # rad, measured surface position (LVDT)
