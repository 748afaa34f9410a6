//! ONNX Runtime for the learned DEnKF modules.
//!
//! The runtime is loaded at run time (`ort`'s `load-dynamic`), never downloaded by the build:
//! see [`runtime`] for where the shared library is looked for.

pub mod runtime;

pub use runtime::{init_runtime, locate_runtime, RuntimeError, RuntimeLocation, RuntimeSource};
