//! Per-step time of every estimator on the same learned modules, side by side in one run:
//! the DEnKF (E = 32), the dEKF (E = 32 batch columns: one probe batch per Jacobian), the DPF
//! at 32, 256 and 1024 particles, the sensor model alone and the open loop. The shipped
//! `models/denkf-pe-te` by default (`$DENKF_BENCH_MODELS` names another), one intra-op thread,
//! every step a full one with an observation (5 IMUs).
//!
//! `cargo bench --bench estimator_step`: the estimators take turns, one run of 50 steps each
//! per round, 15 rounds (so a slow spell of this machine hits them all alike); it prints the
//! median run per step and its ratio to the DEnKF's, and writes
//! `target/estimator_step/summary.json` (or `$DENKF_BENCH_OUT`). Without `--bench` (as under
//! `cargo test --benches`) it runs a few steps of each as a smoke test.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use tensegrity_denkf::filter::{DenkfFilter, FilterMode, Observation};
use tensegrity_denkf::onnx::{OnnxModels, OnnxOptions};

const LABELS: [u8; 5] = [1, 5, 9, 14, 18];
const PRESENT: [bool; 5] = [true; 5];
/// (estimator, ensemble or particle count)
const CASES: [(FilterMode, usize); 7] = [
    (FilterMode::Denkf, 32),
    (FilterMode::Dekf, 32),
    (FilterMode::Dpf, 32),
    (FilterMode::Dpf, 256),
    (FilterMode::Dpf, 1024),
    (FilterMode::SensorOnly, 32),
    (FilterMode::OpenLoop, 32),
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn models_dir() -> PathBuf {
    std::env::var_os("DENKF_BENCH_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("models/denkf-pe-te"))
}

/// A resting arm: gravity on every IMU, mid-range pressures.
fn inputs() -> ([f64; 40], [f64; 30]) {
    let mut imu = [0.0; 30];
    for k in 0..5 {
        imu[6 * k + 2] = 9.81;
    }
    ([20.0; 40], imu)
}

struct Case {
    mode: FilterMode,
    size: usize,
    filter: DenkfFilter<OnnxModels>,
    /// Steps that failed and re-initialised (counted, so a cheap failure path cannot pass for
    /// a fast estimator).
    failures: usize,
    runs: Vec<Duration>,
}

impl Case {
    fn new(mode: FilterMode, size: usize) -> Self {
        let models = OnnxModels::open(
            models_dir(),
            OnnxOptions::default()
                .with_ensemble_size(size)
                .with_intra_threads(1)
                .with_seed(1),
        )
        .expect("loading the benchmarked models");
        let config = models.filter_config_for(mode).with_rate_hz(30.0);
        let filter = DenkfFilter::new(config, models).expect("filter");
        Self {
            mode,
            size,
            filter,
            failures: 0,
            runs: Vec::new(),
        }
    }

    fn label(&self) -> String {
        format!("{} E={}", self.mode.name(), self.size)
    }

    fn step(&mut self, action: &[f64; 40], imu: &[f64; 30]) {
        let obs = Observation::new(imu, &LABELS, &PRESENT);
        if self.filter.step(action, Some(obs)).is_err() {
            self.failures += 1;
        }
        black_box(self.filter.estimate());
    }

    fn run(&mut self, steps: usize, action: &[f64; 40], imu: &[f64; 30]) {
        let t0 = Instant::now();
        for _ in 0..steps {
            self.step(action, imu);
        }
        self.runs.push(t0.elapsed() / steps as u32);
    }

    fn median(&mut self) -> Duration {
        self.runs.sort();
        self.runs[self.runs.len() / 2]
    }
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let (action, imu) = inputs();
    let mut cases: Vec<Case> = CASES
        .iter()
        .filter(|(_, size)| full || *size <= 256)
        .map(|&(mode, size)| Case::new(mode, size))
        .collect();
    if !full {
        for c in &mut cases {
            for _ in 0..3 {
                c.step(&action, &imu);
            }
            assert!(
                c.filter.estimate().is_some(),
                "{} gave no estimate",
                c.label()
            );
        }
        println!(
            "estimator_step: smoke run ok (use `cargo bench --bench estimator_step` to measure)"
        );
        return;
    }
    for c in &mut cases {
        for _ in 0..20 {
            c.step(&action, &imu);
        }
    }
    for _ in 0..15 {
        for c in &mut cases {
            let steps = if c.size >= 1024 { 10 } else { 50 };
            c.run(steps, &action, &imu);
        }
    }
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let denkf = cases[0].median();
    let mut rows = Vec::new();
    println!("| estimator | members | median us/step | vs DEnKF E=32 | failed steps |");
    println!("|---|---|---|---|---|");
    for c in &mut cases {
        let m = c.median();
        let ratio = m.as_secs_f64() / denkf.as_secs_f64();
        println!(
            "| {} | {} | {:.0} | {:.2}x | {} |",
            c.mode.name(),
            c.size,
            us(m),
            ratio,
            c.failures
        );
        rows.push(serde_json::json!({
            "estimator": c.mode.name(),
            "members": c.size,
            "step_s_median": m.as_secs_f64(),
            "ratio_to_denkf_32": ratio,
            "failed_steps": c.failures,
        }));
    }
    let out = std::env::var_os("DENKF_BENCH_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/estimator_step/summary.json"));
    if let Some(dir) = out.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    let summary = serde_json::json!({
        "models": models_dir().display().to_string(),
        "intra_threads": 1,
        "rate_hz": 30.0,
        "results": rows,
    });
    match std::fs::write(
        &out,
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    ) {
        Ok(()) => println!("estimator_step: summary written to {}", out.display()),
        Err(e) => eprintln!("estimator_step: cannot write {}: {e}", out.display()),
    }
}
