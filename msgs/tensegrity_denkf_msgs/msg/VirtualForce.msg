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
# Corrected minus predicted state mean, unscaled: [dx, dy, dz] in metres, then [dqx, dqy, dqz, dqw]
# (then any further state rows, e.g. the tip velocity in m/s).
float64[] residual
# Contact score: the mean position innovation (learned observation minus predicted observation)
# normalised by its covariance (ensemble spread plus the learned observation noise),
# d2 = nu^T S_pp^-1 nu, smoothed over a short exponential window, as sqrt(mean d2 / 3).
# About 1 while the arm moves as the pressures predict; large while something pushes it.
# Held through steps without an observation.
float64 contact_score
# The threshold on contact_score (the model's calibrated one unless the params set another).
float64 contact_threshold
# True when contact_score > contact_threshold.
bool contact
