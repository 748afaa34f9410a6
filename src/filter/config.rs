//! Filter options and the state normalisation.

use crate::filter::error::FilterError;

/// Rows of the position (x, y, z) in the state vector.
pub const POSITION_ROWS: std::ops::Range<usize> = 0..3;
/// First row of the orientation quaternion (qx, qy, qz, qw) in the state vector.
pub const QUATERNION_ROW: usize = 3;
/// The pose occupies the first 7 state rows; any further rows are carried and averaged as is.
pub const POSE_DIM: usize = 7;

/// Per-dimension affine map between the model's normalised units and physical units:
/// `physical = mean + std * model`. Physical positions are metres, the quaternion is (x, y, z, w).
#[derive(Debug, Clone, PartialEq)]
pub struct Normalisation {
    /// Per-dimension mean (physical units), length S.
    pub mean: Vec<f64>,
    /// Per-dimension standard deviation (physical units, > 0), length S.
    pub std: Vec<f64>,
}

impl Normalisation {
    /// The identity map (mean 0, std 1) for `dim` dimensions.
    pub fn identity(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    /// A map from per-dimension mean and std.
    pub fn new(mean: Vec<f64>, std: Vec<f64>) -> Self {
        Self { mean, std }
    }

    /// Physical value of dimension `i` from its model-unit value.
    #[inline]
    pub fn to_physical(&self, i: usize, model: f64) -> f64 {
        self.mean[i] + self.std[i] * model
    }

    /// Model-unit value of dimension `i` from its physical value.
    #[inline]
    pub fn to_model(&self, i: usize, physical: f64) -> f64 {
        (physical - self.mean[i]) / self.std[i]
    }

    fn validate(&self, dim: usize) -> Result<(), FilterError> {
        if self.mean.len() != dim || self.std.len() != dim {
            return Err(invalid(
                "normalisation",
                format!(
                    "mean/std have lengths {}/{}, state_dim is {dim}",
                    self.mean.len(),
                    self.std.len()
                ),
            ));
        }
        if !self.mean.iter().all(|v| v.is_finite()) {
            return Err(invalid("normalisation", "mean is not finite".into()));
        }
        if !self.std.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(invalid(
                "normalisation",
                "std must be finite and > 0".into(),
            ));
        }
        Ok(())
    }
}

/// What `step` estimates with: the DEnKF, or one of its learned parts alone (the baselines an
/// evaluation compares the filter with).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Deserialize, serde::Serialize,
)]
#[serde(rename_all = "snake_case")]
pub enum FilterMode {
    /// Predict with the transition model, correct with the EnKF update (the paper's filter).
    #[default]
    Denkf,
    /// The sensor model alone: each observation's E stochastic sensor outputs are the
    /// ensemble (no transition, no update); without an observation the last one stands.
    SensorOnly,
    /// The transition model alone (open loop): initialised from the first observation, then
    /// predicted only; later observations are ignored.
    OpenLoop,
    /// The differentiable EKF on the same modules (the paper's dEKF baseline): Jacobians of the
    /// deterministic transition and observation models by central differences, Q from the
    /// stochastic transition's spread, R from the noise model (see `filter::ekf`). Needs
    /// E >= 2S + 1 (one batch holds the probes). The members are its sigma points.
    Dekf,
    /// The differentiable particle filter on the same modules (the paper's DPF baseline): the
    /// members are particles through the stochastic transition, weighed by the Gaussian
    /// likelihood of the sensor's output under h and R, resampled and regularised at every
    /// update (see `filter::particle`). E is the particle count.
    Dpf,
}

/// What the contact score measures the estimate against (see [`crate::filter::ContactScore`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactReference {
    /// Where the recent commands alone put the tip (the models' free-motion model), when the
    /// models have one; else the innovation.
    #[default]
    FreeMotion,
    /// The update's prediction: the normalised position innovation.
    Innovation,
}

impl FilterMode {
    /// Every mode, the filter first.
    pub const ALL: [Self; 5] = [
        Self::Denkf,
        Self::SensorOnly,
        Self::OpenLoop,
        Self::Dekf,
        Self::Dpf,
    ];

    /// The mode's name in params files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Denkf => "denkf",
            Self::SensorOnly => "sensor_only",
            Self::OpenLoop => "open_loop",
            Self::Dekf => "dekf",
            Self::Dpf => "dpf",
        }
    }

    /// Whether the mode is a baseline filter with its own calibrated inflation (manifest
    /// `filter.estimators`): the dEKF and the DPF.
    pub fn calibrates_own_inflation(self) -> bool {
        matches!(self, Self::Dekf | Self::Dpf)
    }

    /// The mode named `name` (see [`Self::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }
}

/// Everything a user tunes in the filter core. Build with `FilterConfig::default()` and the
/// `with_*` methods; [`DenkfFilter::new`](crate::filter::DenkfFilter::new) validates it.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    /// Ensemble size E (number of members), at least 2. Default 32 (the paper's).
    pub ensemble_size: usize,
    /// State dimension S, at least 7: (x, y, z, qx, qy, qz, qw) first, extra rows allowed.
    /// Default 7.
    pub state_dim: usize,
    /// Observation dimension O of the sensor/observation models' output. Default 7.
    pub obs_dim: usize,
    /// Map from model units to physical units (metres, unit quaternion), length S each.
    /// Default: identity.
    pub normalisation: Normalisation,
    /// Standard deviation (model units) of the initial members around the initial state,
    /// length S. Default 0.1 in every dimension.
    pub initial_spread: Vec<f64>,
    /// Seed of the filter's own RNG (the initial draw). Default 0.
    pub seed: u64,
    /// Sampling rate f_s (Hz) passed to the transition model. Default 10.
    pub rate_hz: f64,
    /// Exponent p of the Minkowski distance of the virtual force, >= 1 or `f64::INFINITY`.
    /// Default 10 (the paper's).
    pub virtual_force_p: f64,
    /// Factor applied to the position residual before the virtual-force norm; 1000 turns metres
    /// into mm, the units of the paper's delta. Default 1000.
    pub position_scale: f64,
    /// Contact is flagged when the contact score (see [`crate::filter::ContactScore`]) exceeds
    /// this. Default 3 (the shipped models carry a calibrated one in their manifest).
    pub contact_threshold: f64,
    /// Contact thresholds set per rate, `(rate_hz, threshold)` by ascending rate: the filter
    /// flags against the one at its rate, interpolated in ln(rate) between them and held beyond
    /// the ends, so that the stated false-alarm rate holds at every rate (the score's spread in
    /// free motion grows at low rates). Empty (the default): `contact_threshold` at every rate.
    pub contact_threshold_by_rate: Vec<(f64, f64)>,
    /// Time constant (s) of the contact score's exponential window; 0: no smoothing.
    /// Default 0.3.
    pub contact_window_s: f64,
    /// What the contact score measures the estimate against. Default: the free-motion model
    /// when the models have one.
    pub contact_reference: ContactReference,
    /// Whether `step` with an observation initialises an uninitialised filter from the sensor
    /// output (needs O == S). If false, only `initialise_at_pose`/`initialise_at_state` do.
    /// Default true.
    pub init_from_observation: bool,
    /// The estimator: the DEnKF or one of the single-model baselines. Default DEnKF.
    pub mode: FilterMode,
    /// Smallest per-dimension ensemble std (model units) after a step; below, the ensemble
    /// has collapsed and is dropped. Default 1e-9.
    pub min_spread: f64,
    /// Largest per-dimension ensemble std (model units) after a step; above, the ensemble
    /// is diverging and is dropped. Default 100 (a hundred training-data std devs).
    pub max_spread: f64,
    /// Multiplicative inflation of the predicted ensemble per second (>= 1): before each update
    /// the anomalies are scaled, `X <- xbar + lambda (X - xbar)` with
    /// `lambda = inflation_per_s^(1 / rate_hz)`, so the spread the update sees covers the
    /// transition's error that its process noise misses; predict-only steps are not inflated.
    /// Default 1 (none).
    pub inflation_per_s: f64,
    /// Factor on the noise module's R before every update (> 0, finite): the learned R's scale
    /// can be off by orders of magnitude (see README), this sets it. Default 1 (as learned).
    pub noise_scale: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            ensemble_size: 32,
            state_dim: POSE_DIM,
            obs_dim: POSE_DIM,
            normalisation: Normalisation::identity(POSE_DIM),
            initial_spread: vec![0.1; POSE_DIM],
            seed: 0,
            rate_hz: 10.0,
            virtual_force_p: 10.0,
            position_scale: 1000.0,
            contact_threshold: 3.0,
            contact_threshold_by_rate: Vec::new(),
            contact_window_s: 0.3,
            contact_reference: ContactReference::FreeMotion,
            init_from_observation: true,
            mode: FilterMode::Denkf,
            min_spread: 1e-9,
            max_spread: 100.0,
            inflation_per_s: 1.0,
            noise_scale: 1.0,
        }
    }
}

impl FilterConfig {
    /// Set the ensemble size E.
    pub fn with_ensemble_size(mut self, e: usize) -> Self {
        self.ensemble_size = e;
        self
    }

    /// Set S and O. The normalisation and initial spread are reset to their defaults when their
    /// length no longer matches S, so call this before `with_normalisation`/`with_initial_spread`.
    pub fn with_dims(mut self, state_dim: usize, obs_dim: usize) -> Self {
        self.state_dim = state_dim;
        self.obs_dim = obs_dim;
        if self.normalisation.mean.len() != state_dim || self.normalisation.std.len() != state_dim {
            self.normalisation = Normalisation::identity(state_dim);
        }
        if self.initial_spread.len() != state_dim {
            self.initial_spread = vec![0.1; state_dim];
        }
        self
    }

    /// Set the model-to-physical normalisation.
    pub fn with_normalisation(mut self, n: Normalisation) -> Self {
        self.normalisation = n;
        self
    }

    /// Set the initial spread (std per state dimension, model units).
    pub fn with_initial_spread(mut self, spread: Vec<f64>) -> Self {
        self.initial_spread = spread;
        self
    }

    /// Set the seed of the initial draw.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// Set the rate f_s given to the transition model.
    pub fn with_rate_hz(mut self, rate_hz: f64) -> Self {
        self.rate_hz = rate_hz;
        self
    }

    /// Set the virtual-force exponent p.
    pub fn with_virtual_force_p(mut self, p: f64) -> Self {
        self.virtual_force_p = p;
        self
    }

    /// Set the position scale of the virtual-force residual.
    pub fn with_position_scale(mut self, scale: f64) -> Self {
        self.position_scale = scale;
        self
    }

    /// Set what the contact score measures the estimate against.
    pub fn with_contact_reference(mut self, reference: ContactReference) -> Self {
        self.contact_reference = reference;
        self
    }

    /// Set the time constant (s) of the contact score's window.
    pub fn with_contact_window(mut self, seconds: f64) -> Self {
        self.contact_window_s = seconds;
        self
    }

    /// Set the contact threshold on the contact score, the same at every rate (any per-rate
    /// thresholds are dropped).
    pub fn with_contact_threshold(mut self, threshold: f64) -> Self {
        self.contact_threshold = threshold;
        self.contact_threshold_by_rate.clear();
        self
    }

    /// Set contact thresholds per rate, `(rate_hz, threshold)` by ascending rate (see
    /// [`FilterConfig::contact_threshold_at`]); empty: `contact_threshold` at every rate.
    pub fn with_contact_threshold_by_rate(mut self, table: Vec<(f64, f64)>) -> Self {
        self.contact_threshold_by_rate = table;
        self
    }

    /// The contact threshold at `rate_hz`: `contact_threshold` without a per-rate table; else
    /// the table's, linear in ln(rate) between its rates and held beyond its ends.
    pub fn contact_threshold_at(&self, rate_hz: f64) -> f64 {
        let table = &self.contact_threshold_by_rate;
        let (Some(first), Some(last)) = (table.first(), table.last()) else {
            return self.contact_threshold;
        };
        if rate_hz <= first.0 {
            return first.1;
        }
        if rate_hz >= last.0 {
            return last.1;
        }
        let k = table.partition_point(|(r, _)| *r <= rate_hz);
        let ((r0, t0), (r1, t1)) = (table[k - 1], table[k]);
        // w = (ln f - ln f0) / (ln f1 - ln f0), the position of f between the two rates
        let w = (rate_hz / r0).ln() / (r1 / r0).ln();
        t0 + w * (t1 - t0)
    }

    /// Enable or disable initialisation from the first observation.
    pub fn with_init_from_observation(mut self, on: bool) -> Self {
        self.init_from_observation = on;
        self
    }

    /// Set the per-second inflation of the predicted ensemble (>= 1).
    pub fn with_inflation(mut self, per_s: f64) -> Self {
        self.inflation_per_s = per_s;
        self
    }

    /// Set the factor on the noise module's R (> 0).
    pub fn with_noise_scale(mut self, scale: f64) -> Self {
        self.noise_scale = scale;
        self
    }

    /// The factor the anomalies are scaled by after each predict.
    pub fn inflation_per_step(&self) -> f64 {
        self.inflation_per_s.powf(1.0 / self.rate_hz)
    }

    /// Set the healthy band of the per-dimension ensemble std (model units).
    pub fn with_spread_bounds(mut self, min: f64, max: f64) -> Self {
        self.min_spread = min;
        self.max_spread = max;
        self
    }

    /// Set the estimator mode.
    pub fn with_mode(mut self, mode: FilterMode) -> Self {
        self.mode = mode;
        self
    }

    /// Check every field; the error names the field.
    pub fn validate(&self) -> Result<(), FilterError> {
        if self.ensemble_size < 2 {
            return Err(FilterError::EnsembleTooSmall {
                size: self.ensemble_size,
            });
        }
        if self.state_dim < POSE_DIM {
            return Err(invalid(
                "state_dim",
                format!("{} < {POSE_DIM}: the pose needs 7 rows", self.state_dim),
            ));
        }
        if self.obs_dim == 0 {
            return Err(FilterError::EmptyDimension { what: "obs_dim" });
        }
        if !(self.min_spread >= 0.0
            && self.min_spread < self.max_spread
            && self.max_spread.is_finite())
        {
            return Err(invalid(
                "min_spread/max_spread",
                format!(
                    "need 0 <= min_spread < max_spread (finite), got {} and {}",
                    self.min_spread, self.max_spread
                ),
            ));
        }
        if self.mode == FilterMode::SensorOnly && self.obs_dim != self.state_dim {
            return Err(invalid(
                "mode",
                format!(
                    "sensor_only needs the observation in state space (obs_dim {} != state_dim {})",
                    self.obs_dim, self.state_dim
                ),
            ));
        }
        if self.mode == FilterMode::Dekf && self.ensemble_size < 2 * self.state_dim + 1 {
            return Err(invalid(
                "ensemble_size",
                format!(
                    "dekf probes its Jacobians in one batch of E columns: needs E >= 2S + 1 = {}, got {}",
                    2 * self.state_dim + 1,
                    self.ensemble_size
                ),
            ));
        }
        self.normalisation.validate(self.state_dim)?;
        if self.initial_spread.len() != self.state_dim {
            return Err(invalid(
                "initial_spread",
                format!(
                    "length {} != state_dim {}",
                    self.initial_spread.len(),
                    self.state_dim
                ),
            ));
        }
        if !self
            .initial_spread
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
        {
            return Err(invalid("initial_spread", "must be finite and >= 0".into()));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(invalid("rate_hz", format!("{} is not > 0", self.rate_hz)));
        }
        if self.virtual_force_p.is_nan() || self.virtual_force_p < 1.0 {
            return Err(invalid(
                "virtual_force_p",
                format!("{} is not >= 1", self.virtual_force_p),
            ));
        }
        if !(self.position_scale.is_finite() && self.position_scale > 0.0) {
            return Err(invalid(
                "position_scale",
                format!("{} is not > 0", self.position_scale),
            ));
        }
        if !(self.contact_window_s.is_finite() && self.contact_window_s >= 0.0) {
            return Err(invalid(
                "contact_window_s",
                format!("{} is not finite and >= 0", self.contact_window_s),
            ));
        }
        if !(self.noise_scale.is_finite() && self.noise_scale > 0.0) {
            return Err(invalid(
                "noise_scale",
                format!("{} is not a finite factor > 0", self.noise_scale),
            ));
        }
        if !(self.inflation_per_s.is_finite() && self.inflation_per_s >= 1.0) {
            return Err(invalid(
                "inflation_per_s",
                format!("{} is not a finite factor >= 1", self.inflation_per_s),
            ));
        }
        if !(self.contact_threshold.is_finite() && self.contact_threshold > 0.0) {
            return Err(invalid(
                "contact_threshold",
                format!("{} is not a positive number", self.contact_threshold),
            ));
        }
        check_threshold_table(self.contact_threshold_by_rate.iter().copied()).map_err(|fault| {
            invalid(
                "contact_threshold_by_rate",
                format!("entry {}: {fault}", fault.index()),
            )
        })?;
        Ok(())
    }
}

/// What is wrong with a per-rate contact threshold table, `(rate_hz, threshold)` by ascending
/// rate: the one rule for the filter's config and the model manifest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ThresholdTableFault {
    /// Entry `index`'s rate is not finite, > 0 and above the one before.
    Rate { index: usize, rate_hz: f64 },
    /// Entry `index`'s threshold is not finite and > 0.
    Threshold { index: usize, threshold: f64 },
}

impl ThresholdTableFault {
    /// The entry at fault.
    pub fn index(&self) -> usize {
        match *self {
            Self::Rate { index, .. } | Self::Threshold { index, .. } => index,
        }
    }

    /// The entry's part at fault: `rate_hz` or `threshold`.
    pub fn part(&self) -> &'static str {
        match self {
            Self::Rate { .. } => "rate_hz",
            Self::Threshold { .. } => "threshold",
        }
    }
}

impl std::fmt::Display for ThresholdTableFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::Rate { rate_hz, .. } => write!(
                f,
                "rate {rate_hz} Hz is not finite, > 0 and above the one before"
            ),
            Self::Threshold { threshold, .. } => {
                write!(f, "threshold {threshold} is not finite and > 0")
            }
        }
    }
}

/// Check a per-rate contact threshold table: rates finite, > 0 and strictly ascending,
/// thresholds finite and > 0. An empty table is valid (one threshold at every rate).
pub fn check_threshold_table(
    table: impl IntoIterator<Item = (f64, f64)>,
) -> Result<(), ThresholdTableFault> {
    let mut previous_rate = 0.0;
    for (index, (rate_hz, threshold)) in table.into_iter().enumerate() {
        if !(rate_hz.is_finite() && rate_hz > previous_rate) {
            return Err(ThresholdTableFault::Rate { index, rate_hz });
        }
        if !(threshold.is_finite() && threshold > 0.0) {
            return Err(ThresholdTableFault::Threshold { index, threshold });
        }
        previous_rate = rate_hz;
    }
    Ok(())
}

fn invalid(field: &'static str, reason: String) -> FilterError {
    FilterError::InvalidConfig { field, reason }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_contact_threshold_follows_the_rate_in_log_rate() {
        let c = FilterConfig::default()
            .with_contact_threshold(2.0)
            .with_contact_threshold_by_rate(vec![(5.0, 6.0), (10.0, 4.0), (40.0, 2.0)]);
        // Held beyond the ends, exact at the calibrated rates.
        assert_eq!(c.contact_threshold_at(1.0), 6.0);
        assert_eq!(c.contact_threshold_at(5.0), 6.0);
        assert_eq!(c.contact_threshold_at(10.0), 4.0);
        assert_eq!(c.contact_threshold_at(50.0), 2.0);
        // 20 Hz is halfway from 10 to 40 in ln(rate); 7.07 Hz halfway from 5 to 10.
        assert!((c.contact_threshold_at(20.0) - 3.0).abs() < 1e-12);
        assert!((c.contact_threshold_at(50f64.sqrt()) - 5.0).abs() < 1e-12);
        // A threshold set by hand holds at every rate.
        let fixed = c.clone().with_contact_threshold(2.5);
        assert_eq!(fixed.contact_threshold_at(5.0), 2.5);
        assert_eq!(fixed.contact_threshold_at(30.0), 2.5);
        // Without a table, the one threshold.
        assert_eq!(FilterConfig::default().contact_threshold_at(7.0), 3.0);
        c.validate().unwrap();
    }

    #[test]
    fn a_per_rate_table_out_of_order_or_not_positive_is_refused() {
        for table in [
            vec![(10.0, 4.0), (5.0, 6.0)],
            vec![(5.0, 6.0), (5.0, 4.0)],
            vec![(0.0, 6.0)],
            vec![(5.0, f64::NAN)],
            vec![(5.0, -1.0)],
        ] {
            let e = FilterConfig::default()
                .with_contact_threshold_by_rate(table.clone())
                .validate()
                .unwrap_err();
            assert!(
                matches!(
                    e,
                    FilterError::InvalidConfig {
                        field: "contact_threshold_by_rate",
                        ..
                    }
                ),
                "{table:?}: {e}"
            );
        }
    }

    #[test]
    fn the_table_rule_names_the_entry_and_what_is_wrong_with_it() {
        assert_eq!(check_threshold_table([]), Ok(()));
        assert_eq!(check_threshold_table([(5.0, 6.0), (10.0, 4.0)]), Ok(()));
        assert_eq!(
            check_threshold_table([(5.0, 6.0), (5.0, 4.0)]),
            Err(ThresholdTableFault::Rate {
                index: 1,
                rate_hz: 5.0
            })
        );
        assert_eq!(
            check_threshold_table([(5.0, 6.0), (10.0, 0.0)]),
            Err(ThresholdTableFault::Threshold {
                index: 1,
                threshold: 0.0
            })
        );
        let e = FilterConfig::default()
            .with_contact_threshold_by_rate(vec![(5.0, 6.0), (10.0, 0.0)])
            .validate()
            .unwrap_err();
        assert!(e.to_string().contains("entry 1: threshold 0"), "{e}");
    }
}
