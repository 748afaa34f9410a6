//! Property tests of `tensegrity_denkf::sync` (ApproximateTime and ExactTime).
//!
//! Messages are tagged `(input, index in that input's stream)`, so every
//! emitted message can be traced back to the stream it came from.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tensegrity_denkf::sync::{
    ApproximateTime, ApproximateTimeOptions, ExactTime, ExactTimeOptions, MatchedSet, Nanos,
    SyncPolicy, DEFAULT_MAX_INTERVAL,
};

/// `(input, index in the input's stream)`.
type Tag = (usize, usize);

/// Per-input stamp streams (strictly increasing) and an arrival order.
#[derive(Debug, Clone)]
struct Scenario {
    streams: Vec<Vec<Nanos>>,
    /// Arrival order: `(input, index)`, each input's indices in order.
    arrivals: Vec<Tag>,
}

/// Realistic streams: per input a rate, a phase, jitter, random drops, and
/// arrival = stamp + random latency (kept in order per input).
fn realistic(seed: u64, n: usize, len: usize) -> Scenario {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut streams = Vec::new();
    let mut arrivals: Vec<(Nanos, u32, Tag)> = Vec::new();
    for input in 0..n {
        let period: Nanos = rng.random_range(5..60);
        let phase: Nanos = rng.random_range(0..period);
        let jitter: Nanos = rng.random_range(0..=period / 2);
        let drop_p: f64 = rng.random_range(0.0..0.3);
        let max_latency: Nanos = rng.random_range(0..3 * period);
        let mut stamps: Vec<Nanos> = Vec::new();
        let mut last_arrival = Nanos::MIN / 2;
        for k in 0..len as Nanos {
            if rng.random_bool(drop_p) {
                continue;
            }
            let mut t = phase + k * period + rng.random_range(0..=jitter);
            if let Some(&prev) = stamps.last() {
                t = t.max(prev + 1);
            }
            let arrival = (t + rng.random_range(0..=max_latency)).max(last_arrival + 1);
            last_arrival = arrival;
            arrivals.push((arrival, rng.random(), (input, stamps.len())));
            stamps.push(t);
        }
        streams.push(stamps);
    }
    arrivals.sort_by_key(|&(a, tie, _)| (a, tie));
    Scenario {
        streams,
        arrivals: arrivals.into_iter().map(|(_, _, tag)| tag).collect(),
    }
}

/// An arbitrary interleaving of the streams: `choices` picks, at each
/// step, which of the inputs with messages left goes next.
fn interleave(streams: &[Vec<Nanos>], choices: &[u8]) -> Vec<Tag> {
    let mut next = vec![0; streams.len()];
    let total: usize = streams.iter().map(Vec::len).sum();
    let mut out = Vec::with_capacity(total);
    for step in 0..total {
        let open: Vec<usize> = (0..streams.len())
            .filter(|&i| next[i] < streams[i].len())
            .collect();
        let c = choices.get(step).copied().unwrap_or(0) as usize % open.len();
        let i = open[c];
        out.push((i, next[i]));
        next[i] += 1;
    }
    out
}

/// Pushes every arrival, checking the per-push invariants; returns the sets.
fn run<P: SyncPolicy<Tag>>(
    policy: &mut P,
    sc: &Scenario,
    queue_bound: usize,
) -> Result<Vec<MatchedSet<Tag>>, TestCaseError> {
    let n = policy.n_inputs();
    let mut out = Vec::new();
    for &(input, k) in &sc.arrivals {
        let before = out.len();
        let emitted = policy
            .push(input, sc.streams[input][k], (input, k), &mut out)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(emitted, out.len() - before);
        for i in 0..n {
            let q = policy.queue_len(i).unwrap_or(usize::MAX);
            prop_assert!(
                q <= queue_bound,
                "input {} holds {} > {}",
                i,
                q,
                queue_bound
            );
            let s = policy.stats().inputs()[i];
            prop_assert_eq!(s.pushed, s.matched + s.dropped + q as u64);
        }
    }
    prop_assert_eq!(policy.stats().sets_emitted(), out.len() as u64);
    Ok(out)
}

/// Invariants of any output: one message per input with its own stamp, no
/// message used twice, strictly increasing stamps per input.
fn check_sets(sc: &Scenario, sets: &[MatchedSet<Tag>]) -> Result<(), TestCaseError> {
    let n = sc.streams.len();
    let mut used = std::collections::HashSet::new();
    let mut last: Vec<Option<Nanos>> = vec![None; n];
    for set in sets {
        prop_assert_eq!(set.len(), n);
        for (i, (stamp, &(input, k))) in set.iter().enumerate() {
            prop_assert_eq!(input, i);
            prop_assert_eq!(stamp, sc.streams[i][k]);
            prop_assert!(
                used.insert((input, k)),
                "message {:?} used twice",
                (input, k)
            );
            if let Some(prev) = last[i] {
                prop_assert!(stamp > prev, "input {} not increasing", i);
            }
            last[i] = Some(stamp);
        }
    }
    Ok(())
}

/// The message indices of a set.
fn indices(set: &MatchedSet<Tag>) -> Vec<usize> {
    set.iter().map(|(_, &(_, k))| k).collect()
}

/// `age_penalty = num / den`, exact.
#[derive(Debug, Clone, Copy)]
struct Penalty {
    num: i128,
    den: i128,
}

impl Penalty {
    fn as_f64(self) -> f64 {
        self.num as f64 / self.den as f64
    }
    /// `den * (start - (1 + p) * end)`: the quantity a better candidate
    /// increases. The C++ test "`(end - c_end) * (1 + p) < start - c_start`"
    /// is exactly `score(new) > score(candidate)`.
    fn score(self, start: Nanos, end: Nanos) -> i128 {
        self.den * start as i128 - (self.den + self.num) * end as i128
    }
    /// Is `(start, end)` better than the candidate `(c_start, c_end)`?
    fn better(self, start: Nanos, end: Nanos, c_start: Nanos, c_end: Nanos) -> bool {
        self.score(start, end) > self.score(c_start, c_end)
    }
}

/// First input with the earliest / last input with the latest stamp.
fn first_min_last_max(times: &[Nanos]) -> ((usize, Nanos), (usize, Nanos)) {
    let mut min = (0, times[0]);
    let mut max = (0, times[0]);
    for (i, &t) in times.iter().enumerate() {
        if t < min.1 {
            min = (i, t);
        }
        if t >= max.1 {
            max = (i, t);
        }
    }
    (min, max)
}

/// Drops earliest fronts while the fronts span more than `max_interval`
/// (the no-candidate phase of the policy). Returns the fronts' indices and
/// the pivot input, or `None` if some input runs out.
fn pivot_phase(
    streams: &[Vec<Nanos>],
    rem: &[usize],
    max_interval: Nanos,
) -> Option<(Vec<usize>, usize)> {
    let mut idx = rem.to_vec();
    loop {
        if (0..streams.len()).any(|i| idx[i] >= streams[i].len()) {
            return None;
        }
        let fronts: Vec<Nanos> = (0..streams.len()).map(|i| streams[i][idx[i]]).collect();
        let ((si, st), (ei, et)) = first_min_last_max(&fronts);
        if et - st > max_interval {
            idx[si] += 1;
            continue;
        }
        return Some((idx, ei));
    }
}

/// Brute force of the policy's optimality criterion for the set following
/// the messages `rem`.
///
/// What the C++ policy guarantees: the pivot message `P` (latest front once
/// the fronts span at most `max_interval`) is in the set, and the candidate
/// search examines, in order, the sets obtained by repeatedly advancing the
/// earliest front until `P` itself is earliest, keeping the best by the
/// age-penalised test. Every set `C` of remaining messages that contains
/// `P` is dominated by one of those (advance fronts while they are earlier
/// than `C`'s start: the fronts stay element-wise <= `C`, so the reached
/// set starts no earlier and ends no later), hence the published set must
/// maximise `start - (1 + p) * end` over *all* such `C`. This enumerates
/// every `C` and returns `(pivot input, pivot index, best score)`.
fn brute_force(
    streams: &[Vec<Nanos>],
    rem: &[usize],
    p: Penalty,
    max_interval: Nanos,
) -> Option<(usize, usize, i128)> {
    let (fronts, pivot) = pivot_phase(streams, rem, max_interval)?;
    let n = streams.len();
    let mut best = i128::MIN;
    let mut combo: Vec<usize> = fronts.clone();
    loop {
        let times: Vec<Nanos> = (0..n).map(|i| streams[i][combo[i]]).collect();
        let ((_, s), (_, e)) = first_min_last_max(&times);
        best = best.max(p.score(s, e));
        // Next combination with combo[pivot] fixed (odometer).
        let mut i = 0;
        loop {
            if i == n {
                return Some((pivot, fronts[pivot], best));
            }
            if i != pivot && combo[i] + 1 < streams[i].len() {
                combo[i] += 1;
                break;
            }
            if i != pivot {
                combo[i] = fronts[i];
            }
            i += 1;
        }
    }
}

/// Straightforward reference of the candidate search (no past vectors,
/// no early publication, all messages known): the set the policy
/// publishes after `rem`, or `None` if the streams end before the search
/// for this pivot is exhausted.
fn reference_next(
    streams: &[Vec<Nanos>],
    rem: &[usize],
    p: Penalty,
    max_interval: Nanos,
) -> Option<Vec<usize>> {
    let (mut cur, pivot) = pivot_phase(streams, rem, max_interval)?;
    let n = streams.len();
    let times = |cur: &[usize]| -> Vec<Nanos> { (0..n).map(|i| streams[i][cur[i]]).collect() };
    let ((mut si, mut cs), (_, mut ce)) = first_min_last_max(&times(&cur));
    let mut cand = cur.clone();
    loop {
        if si == pivot {
            return Some(cand);
        }
        cur[si] += 1;
        if cur[si] >= streams[si].len() {
            return None;
        }
        let ((s_i, st), (_, et)) = first_min_last_max(&times(&cur));
        if p.better(st, et, cs, ce) {
            cand = cur.clone();
            cs = st;
            ce = et;
        }
        si = s_i;
    }
}

/// Small streams: per input 1..=8 stamps, gaps of 1..=20 after an offset.
fn small_streams(n: std::ops::RangeInclusive<usize>) -> impl Strategy<Value = Vec<Vec<Nanos>>> {
    prop::collection::vec((0..20i64, prop::collection::vec(1..=20i64, 1..=8)), n).prop_map(|v| {
        v.into_iter()
            .map(|(start, gaps)| {
                gaps.iter()
                    .scan(start, |t, g| {
                        let s = *t;
                        *t += g;
                        Some(s)
                    })
                    .collect()
            })
            .collect()
    })
}

fn penalty() -> impl Strategy<Value = Penalty> {
    prop::sample::select(vec![(0, 1), (1, 10), (1, 4), (1, 2), (1, 1), (3, 1)])
        .prop_map(|(num, den)| Penalty { num, den })
}

/// `cases` cases, no regression files written into the source tree.
fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config(3000))]

    /// Every published set passes the brute force; sets agree with the
    /// reference search; nothing the reference would publish is withheld;
    /// and all of it for an arbitrary arrival interleaving.
    #[test]
    fn approximate_matches_brute_force(
        streams in small_streams(2..=3),
        choices in prop::collection::vec(any::<u8>(), 24),
        p in penalty(),
        max_interval in prop::option::of(0..25i64),
        bound_frac in prop::collection::vec(0..=4i64, 3),
    ) {
        let n = streams.len();
        let max_interval = max_interval.unwrap_or(DEFAULT_MAX_INTERVAL);
        // Truthful lower bounds: a fraction (0..=4 quarters) of the smallest gap.
        let mut opts = ApproximateTimeOptions::new(1000)
            .with_age_penalty(p.as_f64())
            .with_max_interval(max_interval);
        for (i, s) in streams.iter().enumerate() {
            let min_gap = s.windows(2).map(|w| w[1] - w[0]).min().unwrap_or(100);
            opts = opts.with_inter_message_lower_bound(i, min_gap * bound_frac[i] / 4);
        }
        let sc = Scenario { arrivals: interleave(&streams, &choices), streams };
        let mut sync = ApproximateTime::new(n, opts).unwrap();
        let sets = run(&mut sync, &sc, 1000)?;
        check_sets(&sc, &sets)?;

        let mut rem = vec![0; n];
        for set in &sets {
            let k = indices(set);
            prop_assert!(set.span() <= max_interval);
            let (pivot, pivot_k, best) = brute_force(&sc.streams, &rem, p, max_interval)
                .ok_or_else(|| TestCaseError::fail("published without a pivot"))?;
            prop_assert_eq!(k[pivot], pivot_k, "set {:?} lacks the pivot message", k);
            prop_assert!((0..n).all(|i| k[i] >= rem[i]));
            prop_assert_eq!(p.score(set.start(), set.end()), best, "set {:?} not optimal", k);
            if let Some(r) = reference_next(&sc.streams, &rem, p, max_interval) {
                prop_assert_eq!(&r, &k);
            }
            rem = k.iter().map(|&x| x + 1).collect();
        }
        // Completeness: whatever the full search could decide was published.
        prop_assert_eq!(reference_next(&sc.streams, &rem, p, max_interval), None);
    }

    /// The output does not depend on the arrival interleaving (without
    /// overflow): one run's sets are a prefix of the other's (early
    /// publication may decide a few more sets in one of them).
    #[test]
    fn approximate_interleaving_independent(
        streams in small_streams(2..=4),
        a in prop::collection::vec(any::<u8>(), 32),
        b in prop::collection::vec(any::<u8>(), 32),
        p in penalty(),
    ) {
        let n = streams.len();
        let opts = ApproximateTimeOptions::new(1000).with_age_penalty(p.as_f64());
        let mut outs = Vec::new();
        for choices in [&a, &b] {
            let sc = Scenario { arrivals: interleave(&streams, choices), streams: streams.clone() };
            let mut sync = ApproximateTime::new(n, opts.clone()).unwrap();
            let sets = run(&mut sync, &sc, 1000)?;
            outs.push(sets.iter().map(indices).collect::<Vec<_>>());
        }
        let (short, long) = if outs[0].len() <= outs[1].len() { (&outs[0], &outs[1]) } else { (&outs[1], &outs[0]) };
        prop_assert_eq!(&long[..short.len()], &short[..]);
    }
}

proptest! {
    #![proptest_config(config(300))]

    /// Invariants on realistic random streams with small queues, overflow,
    /// max interval, any age penalty and (possibly violated) lower bounds.
    #[test]
    fn approximate_invariants(
        seed in any::<u64>(),
        n in 2usize..=9,
        len in 1usize..80,
        queue_size in 1usize..12,
        max_interval in prop::option::of(0..80i64),
        age_penalty in prop_oneof![Just(0.0), Just(0.1), 0.0..3.0f64],
        bounds in prop::collection::vec(0..30i64, 9),
    ) {
        let sc = realistic(seed, n, len);
        let max_interval = max_interval.unwrap_or(DEFAULT_MAX_INTERVAL);
        let opts = ApproximateTimeOptions::new(queue_size)
            .with_max_interval(max_interval)
            .with_age_penalty(age_penalty)
            .with_inter_message_lower_bounds(&bounds[..n]);
        let mut sync = ApproximateTime::new(n, opts).unwrap();
        let sets = run(&mut sync, &sc, queue_size)?;
        check_sets(&sc, &sets)?;
        for set in &sets {
            prop_assert!(set.span() <= max_interval);
        }
    }

    /// ExactTime: invariants with any queue; with a large queue the sets
    /// are exactly the stamps common to all inputs, in order.
    #[test]
    fn exact_time_sets(
        seed in any::<u64>(),
        n in 2usize..=6,
        len in 1usize..60,
        queue_size in 1usize..8,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Stamps on a shared 10-unit grid with per-input drops.
        let mut sc = realistic(seed, n, len);
        for s in &mut sc.streams {
            let keep = rng.random_range(0.5..1.0);
            let mut t = 0;
            for x in s.iter_mut() {
                t += 10 * (1 + (!rng.random_bool(keep)) as Nanos);
                *x = t;
            }
        }
        for (queue, big) in [(queue_size, false), (10_000, true)] {
            let mut sync = ExactTime::new(n, ExactTimeOptions::new(queue)).unwrap();
            let sets = run(&mut sync, &sc, queue)?;
            check_sets(&sc, &sets)?;
            for set in &sets {
                prop_assert!(set.stamps().iter().all(|&t| t == set.start()));
            }
            if big {
                let mut common: Vec<Nanos> = sc.streams[0].clone();
                for s in &sc.streams[1..] {
                    common.retain(|t| s.contains(t));
                }
                let got: Vec<Nanos> = sets.iter().map(|s| s.start()).collect();
                prop_assert_eq!(got, common);
            }
        }
    }
}

/// Five IMUs and a pressure sensor at 50 Hz with ~2 ms jitter: every
/// sample is matched with its 20 ms slot, nothing is dropped.
#[test]
fn six_inputs_realistic_all_matched() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut sync = ApproximateTime::new(6, ApproximateTimeOptions::new(10)).unwrap();
    let mut out = Vec::new();
    for k in 0..500i64 {
        for i in 0..6 {
            let t = k * 20_000_000 + rng.random_range(0..2_000_000);
            sync.push(i, t, (i, k as usize), &mut out).unwrap();
        }
    }
    assert!(out.len() >= 498);
    for (k, set) in out.iter().enumerate() {
        assert!(set.iter().all(|(_, &(_, kk))| kk == k));
        assert!(set.span() < 2_000_000);
    }
    assert_eq!(sync.stats().total_dropped(), 0);
}

/// message_filters drops with a queue of 1: a fast input keeps only its
/// newest message, which is matched with the slow input's next one.
#[test]
fn queue_of_one_keeps_newest() {
    let mut sync = ApproximateTime::new(2, ApproximateTimeOptions::new(1)).unwrap();
    let mut out = Vec::new();
    for t in [0, 10, 20, 30] {
        sync.push(0, t, t, &mut out).unwrap();
    }
    assert_eq!(sync.stats().inputs()[0].dropped, 3);
    sync.push(1, 31, 31, &mut out).unwrap();
    sync.push(0, 40, 40, &mut out).unwrap();
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].stamps(), &[30, 31]);
}

/// A boxed policy chosen at run time.
#[test]
fn policies_are_object_safe() {
    let mut policies: Vec<Box<dyn SyncPolicy<u8>>> = vec![
        Box::new(ExactTime::new(2, ExactTimeOptions::new(3)).unwrap()),
        Box::new(ApproximateTime::new(2, ApproximateTimeOptions::new(3)).unwrap()),
    ];
    for p in &mut policies {
        let mut out = Vec::new();
        p.push(0, 5, 0, &mut out).unwrap();
        p.push(1, 5, 1, &mut out).unwrap();
        p.push(0, 50, 0, &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert!(p.push(2, 0, 0, &mut out).is_err());
    }
}
