//! `ApproximateTime`: a port of
//! `message_filters::sync_policies::ApproximateTime` (ROS 2,
//! `include/message_filters/sync_policies/approximate_time.h`).
//!
//! # Storage
//!
//! The C++ policy keeps, per input, a `deque` of messages still to be
//! examined and a `past` vector of messages the candidate search has moved
//! over. Whenever a candidate exists, `past ++ deque` is exactly the
//! input's queue in arrival order, and the candidate's message for that
//! input is the first element of that concatenation. We therefore keep one
//! `VecDeque` per input plus a cursor `past`: elements `[0, past)` are the
//! C++ `past` vector, elements `[past, len)` the C++ deque. The C++
//! operations map onto it as follows:
//!
//! | C++                          | here                                          |
//! |------------------------------|-----------------------------------------------|
//! | `dequeMoveFrontToPast(i)`    | `past += 1`                                   |
//! | `dequeDeleteFront(i)`        | `pop_front` (only used without a candidate, when `past == 0`) |
//! | `recover<i>()`               | `past = 0`                                    |
//! | `recover<i>(k)`              | `past -= k`                                   |
//! | `recoverAndDelete<i>()`      | `past = 0; pop_front` (the popped message is the candidate's) |
//! | `makeCandidate()`            | drop `[0, past)` of every input; `past = 0`; the candidate is the set of fronts |
//! | `candidate_` tuple           | implicit: element 0 of every queue            |
//! | `num_non_empty_deques_`      | recomputed on demand (`past < len` per input) |
//!
//! No message is ever cloned, and once the queues have reached their
//! capacity a push performs no heap allocation (emitted sets are stored
//! inline; only the caller's output `Vec` may grow).

use std::collections::VecDeque;

use crate::sync::error::{check_index, check_n_inputs};
use crate::sync::{MatchedSet, Nanos, SyncError, SyncPolicy, SyncStats, MAX_INPUTS};

/// Default `age_penalty` of message_filters.
pub const DEFAULT_AGE_PENALTY: f64 = 0.1;

/// Default `max_interval_duration` of message_filters:
/// `rclcpp::Duration(INT32_MAX, 999999999)`, i.e. effectively unbounded.
pub const DEFAULT_MAX_INTERVAL: Nanos = i32::MAX as Nanos * 1_000_000_000 + 999_999_999;

/// Options of [`ApproximateTime`], mirroring the C++ constructor argument and setters.
#[derive(Debug, Clone, PartialEq)]
pub struct ApproximateTimeOptions {
    /// Maximum number of messages held per input (the C++ `queue_size`,
    /// which counts `deque.size() + past.size()`). When a push makes an
    /// input exceed it, the oldest message of that input is dropped and the
    /// ongoing candidate search is cancelled. Must be >= 1; message_filters
    /// recommends at least 2.
    pub queue_size: usize,
    /// Largest allowed span (latest minus earliest stamp) of a set, in ns
    /// (`setMaxIntervalDuration`). Must be >= 0. Default: effectively
    /// unbounded ([`DEFAULT_MAX_INTERVAL`]).
    pub max_interval: Nanos,
    /// Weight favouring older candidate sets (`setAgePenalty`): a later
    /// candidate replaces the current one only if its end moved by less
    /// than `1 / (1 + age_penalty)` of the distance its start moved. Must be
    /// finite and >= 0. Default 0.1.
    pub age_penalty: f64,
    /// Per-input lower bounds on the gap between consecutive stamps, as
    /// `(input, bound_ns)` pairs (`setInterMessageLowerBound`; a later pair
    /// for the same input wins, inputs not listed have bound 0). Lets the policy
    /// prove a candidate optimal (and publish it) before the next message
    /// of a slow input arrives. Must be >= 0 and truthful: a stream that
    /// violates its bound may get a sub-optimal set (violations are
    /// counted in [`InputStats::bound_violations`](crate::sync::InputStats)).
    pub inter_message_lower_bounds: Vec<(usize, Nanos)>,
}

impl Default for ApproximateTimeOptions {
    fn default() -> Self {
        Self {
            queue_size: 10,
            max_interval: DEFAULT_MAX_INTERVAL,
            age_penalty: DEFAULT_AGE_PENALTY,
            inter_message_lower_bounds: Vec::new(),
        }
    }
}

impl ApproximateTimeOptions {
    /// Defaults with the given `queue_size` (the C++ constructor).
    pub fn new(queue_size: usize) -> Self {
        Self {
            queue_size,
            ..Self::default()
        }
    }

    /// Sets [`queue_size`](Self::queue_size).
    pub fn with_queue_size(mut self, queue_size: usize) -> Self {
        self.queue_size = queue_size;
        self
    }

    /// Sets [`max_interval`](Self::max_interval) in ns.
    pub fn with_max_interval(mut self, max_interval: Nanos) -> Self {
        self.max_interval = max_interval;
        self
    }

    /// Sets [`age_penalty`](Self::age_penalty).
    pub fn with_age_penalty(mut self, age_penalty: f64) -> Self {
        self.age_penalty = age_penalty;
        self
    }

    /// Sets the inter-message lower bound (ns) of one input; validated
    /// against the number of inputs by [`ApproximateTime::new`].
    pub fn with_inter_message_lower_bound(mut self, input: usize, bound: Nanos) -> Self {
        self.inter_message_lower_bounds.push((input, bound));
        self
    }

    /// Sets the inter-message lower bounds (ns) of inputs `0..bounds.len()`
    /// at once, replacing any set before.
    pub fn with_inter_message_lower_bounds(mut self, bounds: &[Nanos]) -> Self {
        self.inter_message_lower_bounds = bounds.iter().copied().enumerate().collect();
        self
    }

    fn validate(&self, n_inputs: usize) -> Result<[Nanos; MAX_INPUTS], SyncError> {
        check_n_inputs(n_inputs)?;
        if self.queue_size == 0 {
            return Err(SyncError::ZeroQueueSize);
        }
        if !self.age_penalty.is_finite() || self.age_penalty < 0.0 {
            return Err(SyncError::InvalidAgePenalty(self.age_penalty));
        }
        if self.max_interval < 0 {
            return Err(SyncError::NegativeMaxInterval(self.max_interval));
        }
        let mut bounds = [0; MAX_INPUTS];
        for &(input, bound) in &self.inter_message_lower_bounds {
            check_index(input, n_inputs)?;
            if bound < 0 {
                return Err(SyncError::NegativeLowerBound { input, bound });
            }
            bounds[input] = bound;
        }
        Ok(bounds)
    }
}

/// One input's queue: `[0, past)` is the C++ `past` vector, `[past, len)` the C++ deque.
#[derive(Debug, Clone)]
struct Input<M> {
    queue: VecDeque<(Nanos, M)>,
    past: usize,
    /// C++ `has_dropped_messages_[i]`.
    has_dropped: bool,
    last_pushed: Option<Nanos>,
}

impl<M> Input<M> {
    /// Whether the C++ deque (not counting `past`) is non-empty.
    fn deque_non_empty(&self) -> bool {
        self.past < self.queue.len()
    }

    /// Stamp at the front of the C++ deque.
    fn deque_front(&self) -> Option<Nanos> {
        self.queue.get(self.past).map(|(s, _)| *s)
    }

    /// Stamp at the back of the C++ `past` vector.
    fn past_back(&self) -> Option<Nanos> {
        self.past
            .checked_sub(1)
            .and_then(|i| self.queue.get(i))
            .map(|(s, _)| *s)
    }
}

/// The ApproximateTime policy (adaptive best-match, message_filters semantics).
///
/// See the [module docs](crate::sync) for the algorithm and its guarantees.
#[derive(Debug, Clone)]
pub struct ApproximateTime<M> {
    n: usize,
    queue_size: usize,
    max_interval: Nanos,
    /// `1 + age_penalty`.
    age_scale: f64,
    lower_bounds: [Nanos; MAX_INPUTS],
    inputs: Vec<Input<M>>,
    /// C++ `pivot_` (`None` = `NO_PIVOT`, i.e. no candidate).
    pivot: Option<usize>,
    pivot_time: Nanos,
    candidate_start: Nanos,
    candidate_end: Nanos,
    stats: SyncStats,
}

impl<M> ApproximateTime<M> {
    /// A policy for `n_inputs` inputs (2..=9).
    pub fn new(n_inputs: usize, options: ApproximateTimeOptions) -> Result<Self, SyncError> {
        let lower_bounds = options.validate(n_inputs)?;
        // queue_size + 1: a push may briefly hold one more before dropping.
        let cap = options.queue_size.saturating_add(1).min(1 << 16);
        let inputs = (0..n_inputs)
            .map(|_| Input {
                queue: VecDeque::with_capacity(cap),
                past: 0,
                has_dropped: false,
                last_pushed: None,
            })
            .collect();
        Ok(Self {
            n: n_inputs,
            queue_size: options.queue_size,
            max_interval: options.max_interval,
            age_scale: 1.0 + options.age_penalty,
            lower_bounds,
            inputs,
            pivot: None,
            pivot_time: 0,
            candidate_start: 0,
            candidate_end: 0,
            stats: SyncStats::new(n_inputs),
        })
    }

    /// The options in force.
    pub fn options(&self) -> ApproximateTimeOptions {
        ApproximateTimeOptions {
            queue_size: self.queue_size,
            max_interval: self.max_interval,
            age_penalty: self.age_scale - 1.0,
            inter_message_lower_bounds: self.lower_bounds[..self.n]
                .iter()
                .copied()
                .enumerate()
                .collect(),
        }
    }

    /// Whether a candidate set is currently held back (waiting for proof of optimality).
    pub fn has_candidate(&self) -> bool {
        self.pivot.is_some()
    }

    /// `rclcpp::Duration * double` as used by the C++ policy: scale the
    /// nanoseconds and truncate toward zero (saturating).
    fn penalized(&self, d: Nanos) -> Nanos {
        (d as f64 * self.age_scale) as Nanos
    }

    fn all_deques_non_empty(&self) -> bool {
        self.inputs.iter().all(Input::deque_non_empty)
    }

    /// C++ `getCandidateBoundary` over the given per-input times: with
    /// `end == false` the first minimum, with `end == true` the last maximum
    /// (the C++ `(t < time) ^ end` test).
    fn boundary(times: &[Nanos], end: bool) -> (usize, Nanos) {
        let mut index = 0;
        let mut time = times[0];
        for (i, &t) in times.iter().enumerate() {
            if (t < time) ^ end {
                time = t;
                index = i;
            }
        }
        (index, time)
    }

    /// Fronts of the C++ deques; call only when all are non-empty.
    fn fronts(&self) -> [Nanos; MAX_INPUTS] {
        let mut t = [0; MAX_INPUTS];
        for (slot, input) in t.iter_mut().zip(&self.inputs) {
            *slot = input.deque_front().unwrap_or(Nanos::MAX);
        }
        t
    }

    /// C++ `getVirtualTime<i>` for all inputs (requires a candidate).
    fn virtual_times(&self) -> [Nanos; MAX_INPUTS] {
        let mut t = [0; MAX_INPUTS];
        for (i, (slot, input)) in t.iter_mut().zip(&self.inputs).enumerate() {
            *slot = match input.deque_front() {
                Some(front) => front,
                None => {
                    // Past is non-empty because a candidate exists; fall back
                    // to the pivot time defensively.
                    let last = input.past_back().unwrap_or(self.pivot_time);
                    last.saturating_add(self.lower_bounds[i])
                        .max(self.pivot_time)
                }
            };
        }
        t
    }

    /// C++ `dequeDeleteFront(i)`; only called without a candidate (`past == 0`).
    fn delete_front(&mut self, i: usize) {
        let input = &mut self.inputs[i];
        debug_assert_eq!(input.past, 0);
        if input.queue.pop_front().is_some() {
            self.stats.at(i).dropped += 1;
        }
    }

    /// C++ `dequeMoveFrontToPast(i)`.
    fn move_front_to_past(&mut self, i: usize) {
        let input = &mut self.inputs[i];
        if input.deque_non_empty() {
            input.past += 1;
        }
    }

    /// C++ `makeCandidate()`: the fronts become the candidate and every
    /// `past` message (older than the new candidate) is dropped.
    fn make_candidate(&mut self) {
        for (i, input) in self.inputs.iter_mut().enumerate() {
            let n = input.past;
            input.queue.drain(..n);
            input.past = 0;
            self.stats.at(i).dropped += n as u64;
        }
    }

    /// C++ `recover<i>()` for every input.
    fn recover_all(&mut self) {
        for input in &mut self.inputs {
            input.past = 0;
        }
    }

    /// C++ `publishCandidate()`: recover hidden messages, pop the
    /// candidate's message from every input and emit it.
    fn publish(&mut self, out: &mut Vec<MatchedSet<M>>) {
        let mut set = MatchedSet::with_len(self.n);
        for (i, input) in self.inputs.iter_mut().enumerate() {
            input.past = 0;
            if let Some((stamp, msg)) = input.queue.pop_front() {
                set.put(i, stamp, msg);
            }
        }
        self.stats.count_set();
        self.pivot = None;
        out.push(set);
    }

    /// C++ `process()`.
    fn process(&mut self, out: &mut Vec<MatchedSet<M>>) {
        while self.all_deques_non_empty() {
            let fronts = self.fronts();
            let (end_index, end_time) = Self::boundary(&fronts[..self.n], true);
            let (start_index, start_time) = Self::boundary(&fronts[..self.n], false);
            for (i, input) in self.inputs.iter_mut().enumerate() {
                if i != end_index {
                    // No dropped message could have been better than the ones
                    // we hold, so this input may be a pivot again.
                    input.has_dropped = false;
                }
            }
            let pivot = match self.pivot {
                None => {
                    // No candidate (and `past` is empty everywhere).
                    if end_time.saturating_sub(start_time) > self.max_interval
                        || self.inputs[end_index].has_dropped
                    {
                        // Too wide, or the would-be pivot lost messages:
                        // the earliest front cannot be part of a set.
                        self.delete_front(start_index);
                        continue;
                    }
                    self.make_candidate();
                    self.candidate_start = start_time;
                    self.candidate_end = end_time;
                    self.pivot = Some(end_index);
                    self.pivot_time = end_time;
                    self.move_front_to_past(start_index);
                    end_index
                }
                Some(pivot) => {
                    let end_shift = self.penalized(end_time.saturating_sub(self.candidate_end));
                    if end_shift >= start_time.saturating_sub(self.candidate_start) {
                        // Not better than the current candidate.
                        self.move_front_to_past(start_index);
                    } else {
                        // Better: it becomes the candidate, same pivot.
                        self.make_candidate();
                        self.candidate_start = start_time;
                        self.candidate_end = end_time;
                        self.move_front_to_past(start_index);
                    }
                    pivot
                }
            };
            let age_check = self.penalized(end_time.saturating_sub(self.candidate_end));
            if start_index == pivot {
                // All candidates for this pivot examined: publish the best.
                self.publish(out);
            } else if age_check >= self.pivot_time.saturating_sub(self.candidate_start) {
                // Provably optimal: every later candidate contains
                // [pivot_time, end_time], which is already too wide.
                self.publish(out);
            } else if !self.all_deques_non_empty() {
                self.virtual_search(out);
            }
        }
    }

    /// The second half of C++ `process()`: use the inter-message lower
    /// bounds to move optimistically over the inputs that ran dry and try
    /// to prove the candidate optimal; undo the moves if that fails.
    fn virtual_search(&mut self, out: &mut Vec<MatchedSet<M>>) {
        let mut moves = [0usize; MAX_INPUTS];
        loop {
            let times = self.virtual_times();
            let (_, end_time) = Self::boundary(&times[..self.n], true);
            let (start_index, start_time) = Self::boundary(&times[..self.n], false);
            let end_shift = self.penalized(end_time.saturating_sub(self.candidate_end));
            if end_shift >= self.pivot_time.saturating_sub(self.candidate_start) {
                // Proven optimal; publishing also undoes the virtual moves.
                self.publish(out);
                return;
            }
            if end_shift < start_time.saturating_sub(self.candidate_start)
                || !self.inputs[start_index].deque_non_empty()
            {
                // An optimistic future candidate would beat ours: cannot
                // prove optimality yet. (The second test never holds, as
                // start_time < pivot_time here; it guards the move below.)
                for (input, &k) in self.inputs.iter_mut().zip(&moves) {
                    input.past -= k;
                }
                return;
            }
            self.move_front_to_past(start_index);
            moves[start_index] += 1;
        }
    }

    fn push_impl(
        &mut self,
        input: usize,
        stamp: Nanos,
        msg: M,
        out: &mut Vec<MatchedSet<M>>,
    ) -> Result<usize, SyncError> {
        check_index(input, self.n)?;
        let before = out.len();
        let bound = self.lower_bounds[input];
        let slot = &mut self.inputs[input];
        self.stats.count_push(input, slot.last_pushed, stamp, bound);
        slot.last_pushed = Some(stamp);
        let was_empty = !slot.deque_non_empty();
        slot.queue.push_back((stamp, msg));
        if was_empty && self.all_deques_non_empty() {
            self.process(out);
        }
        // During process() this input may have held queue_size + 1 messages.
        if self.inputs[input].queue.len() > self.queue_size {
            // Cancel the ongoing candidate search, drop the oldest message.
            self.recover_all();
            let slot = &mut self.inputs[input];
            if slot.queue.pop_front().is_some() {
                self.stats.at(input).dropped += 1;
            }
            slot.has_dropped = true;
            if self.pivot.take().is_some() {
                // The candidate is gone; maybe a new one can be formed.
                self.process(out);
            }
        }
        Ok(out.len() - before)
    }
}

impl<M> SyncPolicy<M> for ApproximateTime<M> {
    fn n_inputs(&self) -> usize {
        self.n
    }

    fn push(
        &mut self,
        input: usize,
        stamp: Nanos,
        msg: M,
        out: &mut Vec<MatchedSet<M>>,
    ) -> Result<usize, SyncError> {
        self.push_impl(input, stamp, msg, out)
    }

    fn stats(&self) -> &SyncStats {
        &self.stats
    }

    fn queue_len(&self, input: usize) -> Option<usize> {
        self.inputs.get(input).map(|i| i.queue.len())
    }

    fn clear(&mut self) {
        for (i, input) in self.inputs.iter_mut().enumerate() {
            self.stats.at(i).dropped += input.queue.len() as u64;
            input.queue.clear();
            input.past = 0;
            input.has_dropped = false;
            input.last_pushed = None;
        }
        self.pivot = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Out = Vec<MatchedSet<u32>>;

    fn sync(n: usize, opts: ApproximateTimeOptions) -> ApproximateTime<u32> {
        ApproximateTime::new(n, opts).unwrap()
    }

    fn stamps(out: &Out) -> Vec<Vec<Nanos>> {
        out.iter().map(|s| s.stamps().to_vec()).collect()
    }

    #[test]
    fn rejects_bad_options() {
        let ok = ApproximateTimeOptions::new(5);
        assert_eq!(
            ApproximateTime::<u32>::new(1, ok.clone()).unwrap_err(),
            SyncError::InputCount(1)
        );
        assert_eq!(
            ApproximateTime::<u32>::new(10, ok.clone()).unwrap_err(),
            SyncError::InputCount(10)
        );
        assert_eq!(
            ApproximateTime::<u32>::new(2, ok.clone().with_queue_size(0)).unwrap_err(),
            SyncError::ZeroQueueSize
        );
        assert!(matches!(
            ApproximateTime::<u32>::new(2, ok.clone().with_age_penalty(-0.5)),
            Err(SyncError::InvalidAgePenalty(_))
        ));
        assert!(matches!(
            ApproximateTime::<u32>::new(2, ok.clone().with_age_penalty(f64::NAN)),
            Err(SyncError::InvalidAgePenalty(_))
        ));
        assert_eq!(
            ApproximateTime::<u32>::new(2, ok.clone().with_max_interval(-1)).unwrap_err(),
            SyncError::NegativeMaxInterval(-1)
        );
        assert_eq!(
            ApproximateTime::<u32>::new(2, ok.clone().with_inter_message_lower_bound(1, -3))
                .unwrap_err(),
            SyncError::NegativeLowerBound {
                input: 1,
                bound: -3
            }
        );
        assert_eq!(
            ApproximateTime::<u32>::new(2, ok.clone().with_inter_message_lower_bound(2, 3))
                .unwrap_err(),
            SyncError::InputOutOfRange {
                index: 2,
                n_inputs: 2
            }
        );
        assert!(ApproximateTime::<u32>::new(
            3,
            ok.clone().with_inter_message_lower_bound(usize::MAX, 3)
        )
        .is_err());
        let mut s = sync(2, ok);
        let mut out = Out::new();
        assert_eq!(
            s.push(2, 0, 0, &mut out).unwrap_err(),
            SyncError::InputOutOfRange {
                index: 2,
                n_inputs: 2
            }
        );
        assert_eq!(s.stats().inputs()[0].pushed, 0);
    }

    #[test]
    fn two_inputs_pair_nearest() {
        // Camera at 0, 10, 20 ... and a lidar offset by 3: pairs (0,3), (10,13), ...
        let mut s = sync(2, ApproximateTimeOptions::new(10));
        let mut out = Out::new();
        for k in 0..5 {
            s.push(0, k * 10, 0, &mut out).unwrap();
            s.push(1, k * 10 + 3, 1, &mut out).unwrap();
        }
        assert_eq!(
            stamps(&out),
            vec![vec![0, 3], vec![10, 13], vec![20, 23], vec![30, 33]]
        );
        // (40, 43) is still a candidate: a later input-0 message could be closer to 43.
        assert!(s.has_candidate());
        s.push(0, 50, 0, &mut out).unwrap();
        assert_eq!(stamps(&out).last().unwrap(), &vec![40, 43]);
        assert_eq!(s.stats().sets_emitted(), 5);
    }

    #[test]
    fn three_inputs_picks_tightest_set_for_pivot() {
        let mut s = sync(3, ApproximateTimeOptions::new(10).with_age_penalty(0.0));
        let mut out = Out::new();
        // Input 2 (the slow one) at 100; inputs 0/1 at 10 ms with jitter.
        for (i, t) in [
            (0, 80),
            (1, 82),
            (0, 90),
            (1, 93),
            (2, 100),
            (0, 101),
            (1, 99),
        ] {
            s.push(i, t, 0, &mut out).unwrap();
        }
        assert!(out.is_empty());
        // Inputs 0 and 1 have moved past 100: the set around 100 is optimal.
        s.push(0, 111, 0, &mut out).unwrap();
        s.push(1, 109, 0, &mut out).unwrap();
        assert_eq!(stamps(&out), vec![vec![101, 99, 100]]);
        // Older messages were dropped: 80, 90 on input 0 and 82, 93 on input 1.
        let st = s.stats();
        assert_eq!(st.inputs()[0].dropped, 2);
        assert_eq!(st.inputs()[1].dropped, 2);
        assert_eq!(st.inputs()[2].dropped, 0);
    }

    #[test]
    fn early_publication_when_provably_optimal() {
        // Pivot is input 2 at 5; input 0's next message at 100 proves that no
        // later set can be better, so {0, 1, 5} is published without waiting
        // for inputs 1 and 2.
        let mut s = sync(3, ApproximateTimeOptions::new(10));
        let mut out = Out::new();
        s.push(0, 0, 0, &mut out).unwrap();
        s.push(1, 1, 1, &mut out).unwrap();
        s.push(2, 5, 2, &mut out).unwrap();
        assert!(out.is_empty());
        assert!(s.has_candidate());
        assert_eq!(s.push(0, 100, 0, &mut out).unwrap(), 1);
        assert_eq!(stamps(&out), vec![vec![0, 1, 5]]);
        assert_eq!(s.queue_len(0), Some(1));
        assert_eq!(s.queue_len(1), Some(0));
    }

    #[test]
    fn early_publication_through_lower_bound() {
        // Without a bound, {0, 1} must wait: input 0's next message could be at 1.
        let mut s = sync(2, ApproximateTimeOptions::new(10));
        let mut out = Out::new();
        s.push(0, 0, 0, &mut out).unwrap();
        s.push(1, 1, 1, &mut out).unwrap();
        assert!(out.is_empty());
        // With "input 0 is at least 5 ns apart", the next input-0 message is
        // at >= 5, so {0, 1} is already optimal (virtual search).
        let mut s = sync(
            2,
            ApproximateTimeOptions::new(10).with_inter_message_lower_bound(0, 5),
        );
        s.push(0, 0, 0, &mut out).unwrap();
        s.push(1, 1, 1, &mut out).unwrap();
        assert_eq!(stamps(&out), vec![vec![0, 1]]);
        assert!(!s.has_candidate());
    }

    #[test]
    fn lower_bound_only_proves_what_it_can() {
        // Bound 1 on input 0: its next message may be as early as 1, before
        // the pivot at 3, so {0, 3} cannot be proven optimal and is held.
        let mut s = sync(
            2,
            ApproximateTimeOptions::new(10)
                .with_age_penalty(0.0)
                .with_inter_message_lower_bounds(&[1, 0]),
        );
        let mut out = Out::new();
        s.push(0, 0, 0, &mut out).unwrap();
        s.push(1, 3, 1, &mut out).unwrap();
        assert!(out.is_empty());
        // The next input-0 message at 2 is closer to 3: it replaces 0.
        s.push(0, 2, 0, &mut out).unwrap();
        assert!(out.is_empty());
        s.push(0, 4, 0, &mut out).unwrap();
        assert_eq!(stamps(&out), vec![vec![2, 3]]);
        assert_eq!(s.stats().inputs()[0].dropped, 1);
        // A push violating the bound is counted.
        s.push(0, 4, 0, &mut out).unwrap();
        assert_eq!(s.stats().inputs()[0].bound_violations, 1);
    }

    #[test]
    fn max_interval_discards_too_wide_sets() {
        let mut s = sync(2, ApproximateTimeOptions::new(10).with_max_interval(5));
        let mut out = Out::new();
        s.push(0, 0, 0, &mut out).unwrap();
        s.push(1, 20, 1, &mut out).unwrap(); // span 20 > 5: input 0's 0 is dropped
        assert_eq!(s.stats().inputs()[0].dropped, 1);
        s.push(0, 18, 0, &mut out).unwrap();
        s.push(0, 30, 0, &mut out).unwrap();
        assert_eq!(stamps(&out), vec![vec![18, 20]]);
    }

    #[test]
    fn overflow_drops_oldest_and_continues() {
        // queue_size 2: input 0 runs ahead with 0, 10, 20; 0 is dropped.
        let mut s = sync(2, ApproximateTimeOptions::new(2));
        let mut out = Out::new();
        for t in [0, 10, 20] {
            s.push(0, t, 0, &mut out).unwrap();
        }
        assert_eq!(s.queue_len(0), Some(2));
        assert_eq!(s.stats().inputs()[0].dropped, 1);
        s.push(1, 15, 1, &mut out).unwrap();
        assert_eq!(stamps(&out), vec![vec![10, 15]]);
        assert_eq!(s.queue_len(0), Some(1));
    }

    #[test]
    fn overflow_of_pivot_input_cancels_candidate() {
        // The pivot input overflows: candidate {0, 1} is cancelled, its
        // message 1 dropped, and as the pivot input has dropped messages the
        // old front 0 of input 0 is dropped too (C++ has_dropped_messages_).
        let mut s = sync(2, ApproximateTimeOptions::new(2));
        let mut out = Out::new();
        s.push(0, 0, 0, &mut out).unwrap();
        s.push(1, 1, 1, &mut out).unwrap();
        assert!(s.has_candidate());
        s.push(1, 2, 1, &mut out).unwrap();
        s.push(1, 3, 1, &mut out).unwrap();
        assert!(out.is_empty());
        assert!(!s.has_candidate());
        assert_eq!(s.stats().inputs()[0].dropped, 1);
        assert_eq!(s.stats().inputs()[1].dropped, 1);
        assert_eq!(s.queue_len(0), Some(0));
        assert_eq!(s.queue_len(1), Some(2));
        // Input 1 stays flagged while it is the latest front (ties: the last
        // input wins the end), so {2, 2} is not formed: 2 is dropped too.
        s.push(0, 2, 0, &mut out).unwrap();
        assert_eq!(s.stats().inputs()[0].dropped, 2);
        // Once input 0 is the latest front, input 1's flag is cleared.
        s.push(0, 10, 0, &mut out).unwrap();
        s.push(1, 20, 1, &mut out).unwrap();
        assert_eq!(stamps(&out), vec![vec![10, 3]]);
        assert_eq!(s.stats().inputs()[1].dropped, 2);
    }

    #[test]
    fn age_penalty_prefers_older_set() {
        // Pivot: input 2 at 10. Candidate S0 = {0, 5, 10}; then S1 =
        // {14, 5, 10}: its start moved by 5 and its end by 4. With penalty 0
        // S1 is better (4 < 5); with penalty 0.5 it is not (4 * 1.5 >= 5).
        for (penalty, expect) in [(0.0, [14, 5, 10]), (0.5, [0, 5, 10])] {
            let mut s = sync(3, ApproximateTimeOptions::new(10).with_age_penalty(penalty));
            let mut out = Out::new();
            for (i, t) in [(0, 0), (1, 5), (2, 10), (0, 14)] {
                s.push(i, t, 0, &mut out).unwrap();
            }
            assert!(out.is_empty());
            s.push(1, 20, 0, &mut out).unwrap();
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].stamps(), &expect[..], "penalty {penalty}");
        }
    }

    #[test]
    fn clear_counts_pending_as_dropped() {
        let mut s = sync(3, ApproximateTimeOptions::new(4));
        let mut out = Out::new();
        s.push(0, 0, 0, &mut out).unwrap();
        s.push(1, 0, 0, &mut out).unwrap();
        s.clear();
        assert_eq!(s.stats().total_dropped(), 2);
        assert_eq!(s.queue_len(0), Some(0));
        assert!(!s.has_candidate());
    }

    #[test]
    fn options_round_trip() {
        let o = ApproximateTimeOptions::new(7)
            .with_max_interval(9)
            .with_age_penalty(0.25)
            .with_inter_message_lower_bound(1, 4);
        let s = sync(3, o);
        assert_eq!(
            s.options().inter_message_lower_bounds,
            vec![(0, 0), (1, 4), (2, 0)]
        );
        assert_eq!(s.options().queue_size, 7);
        assert_eq!(s.options().max_interval, 9);
    }
}
