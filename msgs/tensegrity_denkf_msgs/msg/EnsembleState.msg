# The whole ensemble of the DEnKF after one filter step.
# State vector layout: [x, y, z, qx, qy, qz, qw]: hand-tip position in metres in the base frame
# (REP 103) and orientation as a unit quaternion (x, y, z, w).

std_msgs/Header header

# Number of ensemble members E.
uint32 ensemble_size
# Length S of the state vector (7 on this arm).
uint32 state_dim
# The rate the filter steps at (Hz), as given to the temporal embedding.
float64 rate_hz
# True when this step corrected the prediction with a synchronised observation;
# false when it only predicted (no fresh observation set within the sensor timeout).
bool used_observation

# Ensemble mean, length S (quaternion hemisphere-aligned and renormalised).
float64[] mean
# Full state covariance of the ensemble, S x S, row-major.
float64[] covariance
# Every member, E x S, row-major (member i at [i*S, (i+1)*S)).
float64[] members
