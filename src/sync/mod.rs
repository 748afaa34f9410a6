//! Time synchronisation of several message streams with ROS 2
//! `message_filters` semantics, sans-io: no clocks, threads or I/O. The
//! caller pushes `(input, stamp, message)` and gets matched sets back.
//!
//! ```
//! use tensegrity_denkf::sync::{ApproximateTime, ApproximateTimeOptions, MatchedSet, SyncPolicy};
//!
//! // Two IMUs at 50 Hz, a few ms apart; sets may span at most 10 ms.
//! let opts = ApproximateTimeOptions::new(10).with_max_interval(10_000_000);
//! let mut sync = ApproximateTime::<&str>::new(2, opts)?;
//! let mut sets: Vec<MatchedSet<&str>> = Vec::new();
//! for k in 0..3 {
//!     let t = k * 20_000_000; // ns
//!     sync.push(0, t, "imu0", &mut sets)?;
//!     sync.push(1, t + 3_000_000, "imu1", &mut sets)?;
//! }
//! // The last pair waits: a later imu0 message could still be closer.
//! assert_eq!(sets.len(), 2);
//! assert_eq!(sets[1].stamps(), &[20_000_000, 23_000_000]);
//! assert_eq!(sets[1].message(1), Some(&"imu1"));
//! assert_eq!(sync.stats().sets_emitted(), 2);
//! # Ok::<(), tensegrity_denkf::sync::SyncError>(())
//! ```
//!
//! # Conventions
//!
//! * Stamps and durations are `i64` nanoseconds ([`Nanos`]).
//! * A policy has `n` inputs, `2 <= n <= 9` (as message_filters' 9 slots),
//!   fixed at construction; all inputs carry the same message type `M`
//!   (use an enum for heterogeneous topics).
//! * Each input must be pushed in stamp order (message_filters assumes the
//!   same; out-of-order pushes are counted in [`InputStats::out_of_order`]).
//! * [`SyncPolicy::push`] appends zero or more [`MatchedSet`]s to a
//!   caller-owned `Vec` and returns how many. A set holds one `(stamp,
//!   message)` per input, in input order. Sets are stored inline; once the
//!   queues are warm, a push does not allocate.
//! * Invalid options or input indices give a [`SyncError`]; nothing panics.
//! * Every message ends up exactly once as matched, dropped or still queued:
//!   `pushed == matched + dropped + queue_len` per input ([`SyncStats`]).
//! * Headerless inputs (`allow_headerless`): stamp them at arrival with
//!   [`ArrivalStamper`].
//!
//! # `ExactTime` ([`ExactTime`])
//!
//! Port of `sync_policies::ExactTime`: a set is emitted when every input
//! has a message with the same stamp. Pending partial sets are kept per
//! stamp; `queue_size` bounds their number (the oldest is dropped when
//! exceeded), and emitting a set drops every partial set with an older or
//! equal stamp. See [`exact`] for the correspondence with the C++ code.
//!
//! # `ApproximateTime` ([`ApproximateTime`])
//!
//! Port of `sync_policies::ApproximateTime` (the adaptive algorithm of
//! message_filters, `approximate_time.h`), same decisions in the same
//! order; the storage is explained in [`approximate`]. Per input the
//! policy holds a *deque* of messages not yet examined and a *past* list of
//! messages the search moved over. Correspondence:
//!
//! * **push** (C++ `add<i>`): append to input `i`'s deque; if that deque was
//!   empty and now all deques are non-empty, run `process()`. Inter-message
//!   bound checks (C++ `checkInterMessageBound`, which only logs) become the
//!   counters [`InputStats::out_of_order`] and [`InputStats::bound_violations`].
//!   Then, if input `i` holds more than `queue_size` messages (deque + past),
//!   cancel the search (`recover` of every input), drop input `i`'s oldest
//!   message, mark `i` as having dropped messages, destroy the candidate
//!   and, if there was one, run `process()` again.
//! * **`process()`**, while every deque is non-empty: take the fronts;
//!   *start* = first input with the earliest front, *end* = last input with
//!   the latest front (the C++ `(t < time) ^ end` tie-breaking). Every input
//!   other than *end* loses its dropped-messages mark.
//!   * Without a candidate: if `end - start > max_interval`, or the *end*
//!     input has dropped messages, drop the *start* front (`dequeDeleteFront`)
//!     and retry. Otherwise the fronts become the candidate (`makeCandidate`),
//!     the *end* input becomes the **pivot** at `pivot_time = end`, and the
//!     start front moves to past (`dequeMoveFrontToPast`).
//!   * With a candidate `[c_start, c_end]`: the fronts are a better
//!     candidate iff `(end - c_end) * (1 + age_penalty) < start - c_start`;
//!     if so they replace it (`makeCandidate`, which drops every past
//!     message: they are older than the new candidate). Either way the
//!     start front moves to past.
//!   * Publication (`publishCandidate`: recover the past messages, emit the
//!     candidate, delete it from the queues): when the start input *is* the
//!     pivot (all candidates containing the pivot message were examined);
//!     or early, when `(end - c_end) * (1 + age_penalty) >= pivot_time -
//!     c_start` (every later candidate contains `[pivot_time, end]` and is
//!     provably no better); or, when some deque ran dry, through the
//!     **virtual search**: an empty input's next stamp is bounded below by
//!     `max(last + inter_message_lower_bound, pivot_time)`; using these
//!     optimistic stamps the search keeps moving the earliest front to past
//!     until the candidate is proven optimal (publish) or an optimistic
//!     candidate would beat it (undo the virtual moves, `recover(k)`, and
//!     wait for more messages).
//!
//! ## What the chosen sets are
//!
//! With queues that never overflow and truthful lower bounds, the output
//! does not depend on how the inputs' arrivals interleave. Each set is
//! built as follows from the messages remaining after the previous set
//! (those later than its members): drop earliest fronts while the fronts
//! span more than `max_interval`; the latest front is the pivot message
//! `P`; the published set contains `P` and maximises
//! `start - (1 + age_penalty) * end` among *all* sets of remaining messages
//! that contain `P` (the first such set in the search order on ties). With
//! `age_penalty == 0` that is the minimal-span set containing `P`. Messages
//! older than a published set are dropped. Sets are strictly increasing
//! per input; no message is in two sets; every set spans at most
//! `max_interval`. `tests/sync_properties.rs` checks these against a
//! brute-force search.
//!
//! ## Numerical note
//!
//! `Duration * double` is computed as `(ns as f64 * (1 + age_penalty)) as
//! i64` (truncation toward zero, saturating), like rclcpp's
//! `Duration::operator*`, which uses `long double` in recent releases; the
//! results can differ only when a product needs more than 53 bits.
//! Stamp differences saturate instead of throwing.

pub mod approximate;
mod error;
pub mod exact;
mod headerless;
mod set;

pub use approximate::{
    ApproximateTime, ApproximateTimeOptions, DEFAULT_AGE_PENALTY, DEFAULT_MAX_INTERVAL,
};
pub use error::SyncError;
pub use exact::{ExactTime, ExactTimeOptions};
pub use headerless::ArrivalStamper;
pub use set::{InputStats, MatchedSet, SyncStats};

/// Nanoseconds: stamps (since any epoch) and durations.
pub type Nanos = i64;

/// Largest number of inputs (message_filters supports 9 topics).
pub const MAX_INPUTS: usize = 9;

/// A synchronisation policy: push stamped messages, receive matched sets.
///
/// Object safe: `Box<dyn SyncPolicy<M>>` picks a policy at run time.
pub trait SyncPolicy<M> {
    /// Number of inputs.
    fn n_inputs(&self) -> usize;

    /// Feeds one message of `input` stamped `stamp` (ns). Every set this
    /// completes is appended to `out`; returns how many were appended.
    /// Fails only if `input >= n_inputs()` (and then changes nothing).
    fn push(
        &mut self,
        input: usize,
        stamp: Nanos,
        msg: M,
        out: &mut Vec<MatchedSet<M>>,
    ) -> Result<usize, SyncError>;

    /// Counters per input and sets emitted.
    fn stats(&self) -> &SyncStats;

    /// Messages of `input` currently held; `None` if out of range.
    fn queue_len(&self, input: usize) -> Option<usize>;

    /// Drops every held message (counted as dropped) and restarts matching,
    /// e.g. after a time jump; counters are kept.
    fn clear(&mut self);
}
