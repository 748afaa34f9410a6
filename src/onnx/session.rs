//! One ONNX Runtime session per module, checked against its manifest entry, with every input and
//! output tensor allocated once.
//!
//! What `ort` 2.0.0-rc.15 allocates per `run` and how this wrapper avoids it:
//! - `TensorRef::from_array_view` creates an `OrtValue` (C++ heap) and an `Arc` per call: instead
//!   the inputs are owned tensors created at start-up, written in place each step and passed as a
//!   slice in the session's input order (`SessionInputs::ValueSlice`), which skips the name vector
//!   that `ort::inputs!{"name" => ..}` builds;
//! - outputs that ONNX Runtime allocates come back wrapped in several Rust allocations
//!   (`ValueType`, `MemoryInfo`, two `Arc`s): instead the outputs are preallocated once in the
//!   `RunOptions`' `OutputSelector`, ONNX Runtime writes into them and the caller reads them in
//!   place (no copy);
//! - input/output name and pointer arrays live on the stack for up to 6 inputs and 4 outputs
//!   (names under 768 bytes in all); more inputs cost two small heap allocations per run.
//!
//! What remains is inside ONNX Runtime: intermediate tensors come from its arena, but its `Run`
//! still makes about 50 small C++ heap allocations per call (measured with a uprobe on `malloc`:
//! ~200 per filter step of four runs, none from Rust), which the C API gives no way to avoid.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session, SessionInputValue};
use ort::value::{Tensor, TensorElementType, ValueType};

use crate::filter::ModelStage;
use crate::onnx::manifest::{Dim, ModuleSpec, Shape};

/// Whether a tensor is a graph input or output (for error messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// A graph input.
    Input,
    /// A graph output.
    Output,
}

impl std::fmt::Display for Direction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Direction::Input => "input",
            Direction::Output => "output",
        })
    }
}

/// Why a module's ONNX file was refused at start-up. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The file the manifest names does not exist.
    #[error("{stage} model file {} does not exist (named by the manifest)", path.display())]
    MissingFile {
        /// The module.
        stage: ModelStage,
        /// The path looked at.
        path: PathBuf,
    },
    /// ONNX Runtime could not load the file (not an ONNX model, unsupported operator...).
    #[error("{stage} model file {} could not be loaded by ONNX Runtime: {source}", path.display())]
    Load {
        /// The module.
        stage: ModelStage,
        /// The file.
        path: PathBuf,
        /// ONNX Runtime's error.
        #[source]
        source: ort::Error,
    },
    /// Session options (threads, optimisation level) or tensor allocation failed.
    #[error("{stage} model {}: {what} failed: {source}", path.display())]
    Setup {
        /// The module.
        stage: ModelStage,
        /// The file.
        path: PathBuf,
        /// What was being set up.
        what: &'static str,
        /// ONNX Runtime's error.
        #[source]
        source: ort::Error,
    },
    /// The graph has a tensor the manifest does not declare: an input the node does not know is
    /// refused rather than silently fed zeros.
    #[error(
        "{} has graph {direction} `{name}` {found} that the manifest does not declare \
         (declared: {declared})",
        path.display()
    )]
    UnknownTensor {
        /// The file.
        path: PathBuf,
        /// Input or output.
        direction: Direction,
        /// The tensor's name in the graph.
        name: String,
        /// Its shape in the graph, e.g. `[E, 3]` (a dynamic axis shows its symbol, or `?`).
        found: String,
        /// The names the manifest declares, comma-separated.
        declared: String,
    },
    /// The manifest declares a tensor the graph does not have.
    #[error("{} lacks the graph {direction} `{name}` with shape {expected} that the manifest declares", path.display())]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// Input or output.
        direction: Direction,
        /// The tensor's name.
        name: String,
        /// The declared shape.
        expected: Shape,
    },
    /// A tensor has another shape than declared (the batch axis must be dynamic).
    #[error(
        "{} graph {direction} `{name}` has shape {found}, the manifest expects {expected} \
         (E = dynamic batch axis)",
        path.display()
    )]
    ShapeMismatch {
        /// The file.
        path: PathBuf,
        /// Input or output.
        direction: Direction,
        /// The tensor's name.
        name: String,
        /// The declared shape.
        expected: Shape,
        /// The graph's shape; a dynamic axis shows its symbol, or `?` when it has none.
        found: String,
    },
    /// A tensor is not float32.
    #[error("{} graph {direction} `{name}` has element type {found}, the contract needs float32", path.display())]
    ElementType {
        /// The file.
        path: PathBuf,
        /// Input or output.
        direction: Direction,
        /// The tensor's name.
        name: String,
        /// The graph's type.
        found: String,
    },
}

/// Graph optimisation level of the sessions (ONNX Runtime's levels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Optimization {
    /// No graph rewrites.
    Disable,
    /// Constant folding, redundant node elimination.
    Basic,
    /// Plus fusions such as Gemm + activation (`FusedGemm`).
    Extended,
    /// Everything, layout optimisations included (the default, as in Python's onnxruntime).
    #[default]
    All,
}

impl From<Optimization> for GraphOptimizationLevel {
    fn from(o: Optimization) -> Self {
        match o {
            Optimization::Disable => GraphOptimizationLevel::Disable,
            Optimization::Basic => GraphOptimizationLevel::Level1,
            Optimization::Extended => GraphOptimizationLevel::Level2,
            Optimization::All => GraphOptimizationLevel::All,
        }
    }
}

/// A checked session with its preallocated tensors.
pub(crate) struct ModuleSession {
    stage: ModelStage,
    path: PathBuf,
    session: Session,
    /// Input tensors in the session's input order, owned, written in place.
    inputs: Vec<SessionInputValue<'static>>,
    input_names: Vec<String>,
    /// Outputs are preallocated inside these run options.
    run_options: RunOptions<HasSelectedOutputs>,
    output_names: Vec<String>,
    /// Values per output (`E * width`).
    output_lens: Vec<usize>,
    /// Time spent in `Session::run_with_options`, and the number of runs.
    run_time: Duration,
    runs: u64,
}

impl std::fmt::Debug for ModuleSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModuleSession")
            .field("stage", &self.stage)
            .field("path", &self.path)
            .field("inputs", &self.input_names)
            .field("outputs", &self.output_names)
            .finish_non_exhaustive()
    }
}

fn shape_text(ty: &ValueType) -> String {
    match ty {
        ValueType::Tensor {
            shape,
            dimension_symbols,
            ..
        } => {
            let dims: Vec<String> = shape
                .iter()
                .enumerate()
                .map(|(i, d)| {
                    if *d >= 0 {
                        d.to_string()
                    } else {
                        match dimension_symbols.get(i).filter(|s| !s.is_empty()) {
                            Some(s) => s.clone(),
                            None => "?".to_string(),
                        }
                    }
                })
                .collect();
            format!("[{}]", dims.join(", "))
        }
        other => other.to_string(),
    }
}

fn shape_matches(ty: &ValueType, expected: &Shape) -> bool {
    let Some(shape) = ty.tensor_shape() else {
        return false;
    };
    shape.len() == expected.0.len()
        && shape.iter().zip(&expected.0).all(|(got, want)| match want {
            Dim::Batch => *got < 0,
            Dim::Fixed(n) => *got == *n as i64,
        })
}

impl ModuleSession {
    /// Load `dir/spec.file`, check it against `spec`, allocate `[batch, width]` tensors.
    pub(crate) fn open(
        env: &Environment,
        stage: ModelStage,
        dir: &Path,
        spec: &ModuleSpec,
        batch: usize,
        intra_threads: usize,
        optimization: Optimization,
    ) -> Result<Self, SessionError> {
        let path = dir.join(&spec.file);
        if !path.is_file() {
            return Err(SessionError::MissingFile { stage, path });
        }
        let setup = |what: &'static str| {
            let path = path.clone();
            move |e: ort::Error| SessionError::Setup {
                stage,
                path,
                what,
                source: e,
            }
        };
        let session = Session::builder(env)
            .map_err(setup("session builder"))?
            .with_intra_threads(intra_threads)
            .map_err(|e| setup("intra-op threads")(e.into()))?
            .with_inter_threads(1)
            .map_err(|e| setup("inter-op threads")(e.into()))?
            .with_optimization_level(optimization.into())
            .map_err(|e| setup("graph optimisation level")(e.into()))?
            .commit_from_file(&path)
            .map_err(|source| SessionError::Load {
                stage,
                path: path.clone(),
                source,
            })?;

        let check = |direction: Direction,
                     outlets: &[ort::value::Outlet],
                     declared: &[crate::onnx::manifest::TensorSpec]|
         -> Result<Vec<usize>, SessionError> {
            let names: Vec<&str> = declared.iter().map(|t| t.name.as_str()).collect();
            let mut widths = Vec::with_capacity(outlets.len());
            for o in outlets {
                let Some(t) = declared.iter().find(|t| t.name == o.name()) else {
                    return Err(SessionError::UnknownTensor {
                        path: path.clone(),
                        direction,
                        name: o.name().to_string(),
                        found: shape_text(o.dtype()),
                        declared: names.join(", "),
                    });
                };
                if o.dtype().tensor_type() != Some(TensorElementType::Float32) {
                    return Err(SessionError::ElementType {
                        path: path.clone(),
                        direction,
                        name: t.name.clone(),
                        found: o.dtype().to_string(),
                    });
                }
                if !shape_matches(o.dtype(), &t.shape) {
                    return Err(SessionError::ShapeMismatch {
                        path: path.clone(),
                        direction,
                        name: t.name.clone(),
                        expected: t.shape.clone(),
                        found: shape_text(o.dtype()),
                    });
                }
                // The manifest has been validated: every tensor is [E, width].
                widths.push(t.shape.batch_width().unwrap_or(0));
            }
            if let Some(t) = declared
                .iter()
                .find(|t| !outlets.iter().any(|o| o.name() == t.name))
            {
                return Err(SessionError::MissingTensor {
                    path: path.clone(),
                    direction,
                    name: t.name.clone(),
                    expected: t.shape.clone(),
                });
            }
            Ok(widths)
        };
        let input_widths = check(Direction::Input, session.inputs(), &spec.inputs)?;
        let output_widths = check(Direction::Output, session.outputs(), &spec.outputs)?;
        let input_names: Vec<String> = session
            .inputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect();
        let output_names: Vec<String> = session
            .outputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect();

        let mut inputs = Vec::with_capacity(input_widths.len());
        for &w in &input_widths {
            let t = Tensor::<f32>::from_array(([batch, w], vec![0.0f32; batch * w]))
                .map_err(setup("input tensor allocation"))?;
            inputs.push(SessionInputValue::Owned(t.into_dyn()));
        }
        let mut selector = OutputSelector::default();
        for (name, &w) in output_names.iter().zip(&output_widths) {
            let t = Tensor::<f32>::from_array(([batch, w], vec![0.0f32; batch * w]))
                .map_err(setup("output tensor allocation"))?;
            selector = selector.preallocate(name.as_str(), t);
        }
        let run_options = RunOptions::new()
            .map_err(setup("run options"))?
            .with_outputs(selector);
        let output_lens = output_widths.iter().map(|w| batch * w).collect();
        Ok(ModuleSession {
            stage,
            path,
            session,
            inputs,
            input_names,
            run_options,
            output_names,
            output_lens,
            run_time: Duration::ZERO,
            runs: 0,
        })
    }

    /// The file.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Input names in session order.
    pub(crate) fn input_names(&self) -> &[String] {
        &self.input_names
    }

    /// Output names in session order.
    pub(crate) fn output_names(&self) -> &[String] {
        &self.output_names
    }

    /// Index of the input `name`.
    pub(crate) fn input_index(&self, name: &str) -> Option<usize> {
        self.input_names.iter().position(|n| n == name)
    }

    /// Index of the output `name`.
    pub(crate) fn output_index(&self, name: &str) -> Option<usize> {
        self.output_names.iter().position(|n| n == name)
    }

    /// The data of input `idx`, `[E, width]` row-major, to be written before `run`.
    pub(crate) fn input_mut(&mut self, idx: usize) -> Result<&mut [f32], ort::Error> {
        match &mut self.inputs[idx] {
            SessionInputValue::Owned(v) => v.try_extract_tensor_mut::<f32>().map(|(_, d)| d),
            // Only owned tensors are ever stored.
            _ => Err(ort::Error::new("input tensor is not owned")),
        }
    }

    /// The data of input `idx` as last written.
    pub(crate) fn input(&self, idx: usize) -> Option<&[f32]> {
        self.inputs
            .get(idx)
            .and_then(|v| v.try_extract_tensor::<f32>().ok().map(|(_, d)| d))
    }

    /// Time spent inside ONNX Runtime's `Run` and the number of runs since the last reset.
    pub(crate) fn run_stats(&self) -> (Duration, u64) {
        (self.run_time, self.runs)
    }

    /// Zero the run statistics.
    pub(crate) fn reset_run_stats(&mut self) {
        self.run_time = Duration::ZERO;
        self.runs = 0;
    }

    /// Run the graph on the current inputs; `read(k, data)` is called for every output k (session
    /// order) with its `[E, width]` row-major values, straight from the preallocated tensors.
    pub(crate) fn run(&mut self, mut read: impl FnMut(usize, &[f32])) -> Result<(), ort::Error> {
        let start = Instant::now();
        let outputs = self
            .session
            .run_with_options(&self.inputs[..], &self.run_options)?;
        self.run_time += start.elapsed();
        self.runs += 1;
        for (k, &len) in self.output_lens.iter().enumerate() {
            let (_, data) = outputs[k].try_extract_tensor::<f32>()?;
            if data.len() != len {
                return Err(ort::Error::new(format!(
                    "output `{}` has {} values, expected {len}",
                    self.output_names[k],
                    data.len(),
                )));
            }
            read(k, data);
        }
        Ok(())
    }
}
