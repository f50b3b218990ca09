# One diagnostic manoeuvre after the offline DMD-SOM encoding map.
std_msgs/Header header
uint32 manoeuvre_id
string map_id                   # content hash of the EncodingMap that produced it
string parameter_hash           # parameter_hash of the unit's EMAParameters (nominal set without a unit); '' = not stated
uint32[] sample_indices         # x_hat, indices into the manoeuvre's sample grid
float64[] values                # y_hat(x_hat)
