//! Per-step time of the DEnKF core on the ONNX models: `models/test-paper-sized/` (the paper's
//! layer sizes; `$DENKF_BENCH_MODELS` names another model directory, e.g. the shipped
//! `models/denkf-pe-te`, and `$DENKF_BENCH_SIZES` the ensemble sizes), one intra-op thread,
//! E = 8, 32, 128, 512. A step is a full one: predict all
//! members, then observation, sensor and noise models and the EnKF update (5 IMUs, 10 Hz).
//!
//! `cargo bench --bench denkf_step` runs the criterion benchmarks (group `denkf_step`), then its
//! own timing loop (21 runs of 50 steps; the median run and the fastest) that also reads the time
//! spent inside ONNX Runtime's `Run`, and writes both to `target/denkf_step/summary.json` (or
//! `$DENKF_BENCH_OUT`), which `benches/denkf_step_compare.py` turns into the table of
//! `models/BENCHMARKS.md`. With `$DENKF_BENCH_MATMUL` naming a one-MatMul ONNX file (the compare
//! script writes one) it also times that large MatMul before each E, for the compute limit.
//! Without `--bench` (as under `cargo test --benches`) it runs a few steps
//! as a smoke test.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion};
use ort::session::Session;
use ort::value::Tensor;
use tensegrity_denkf::filter::{DenkfFilter, Observation};
use tensegrity_denkf::onnx::{shared_environment, OnnxModels, OnnxOptions};

const SIZES: [usize; 4] = [8, 32, 128, 512];
const LABELS: [u8; 5] = [1, 5, 9, 14, 18];
const PRESENT: [bool; 5] = [true; 5];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn inputs() -> ([f64; 40], [f64; 30]) {
    let mut imu = [0.0; 30];
    for k in 0..5 {
        imu[6 * k + 2] = 9.81;
        imu[6 * k] = 0.1 * k as f64;
    }
    ([100.0; 40], imu)
}

/// The model directory benchmarked: `$DENKF_BENCH_MODELS`, default `models/test-paper-sized`.
fn models_dir() -> PathBuf {
    std::env::var_os("DENKF_BENCH_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("models/test-paper-sized"))
}

/// The ensemble sizes: `$DENKF_BENCH_SIZES` (comma-separated), default [`SIZES`].
fn sizes() -> Vec<usize> {
    std::env::var("DENKF_BENCH_SIZES")
        .ok()
        .map(|s| s.split(',').filter_map(|v| v.trim().parse().ok()).collect())
        .filter(|v: &Vec<usize>| !v.is_empty())
        .unwrap_or_else(|| SIZES.to_vec())
}

fn filter(e: usize) -> DenkfFilter<OnnxModels> {
    let models = OnnxModels::open(
        models_dir(),
        OnnxOptions::default()
            .with_ensemble_size(e)
            .with_intra_threads(1)
            .with_seed(1),
    )
    .expect("loading the benchmarked models");
    let mut f = DenkfFilter::new(models.filter_config(), models).expect("filter");
    f.initialise_at_pose([0.0, 0.0, -0.55], [0.0, 0.0, 0.0, 1.0])
        .expect("initialisation");
    f
}

/// One full step. A failure stops the benchmark: timing a step that failed part-way would
/// report a step that did not happen.
fn step(f: &mut DenkfFilter<OnnxModels>, action: &[f64; 40], imu: &[f64; 30]) {
    let obs = Observation::new(imu, &LABELS, &PRESENT);
    if let Err(e) = f.step(action, Some(obs)) {
        panic!("a benchmark step failed: {e}");
    }
    black_box(f.estimate());
}

fn criterion_benches(c: &mut Criterion) {
    let (action, imu) = inputs();
    let mut group = c.benchmark_group("denkf_step");
    for e in sizes() {
        let mut f = filter(e);
        for _ in 0..20 {
            step(&mut f, &action, &imu);
        }
        group.bench_with_input(BenchmarkId::from_parameter(e), &e, |b, _| {
            b.iter(|| step(&mut f, &action, &imu))
        });
    }
    group.finish();
}

/// Step time and time inside ONNX Runtime, per step, over `reps` runs of `steps` steps: the
/// median run and the fastest run (the least disturbed by other processes on a shared machine).
fn timed(e: usize, steps: usize, reps: usize) -> [(Duration, Duration); 2] {
    let (action, imu) = inputs();
    let mut f = filter(e);
    for _ in 0..50 {
        step(&mut f, &action, &imu);
    }
    let mut runs: Vec<(Duration, Duration)> = (0..reps)
        .map(|_| {
            f.models_mut().reset_timing();
            let t0 = Instant::now();
            for _ in 0..steps {
                step(&mut f, &action, &imu);
            }
            let wall = t0.elapsed() / steps as u32;
            (wall, f.models().timing().total() / steps as u32)
        })
        .collect();
    runs.sort();
    [runs[reps / 2], runs[0]]
}

/// A large single-thread MatMul in this process, for the compute limit: an ONNX file with one
/// `MatMul` `[n, n] x [n, n]` (input `x`, written by `benches/denkf_step_compare.py` and named by
/// `$DENKF_BENCH_MATMUL`). Returns its best GFLOP/s over `reps` runs, `None` without the file.
struct MatMul {
    session: Session,
    x: Tensor<f32>,
    n: usize,
}

impl MatMul {
    fn open() -> Option<Self> {
        let path = PathBuf::from(std::env::var_os("DENKF_BENCH_MATMUL")?);
        let (_, env) = shared_environment().ok()?;
        let session = Session::builder(env)
            .ok()?
            .with_intra_threads(1)
            .ok()?
            .commit_from_file(&path)
            .ok()?;
        let n = session
            .inputs()
            .first()?
            .dtype()
            .tensor_shape()?
            .first()
            .copied()? as usize;
        let x = Tensor::from_array(([n, n], vec![0.5f32; n * n])).ok()?;
        Some(MatMul { session, x, n })
    }

    fn best_gflops(&mut self, reps: usize) -> f64 {
        let mut best = f64::INFINITY;
        for _ in 0..reps {
            let t0 = Instant::now();
            if self.session.run(ort::inputs![&self.x]).is_err() {
                return f64::NAN;
            }
            best = best.min(t0.elapsed().as_secs_f64());
        }
        2.0 * (self.n as f64).powi(3) / best / 1e9
    }
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    if !full {
        let (action, imu) = inputs();
        let mut f = filter(8);
        for _ in 0..3 {
            step(&mut f, &action, &imu);
        }
        println!("denkf_step: smoke run ok (use `cargo bench --bench denkf_step` to measure)");
        return;
    }
    if std::env::var_os("DENKF_BENCH_SKIP_CRITERION").is_none() {
        let mut c = Criterion::default()
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3))
            .configure_from_args();
        criterion_benches(&mut c);
        c.final_summary();
    }

    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let mut matmul = MatMul::open();
    let mut results = Vec::new();
    for e in sizes() {
        let gflops = matmul.as_mut().map(|m| m.best_gflops(10));
        let (steps, reps) = if e >= 512 { (20, 15) } else { (50, 21) };
        let [(med, med_ort), (best, best_ort)] = timed(e, steps, reps);
        println!(
            "denkf_step E={e:4}: median {:8.1} us/step ({:.1} % inside ONNX Runtime), \
             fastest run {:8.1} us/step: {:8.1} us inside, {:6.1} us outside ({:.1} %)",
            us(med),
            100.0 * med_ort.as_secs_f64() / med.as_secs_f64(),
            us(best),
            us(best_ort),
            us(best.saturating_sub(best_ort)),
            100.0 * (1.0 - best_ort.as_secs_f64() / best.as_secs_f64()),
        );
        let criterion_ns = std::fs::read_to_string(root().join(format!(
            "target/criterion/denkf_step/{e}/new/estimates.json"
        )))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["median"]["point_estimate"].as_f64());
        results.push(serde_json::json!({
            "ensemble_size": e,
            "step_s_median": med.as_secs_f64(),
            "ort_s_median": med_ort.as_secs_f64(),
            "step_s_best": best.as_secs_f64(),
            "ort_s_best": best_ort.as_secs_f64(),
            "criterion_median_s": criterion_ns.map(|ns| ns * 1e-9),
            "matmul_gflops_best": gflops,
        }));
        if let Some(g) = gflops {
            println!("denkf_step: large MatMul before E={e}: {g:.1} GFLOP/s (1 thread)");
        }
    }
    let out = std::env::var_os("DENKF_BENCH_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/denkf_step/summary.json"));
    if let Some(dir) = out.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    let summary = serde_json::json!({
        "core": "tensegrity_denkf (Rust, ort 2.0.0-rc.15)",
        "models": models_dir().display().to_string(),
        "intra_threads": 1,
        "results": results,
    });
    match std::fs::write(
        &out,
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    ) {
        Ok(()) => println!("denkf_step: summary written to {}", out.display()),
        Err(e) => eprintln!("denkf_step: cannot write {}: {e}", out.display()),
    }
}
