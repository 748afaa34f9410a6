//! Simulated seconds per wall second: 500 Hz internal, all 20 IMUs, 50 Hz out, one core.
//!
//! `cargo bench --bench sim_speed` runs 3 x 300 simulated seconds and prints the best and the
//! median real-time factor; without `--bench` (as under `cargo test --benches`) it runs a short
//! smoke version.

use std::hint::black_box;
use std::time::Instant;

use tensegrity_denkf::sim::{PushConfig, SimConfig, Simulator};

fn realtime_factor(sim_seconds: u64, output_hz: f64) -> f64 {
    let config = SimConfig::new()
        .with_all_mounts()
        .with_internal_rate_hz(500)
        .with_output_rate_hz(output_hz)
        .with_pushes(PushConfig::random());
    let mut sim = Simulator::new(config).expect("valid config");
    let n = (sim_seconds as f64 * output_hz) as usize;
    let t0 = Instant::now();
    for _ in 0..n {
        black_box(sim.next_sample());
    }
    let wall = t0.elapsed().as_secs_f64();
    sim_seconds as f64 / wall
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let (secs, reps) = if full { (300, 3) } else { (5, 1) };
    for hz in [50.0, 500.0] {
        let mut f: Vec<f64> = (0..reps).map(|_| realtime_factor(secs, hz)).collect();
        f.sort_by(|a, b| a.total_cmp(b));
        println!(
            "sim_speed: 500 Hz internal, 20 IMUs, {hz} Hz out, {secs} s simulated: \
             best {:.0}x, median {:.0}x real time",
            f[reps - 1],
            f[reps / 2]
        );
    }
}
