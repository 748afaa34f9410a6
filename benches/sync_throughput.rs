//! Push throughput of `tensegrity_denkf::sync`: 6 inputs (5 IMUs at 50 Hz
//! and a pressure sensor at 50 Hz), stamps jittered by up to ±3 ms,
//! delivery latency up to 5 ms, 1 % of messages lost. Criterion reports
//! messages per second (`thrpt`).

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tensegrity_denkf::sync::{
    ApproximateTime, ApproximateTimeOptions, ExactTime, ExactTimeOptions, MatchedSet, Nanos,
    SyncPolicy,
};

const INPUTS: usize = 6;
const PERIOD: Nanos = 20_000_000; // 50 Hz
const SECONDS: i64 = 200;

/// An IMU-sized payload.
#[derive(Debug, Clone, Copy)]
struct Sample {
    seq: u32,
    data: [f32; 10],
}

/// `(input, stamp, sample)` in arrival order; `phased`: each input gets
/// its own phase (no common stamps).
fn stream(jitter: Nanos, latency: Nanos, drop_p: f64, phased: bool) -> Vec<(usize, Nanos, Sample)> {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut msgs = Vec::new();
    let n = SECONDS * 1_000_000_000 / PERIOD;
    for input in 0..INPUTS {
        let phase = if phased {
            rng.random_range(0..PERIOD / 4)
        } else {
            0
        };
        let mut last_arrival = 0;
        for k in 0..n {
            if rng.random_bool(drop_p) {
                continue;
            }
            let stamp = PERIOD + k * PERIOD + phase + rng.random_range(-jitter..=jitter);
            let arrival = (stamp + rng.random_range(0..=latency)).max(last_arrival + 1);
            last_arrival = arrival;
            let sample = Sample {
                seq: k as u32,
                data: [k as f32; 10],
            };
            msgs.push((arrival, input, stamp, sample));
        }
    }
    msgs.sort_by_key(|m| m.0);
    msgs.into_iter().map(|(_, i, s, m)| (i, s, m)).collect()
}

fn feed<P: SyncPolicy<Sample>>(mut sync: P, msgs: &[(usize, Nanos, Sample)]) -> u64 {
    let mut out: Vec<MatchedSet<Sample>> = Vec::with_capacity(16);
    let mut checksum = 0u64;
    for &(input, stamp, msg) in msgs {
        if sync.push(input, stamp, msg, &mut out).is_ok() {
            for set in out.drain(..) {
                checksum = checksum.wrapping_add(set.stamps()[0] as u64);
                checksum = checksum.wrapping_add(
                    set.message(0)
                        .map_or(0, |m| m.seq as u64 + m.data[9] as u64),
                );
            }
        }
    }
    black_box(sync.stats().sets_emitted()).wrapping_add(checksum)
}

fn bench(c: &mut Criterion) {
    let approx_msgs = stream(3_000_000, 5_000_000, 0.01, true);
    let exact_msgs = stream(0, 5_000_000, 0.01, false);
    let mut group = c.benchmark_group("sync_6_inputs_50hz");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));

    group.throughput(Throughput::Elements(approx_msgs.len() as u64));
    group.bench_function("approximate_time", |b| {
        b.iter_batched(
            || {
                let opts = ApproximateTimeOptions::new(10).with_max_interval(10_000_000);
                ApproximateTime::<Sample>::new(INPUTS, opts).expect("valid options")
            },
            |sync| feed(sync, black_box(&approx_msgs)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("approximate_time_lower_bounds", |b| {
        b.iter_batched(
            || {
                let opts = ApproximateTimeOptions::new(10)
                    .with_max_interval(10_000_000)
                    .with_inter_message_lower_bounds(&[12_000_000; INPUTS]);
                ApproximateTime::<Sample>::new(INPUTS, opts).expect("valid options")
            },
            |sync| feed(sync, black_box(&approx_msgs)),
            BatchSize::SmallInput,
        )
    });

    group.throughput(Throughput::Elements(exact_msgs.len() as u64));
    group.bench_function("exact_time", |b| {
        b.iter_batched(
            || ExactTime::<Sample>::new(INPUTS, ExactTimeOptions::new(10)).expect("valid options"),
            |sync| feed(sync, black_box(&exact_msgs)),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
