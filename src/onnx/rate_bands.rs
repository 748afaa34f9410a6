//! A rate-band set: `bands.json` in a directory of its own, naming one model directory per band
//! of filter rates, so that one `filter.model_dir` gives every rate the model trained for it.
//!
//! ```json
//! { "format_version": 1, "name": "denkf-pe-te-bands", "description": "...",
//!   "bands": [ { "from_hz": 0, "model_dir": "../low" },
//!              { "from_hz": 25, "model_dir": "../high" } ] }
//! ```
//!
//! A band runs from its `from_hz` (inclusive) up to the next band's (exclusive); the first starts
//! at 0, so every rate has a model. A relative `model_dir` is taken from the set's directory.
//! Each band is a complete model directory (its own manifest, calibration and contact
//! thresholds); a set never names another set. [`choose_model_dir`] turns a `model_dir` (a model
//! or a set) and the filter's rate into the model directory to load.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::manifest::MANIFEST_FILE;

/// The band set's file name inside its directory.
pub const RATE_BANDS_FILE: &str = "bands.json";
/// The band-set format version this crate reads.
pub const RATE_BANDS_FORMAT_VERSION: u32 = 1;

/// A problem with a band set, or with a `model_dir` that is neither a model nor a set.
#[derive(Debug, thiserror::Error)]
pub enum RateBandsError {
    /// The file could not be read.
    #[error("cannot read rate-band set {}: {source}", path.display())]
    Io {
        /// The `bands.json` path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The JSON is malformed or does not have the set's fields.
    #[error("rate-band set {} is not valid: {source}", path.display())]
    Parse {
        /// The `bands.json` path.
        path: PathBuf,
        /// serde_json's error (with line and column).
        #[source]
        source: serde_json::Error,
    },
    /// A field is out of its range or disagrees with another.
    #[error("rate-band set {}: {reason}", path.display())]
    Invalid {
        /// The `bands.json` path.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The directory holds neither a manifest nor a band set, or both.
    #[error("{}: {reason}", dir.display())]
    NotAModel {
        /// The directory.
        dir: PathBuf,
        /// What it holds.
        reason: String,
    },
}

/// One band of a set: the model for rates from `from_hz` up to the next band's.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateBand {
    /// The lowest rate of the band, in Hz (inclusive).
    pub from_hz: f64,
    /// The band's model directory; relative paths are taken from the set's directory.
    pub model_dir: PathBuf,
}

/// A band set, as read from `bands.json`, with its bands' directories resolved.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateBands {
    /// [`RATE_BANDS_FORMAT_VERSION`].
    pub format_version: u32,
    /// The set's name (reported beside the chosen band's model name).
    pub name: String,
    /// What the set is, for a reader.
    #[serde(default)]
    pub description: String,
    /// The bands, by `from_hz` ascending, the first from 0.
    pub bands: Vec<RateBand>,
}

impl RateBands {
    /// Read and check `dir/bands.json`; every band must be a model directory.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, RateBandsError> {
        let dir = dir.as_ref();
        let path = dir.join(RATE_BANDS_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| RateBandsError::Io {
            path: path.clone(),
            source,
        })?;
        let mut set = Self::from_json(&text, &path)?;
        for (k, band) in set.bands.iter_mut().enumerate() {
            band.model_dir = joined(dir, &band.model_dir);
            let holds = |file: &str| band.model_dir.join(file).is_file();
            if holds(RATE_BANDS_FILE) {
                return Err(invalid(
                    &path,
                    format!("band {k} names another rate-band set"),
                ));
            }
            if !holds(MANIFEST_FILE) {
                return Err(invalid(
                    &path,
                    format!(
                        "band {k}'s model_dir {} has no {MANIFEST_FILE}",
                        band.model_dir.display()
                    ),
                ));
            }
        }
        Ok(set)
    }

    /// Parse and check a set's text (its directories as written); `path` names it in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, RateBandsError> {
        let set: RateBands =
            serde_json::from_str(text).map_err(|source| RateBandsError::Parse {
                path: path.to_path_buf(),
                source,
            })?;
        set.validate(path)?;
        Ok(set)
    }

    fn validate(&self, path: &Path) -> Result<(), RateBandsError> {
        if self.format_version != RATE_BANDS_FORMAT_VERSION {
            return Err(invalid(
                path,
                format!(
                    "format_version {}; this build reads version {RATE_BANDS_FORMAT_VERSION}",
                    self.format_version
                ),
            ));
        }
        if self.name.trim().is_empty() {
            return Err(invalid(path, "`name` must not be empty".into()));
        }
        let Some(first) = self.bands.first() else {
            return Err(invalid(path, "`bands` is empty".into()));
        };
        if first.from_hz != 0.0 {
            return Err(invalid(
                path,
                format!(
                    "band 0 starts at {} Hz: the first band starts at 0, so that every rate has a model",
                    first.from_hz
                ),
            ));
        }
        for (k, band) in self.bands.iter().enumerate() {
            if !band.from_hz.is_finite() {
                return Err(invalid(path, format!("band {k}'s from_hz is not finite")));
            }
            if band.model_dir.as_os_str().is_empty() {
                return Err(invalid(path, format!("band {k}'s model_dir is empty")));
            }
        }
        for (k, pair) in self.bands.windows(2).enumerate() {
            if pair[1].from_hz <= pair[0].from_hz {
                return Err(invalid(
                    path,
                    format!(
                        "band {} starts at {} Hz, not above band {k}'s {} Hz",
                        k + 1,
                        pair[1].from_hz,
                        pair[0].from_hz
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The index of the band holding `rate_hz` (> 0): the last that starts at or below it.
    pub fn band_index(&self, rate_hz: f64) -> usize {
        self.bands
            .iter()
            .rposition(|b| b.from_hz <= rate_hz)
            .unwrap_or(0)
    }

    /// The rate where band `index` ends (exclusive), `None` for the last band.
    pub fn to_hz(&self, index: usize) -> Option<f64> {
        self.bands.get(index + 1).map(|b| b.from_hz)
    }
}

/// `dir` joined with `rel`, each `..` taking off the component before it where there is one
/// (`models/set/../low` is `models/low`), without touching the file system.
fn joined(dir: &Path, rel: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for part in dir.join(rel).components() {
        match part {
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

fn invalid(path: &Path, reason: String) -> RateBandsError {
    RateBandsError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}

/// The band of a set a model was chosen from.
#[derive(Debug, Clone, PartialEq)]
pub struct ChosenBand {
    /// The set's name.
    pub set_name: String,
    /// The set's directory.
    pub set_dir: PathBuf,
    /// The band's lowest rate (inclusive), Hz.
    pub from_hz: f64,
    /// The band's end (exclusive), Hz; `None` for the last band.
    pub to_hz: Option<f64>,
}

impl fmt::Display for ChosenBand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.to_hz {
            Some(to) => write!(f, "the {}-{to} Hz band", self.from_hz)?,
            None => write!(f, "the {} Hz and up band", self.from_hz)?,
        }
        write!(f, " of {} ({})", self.set_name, self.set_dir.display())
    }
}

/// The model directory a `model_dir` gives at a rate, and the band it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ChosenModel {
    /// The model directory to load (it holds a manifest).
    pub dir: PathBuf,
    /// The band, where `model_dir` is a band set.
    pub band: Option<ChosenBand>,
}

/// Whether `dir` holds a model (a manifest) or a band set.
pub fn is_model_dir(dir: &Path) -> bool {
    dir.join(MANIFEST_FILE).is_file() || dir.join(RATE_BANDS_FILE).is_file()
}

/// `dir` itself where it holds a model's manifest; the model of the band holding `rate_hz`
/// where it holds a band set. A directory with both, or neither, is an error.
pub fn choose_model_dir(dir: &Path, rate_hz: f64) -> Result<ChosenModel, RateBandsError> {
    let (model, set) = (
        dir.join(MANIFEST_FILE).is_file(),
        dir.join(RATE_BANDS_FILE).is_file(),
    );
    match (model, set) {
        (true, false) => Ok(ChosenModel {
            dir: dir.to_path_buf(),
            band: None,
        }),
        (false, true) => {
            let set = RateBands::load(dir)?;
            let k = set.band_index(rate_hz);
            Ok(ChosenModel {
                dir: set.bands[k].model_dir.clone(),
                band: Some(ChosenBand {
                    from_hz: set.bands[k].from_hz,
                    to_hz: set.to_hz(k),
                    set_name: set.name,
                    set_dir: dir.to_path_buf(),
                }),
            })
        }
        (true, true) => Err(RateBandsError::NotAModel {
            dir: dir.to_path_buf(),
            reason: format!(
                "holds both {MANIFEST_FILE} and {RATE_BANDS_FILE}: a directory is a model or a \
                 rate-band set, not both"
            ),
        }),
        (false, false) => Err(RateBandsError::NotAModel {
            dir: dir.to_path_buf(),
            reason: format!("no {MANIFEST_FILE} (a model) nor {RATE_BANDS_FILE} (a rate-band set)"),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(dir: &Path, name: &str) -> PathBuf {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(MANIFEST_FILE), "{}").unwrap();
        d
    }

    fn set(dir: &Path, bands: &str) -> PathBuf {
        let d = dir.join("set");
        std::fs::create_dir_all(&d).unwrap();
        let text = format!(r#"{{"format_version": 1, "name": "two", "bands": {bands}}}"#);
        std::fs::write(d.join(RATE_BANDS_FILE), text).unwrap();
        d
    }

    const TWO: &str = r#"[{"from_hz": 0, "model_dir": "../low"},
                          {"from_hz": 25, "model_dir": "../high"}]"#;

    #[test]
    fn a_rate_gets_the_band_that_starts_at_or_below_it() {
        let tmp = tempfile::tempdir().unwrap();
        let (low, high) = (model(tmp.path(), "low"), model(tmp.path(), "high"));
        let dir = set(tmp.path(), TWO);
        for (rate, want, from, to) in [
            (5.0, &low, 0.0, Some(25.0)),
            (24.9, &low, 0.0, Some(25.0)),
            (25.0, &high, 25.0, None),
            (200.0, &high, 25.0, None),
        ] {
            let chosen = choose_model_dir(&dir, rate).unwrap();
            assert_eq!(
                chosen.dir.canonicalize().unwrap(),
                want.canonicalize().unwrap()
            );
            let band = chosen.band.unwrap();
            assert_eq!((band.from_hz, band.to_hz), (from, to), "{rate} Hz");
            assert_eq!(band.set_name, "two");
        }
        for (rate, want) in [(30.0, "the 25 Hz and up band"), (10.0, "the 0-25 Hz band")] {
            let band = choose_model_dir(&dir, rate).unwrap().band.unwrap();
            let text = band.to_string();
            assert!(text.starts_with(&format!("{want} of two (")), "{text}");
        }
    }

    #[test]
    fn a_band_directory_is_named_without_dot_dots() {
        let tmp = tempfile::tempdir().unwrap();
        model(tmp.path(), "low");
        model(tmp.path(), "high");
        let chosen = choose_model_dir(&set(tmp.path(), TWO), 30.0).unwrap();
        assert_eq!(chosen.dir, tmp.path().join("high"));
        assert_eq!(
            joined(Path::new("models/set"), Path::new("../low")),
            Path::new("models/low")
        );
        assert_eq!(
            joined(Path::new("set"), Path::new("../../low")),
            Path::new("../low")
        );
        assert_eq!(
            joined(Path::new("set"), Path::new("/abs/low")),
            Path::new("/abs/low")
        );
    }

    #[test]
    fn a_model_directory_is_its_own_choice() {
        let tmp = tempfile::tempdir().unwrap();
        let low = model(tmp.path(), "low");
        let chosen = choose_model_dir(&low, 30.0).unwrap();
        assert_eq!((chosen.dir, chosen.band), (low, None));
    }

    #[test]
    fn bad_sets_and_directories_are_refused_with_the_reason() {
        let tmp = tempfile::tempdir().unwrap();
        model(tmp.path(), "low");
        let cases = [
            (r#"[]"#, "`bands` is empty"),
            (
                r#"[{"from_hz": 5, "model_dir": "../low"}]"#,
                "band 0 starts at 5 Hz",
            ),
            (
                r#"[{"from_hz": 0, "model_dir": "../low"}, {"from_hz": 0, "model_dir": "../low"}]"#,
                "band 1 starts at 0 Hz, not above band 0's 0 Hz",
            ),
            (
                r#"[{"from_hz": 0, "model_dir": "../none"}]"#,
                "band 0's model_dir",
            ),
            (
                r#"[{"from_hz": 0, "model_dir": "../set"}]"#,
                "band 0 names another rate-band set",
            ),
            (
                r#"[{"from_hz": 0, "dir": "../low"}]"#,
                "unknown field `dir`",
            ),
        ];
        for (bands, want) in cases {
            let dir = set(tmp.path(), bands);
            let e = choose_model_dir(&dir, 10.0).unwrap_err().to_string();
            assert!(e.contains(want), "{bands}: {e}");
        }
        let empty = tmp.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        let e = choose_model_dir(&empty, 10.0).unwrap_err().to_string();
        assert!(
            e.contains("no manifest.json (a model) nor bands.json"),
            "{e}"
        );
        let both = model(tmp.path(), "both");
        std::fs::write(both.join(RATE_BANDS_FILE), "{}").unwrap();
        let e = choose_model_dir(&both, 10.0).unwrap_err().to_string();
        assert!(e.contains("holds both"), "{e}");
        let e = RateBands::from_json(
            r#"{"format_version": 2, "name": "x", "bands": []}"#,
            Path::new("b.json"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("format_version 2; this build reads version 1"),
            "{e}"
        );
    }
}
