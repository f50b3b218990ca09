# The diagnosis of one manoeuvre.
std_msgs/Header header
uint32 manoeuvre_id
string map_id                   # the EncodingMap of the diagnosed CompressedSignal
string parameter_hash           # parameter_hash of the unit the diagnosis used (nominal set without a unit)
string[] names                  # friction, backlash, short_circuit_a, short_circuit_b, short_circuit_c, eccentricity, eccentricity_phase
float64[] k                     # identified fault vector, same order as names
float64 discrepancy             # delta* at k
string method                   # EGO | MFEI | NM-MFEI
uint32[] evaluations            # model evaluations per fidelity, low to high
float64 model_cost_s            # wall time spent inside model evaluations
float64 elapsed_s               # wall time of the whole diagnosis
bool converged
float64[] k_std                 # one standard deviation per fault, same order as names; empty = no local stage
float64[] k_low                 # lower end of the 95 % interval of k in [0, 1] (0 where k_i = 0 is not rejected); empty = no local stage
float64[] k_high                # upper end of the 95 % interval of k, clipped to [0, 1]; empty = no local stage
float64 adequacy                # chi2/nu of the residual at k against the noise model (about 1 = explained); NaN = unknown
float64 adequacy_p_value        # P(chi2_nu >= chi2) of that residual; NaN = unknown
