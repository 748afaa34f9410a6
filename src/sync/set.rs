//! Matched sets and per-input statistics shared by all policies.

use crate::sync::{Nanos, MAX_INPUTS};

/// One synchronised set: exactly one message per input, in input order.
///
/// Stored inline (no heap allocation per set); inputs beyond
/// [`len`](Self::len) are unused.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchedSet<M> {
    len: usize,
    stamps: [Nanos; MAX_INPUTS],
    msgs: [Option<M>; MAX_INPUTS],
}

impl<M> MatchedSet<M> {
    /// An empty set for `n` inputs, filled by [`put`](Self::put).
    pub(crate) fn with_len(len: usize) -> Self {
        Self {
            len,
            stamps: [0; MAX_INPUTS],
            msgs: std::array::from_fn(|_| None),
        }
    }

    pub(crate) fn put(&mut self, input: usize, stamp: Nanos, msg: M) {
        self.stamps[input] = stamp;
        self.msgs[input] = Some(msg);
    }

    /// Number of inputs (= number of messages) in the set.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always `false`: a set has at least two messages.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The stamps, one per input, in input order.
    pub fn stamps(&self) -> &[Nanos] {
        &self.stamps[..self.len]
    }

    /// Stamp of `input`'s message, `None` if `input >= len()`.
    pub fn stamp(&self, input: usize) -> Option<Nanos> {
        self.stamps().get(input).copied()
    }

    /// `input`'s message, `None` if `input >= len()`.
    pub fn message(&self, input: usize) -> Option<&M> {
        self.msgs[..self.len].get(input).and_then(Option::as_ref)
    }

    /// Stamp and message of `input`.
    pub fn get(&self, input: usize) -> Option<(Nanos, &M)> {
        Some((self.stamp(input)?, self.message(input)?))
    }

    /// `(stamp, &message)` per input, in input order.
    pub fn iter(&self) -> impl Iterator<Item = (Nanos, &M)> + '_ {
        self.stamps()
            .iter()
            .zip(self.msgs[..self.len].iter())
            .filter_map(|(s, m)| Some((*s, m.as_ref()?)))
    }

    /// Earliest stamp of the set.
    pub fn start(&self) -> Nanos {
        self.stamps().iter().copied().min().unwrap_or(0)
    }

    /// Latest stamp of the set.
    pub fn end(&self) -> Nanos {
        self.stamps().iter().copied().max().unwrap_or(0)
    }

    /// `end() - start()`: the quantity ApproximateTime minimises.
    pub fn span(&self) -> Nanos {
        self.end().saturating_sub(self.start())
    }

    /// Moves the messages out, `(stamp, message)` per input in input order.
    pub fn into_vec(self) -> Vec<(Nanos, M)> {
        self.into_iter().collect()
    }
}

impl<M> IntoIterator for MatchedSet<M> {
    type Item = (Nanos, M);
    type IntoIter = std::iter::FilterMap<
        std::iter::Take<
            std::iter::Zip<
                std::array::IntoIter<Nanos, MAX_INPUTS>,
                std::array::IntoIter<Option<M>, MAX_INPUTS>,
            >,
        >,
        fn((Nanos, Option<M>)) -> Option<(Nanos, M)>,
    >;

    fn into_iter(self) -> Self::IntoIter {
        fn pair<M>((s, m): (Nanos, Option<M>)) -> Option<(Nanos, M)> {
            Some((s, m?))
        }
        self.stamps
            .into_iter()
            .zip(self.msgs)
            .take(self.len)
            .filter_map(pair::<M> as fn((Nanos, Option<M>)) -> Option<(Nanos, M)>)
    }
}

/// Counters of one input.
///
/// Invariant after every push: `pushed == matched + dropped + queued`, where
/// `queued` is the policy's `queue_len(input)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputStats {
    /// Messages handed to `push` for this input.
    pub pushed: u64,
    /// Messages that left the policy inside a [`MatchedSet`].
    pub matched: u64,
    /// Messages discarded without being matched (queue overflow, or proven
    /// unusable by the policy).
    pub dropped: u64,
    /// Pushes whose stamp was earlier than the previous push on this input
    /// (message_filters warns "arrived out of order").
    pub out_of_order: u64,
    /// Pushes closer to the previous push on this input than the configured
    /// inter-message lower bound (message_filters warns once; we count all).
    pub bound_violations: u64,
}

/// Counters of a policy: one [`InputStats`] per input plus sets emitted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SyncStats {
    n_inputs: usize,
    inputs: [InputStats; MAX_INPUTS],
    sets_emitted: u64,
}

impl SyncStats {
    pub(crate) fn new(n_inputs: usize) -> Self {
        Self {
            n_inputs,
            inputs: [InputStats::default(); MAX_INPUTS],
            sets_emitted: 0,
        }
    }

    /// Per-input counters, in input order.
    pub fn inputs(&self) -> &[InputStats] {
        &self.inputs[..self.n_inputs]
    }

    /// Counters of one input, `None` if out of range.
    pub fn input(&self, input: usize) -> Option<&InputStats> {
        self.inputs().get(input)
    }

    /// Number of [`MatchedSet`]s emitted so far.
    pub fn sets_emitted(&self) -> u64 {
        self.sets_emitted
    }

    /// Dropped messages summed over inputs.
    pub fn total_dropped(&self) -> u64 {
        self.inputs().iter().map(|s| s.dropped).sum()
    }

    pub(crate) fn at(&mut self, input: usize) -> &mut InputStats {
        &mut self.inputs[input]
    }

    pub(crate) fn count_set(&mut self) {
        self.sets_emitted += 1;
        for s in &mut self.inputs[..self.n_inputs] {
            s.matched += 1;
        }
    }

    /// Records the diagnostics of a push against the previous stamp on that input.
    pub(crate) fn count_push(
        &mut self,
        input: usize,
        previous: Option<Nanos>,
        stamp: Nanos,
        lower_bound: Nanos,
    ) {
        let s = &mut self.inputs[input];
        s.pushed += 1;
        if let Some(prev) = previous {
            if stamp < prev {
                s.out_of_order += 1;
            } else if stamp.saturating_sub(prev) < lower_bound {
                s.bound_violations += 1;
            }
        }
    }
}
