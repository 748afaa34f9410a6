# The virtual-force signal of one filter step: how far the observation moved the estimate
# away from the prediction. Large values indicate an external (human) contact.

std_msgs/Header header

# delta = || residual_scaled ||_p, the Minkowski p-distance between corrected and predicted state,
# with positions scaled by position_scale (1000: millimetres, as in the paper).
float64 delta
# The p of the Minkowski distance (10 by default).
float64 p
# Factor applied to the position part of the residual before the norm (1000 = metres to mm).
float64 position_scale
# Corrected minus predicted state mean, unscaled: [dx, dy, dz] in metres, then [dqx, dqy, dqz, dqw].
float64[] residual
# The configured contact threshold on delta.
float64 contact_threshold
# True when delta > contact_threshold.
bool contact
