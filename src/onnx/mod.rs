//! ONNX Runtime for the learned DEnKF modules.
//!
//! The runtime is loaded at run time (`ort`'s `load-dynamic`), never downloaded by the build:
//! see [`runtime`] for where the shared library is looked for. A model directory holds four ONNX
//! files and a [`manifest`]; [`OnnxModels`] loads and checks them and implements
//! [`crate::filter::Models`]. A [`rate_bands`] set names a model directory per band of rates.
//! The contract is written down in `models/README.md`.

pub mod manifest;
pub mod masks;
pub mod modules;
pub mod rate_bands;
pub mod runtime;
pub mod session;
pub mod window;

pub use manifest::{
    EstimatorCalibration, FilterCalibration, Manifest, ManifestError, WindowTime, MANIFEST_FILE,
};
pub use masks::{DropoutRule, MaskSampler};
pub use modules::{shared_environment, LoadError, OnnxModels, OnnxOptions, RunTiming};
pub use rate_bands::{
    choose_model_dir, is_model_dir, ChosenBand, ChosenModel, RateBand, RateBands, RateBandsError,
    RATE_BANDS_FILE,
};
pub use runtime::{init_runtime, locate_runtime, RuntimeError, RuntimeLocation, RuntimeSource};
pub use session::{Direction, Optimization, SessionError};
pub use window::{ObservationWindow, WindowError};
