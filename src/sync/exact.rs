//! `ExactTime`: a port of `message_filters::sync_policies::ExactTime`
//! (ROS 2, `include/message_filters/sync_policies/exact_time.h`).
//!
//! The C++ policy keeps a `std::map<Time, Tuple>` of partially filled
//! tuples. Here the map is a `VecDeque` sorted by stamp (pushes are
//! usually at the back, and at most `queue_size + 1` tuples exist), each
//! tuple storing its messages inline, so a warm push does not allocate.
//!
//! | C++ (`add`, `checkTuple`, `clearOldTuples`)            | here |
//! |--------------------------------------------------------|------|
//! | `tuples_[stamp]` then `get<i>(t) = evt`                 | find or insert the tuple; a message already there for that input is replaced (the old one counts as dropped) |
//! | tuple full → `signal`, `last_signal_time_ = stamp`, erase | emit a [`MatchedSet`] |
//! | `clearOldTuples()`: drop tuples with stamp <= last signal | same (their messages count as dropped) |
//! | `while tuples_.size() > queue_size_` drop the oldest tuple | same |
//!
//! Note: `queue_size` counts *pending stamps* (tuples), as in C++, so it also
//! bounds each input's queue. C++ treats `queue_size == 0` as unbounded;
//! here it is rejected ([`SyncError::ZeroQueueSize`]).

use std::collections::VecDeque;

use crate::sync::error::{check_index, check_n_inputs};
use crate::sync::{MatchedSet, Nanos, SyncError, SyncPolicy, SyncStats, MAX_INPUTS};

/// Options of [`ExactTime`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExactTimeOptions {
    /// Maximum number of distinct pending stamps (partially filled sets).
    /// When exceeded, the oldest pending set is dropped with all its
    /// messages. Must be >= 1.
    pub queue_size: usize,
}

impl Default for ExactTimeOptions {
    fn default() -> Self {
        Self { queue_size: 10 }
    }
}

impl ExactTimeOptions {
    /// Options with the given `queue_size` (the C++ constructor).
    pub fn new(queue_size: usize) -> Self {
        Self { queue_size }
    }

    /// Sets [`queue_size`](Self::queue_size).
    pub fn with_queue_size(mut self, queue_size: usize) -> Self {
        self.queue_size = queue_size;
        self
    }
}

#[derive(Debug, Clone)]
struct Tuple<M> {
    stamp: Nanos,
    msgs: [Option<M>; MAX_INPUTS],
    filled: usize,
}

/// The ExactTime policy: emits a set when every input has a message with the same stamp.
#[derive(Debug, Clone)]
pub struct ExactTime<M> {
    n: usize,
    queue_size: usize,
    tuples: VecDeque<Tuple<M>>,
    last_signal: Option<Nanos>,
    last_pushed: [Option<Nanos>; MAX_INPUTS],
    queued: [usize; MAX_INPUTS],
    stats: SyncStats,
}

impl<M> ExactTime<M> {
    /// A policy for `n_inputs` inputs (2..=9).
    pub fn new(n_inputs: usize, options: ExactTimeOptions) -> Result<Self, SyncError> {
        check_n_inputs(n_inputs)?;
        if options.queue_size == 0 {
            return Err(SyncError::ZeroQueueSize);
        }
        Ok(Self {
            n: n_inputs,
            queue_size: options.queue_size,
            tuples: VecDeque::with_capacity(options.queue_size.saturating_add(1).min(1 << 16)),
            last_signal: None,
            last_pushed: [None; MAX_INPUTS],
            queued: [0; MAX_INPUTS],
            stats: SyncStats::new(n_inputs),
        })
    }

    /// The options in force.
    pub fn options(&self) -> ExactTimeOptions {
        ExactTimeOptions::new(self.queue_size)
    }

    /// Stamp of the last emitted set (C++ `getLastSignalTime`).
    pub fn last_signal_time(&self) -> Option<Nanos> {
        self.last_signal
    }

    /// Number of pending (partially filled) stamps.
    pub fn pending_stamps(&self) -> usize {
        self.tuples.len()
    }

    fn drop_tuple(&mut self, tuple: Tuple<M>) {
        for (i, m) in tuple.msgs.iter().enumerate().take(self.n) {
            if m.is_some() {
                self.stats.at(i).dropped += 1;
                self.queued[i] -= 1;
            }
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
        self.stats
            .count_push(input, self.last_pushed[input], stamp, 0);
        self.last_pushed[input] = Some(stamp);

        let pos = match self.tuples.binary_search_by_key(&stamp, |t| t.stamp) {
            Ok(pos) => pos,
            Err(pos) => {
                self.tuples.insert(
                    pos,
                    Tuple {
                        stamp,
                        msgs: std::array::from_fn(|_| None),
                        filled: 0,
                    },
                );
                pos
            }
        };
        let tuple = &mut self.tuples[pos];
        if tuple.msgs[input].replace(msg).is_some() {
            // Same input, same stamp: C++ overwrites the earlier message.
            self.stats.at(input).dropped += 1;
        } else {
            tuple.filled += 1;
            self.queued[input] += 1;
        }

        let mut emitted = 0;
        if tuple.filled == self.n {
            if let Some(tuple) = self.tuples.remove(pos) {
                let mut set = MatchedSet::with_len(self.n);
                for (i, m) in tuple.msgs.into_iter().enumerate().take(self.n) {
                    if let Some(m) = m {
                        set.put(i, stamp, m);
                        self.queued[i] -= 1;
                    }
                }
                self.stats.count_set();
                out.push(set);
                emitted = 1;
            }
            self.last_signal = Some(stamp);
            // clearOldTuples(): nothing at or before the emitted stamp can complete.
            while self.tuples.front().is_some_and(|t| t.stamp <= stamp) {
                if let Some(old) = self.tuples.pop_front() {
                    self.drop_tuple(old);
                }
            }
        }
        while self.tuples.len() > self.queue_size {
            if let Some(old) = self.tuples.pop_front() {
                self.drop_tuple(old);
            }
        }
        Ok(emitted)
    }
}

impl<M> SyncPolicy<M> for ExactTime<M> {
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
        (input < self.n).then(|| self.queued[input])
    }

    fn clear(&mut self) {
        while let Some(t) = self.tuples.pop_front() {
            self.drop_tuple(t);
        }
        self.last_pushed = [None; MAX_INPUTS];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Out = Vec<MatchedSet<&'static str>>;

    #[test]
    fn rejects_bad_options() {
        assert_eq!(
            ExactTime::<()>::new(2, ExactTimeOptions::new(0)).unwrap_err(),
            SyncError::ZeroQueueSize
        );
        assert_eq!(
            ExactTime::<()>::new(0, ExactTimeOptions::new(3)).unwrap_err(),
            SyncError::InputCount(0)
        );
        let mut s = ExactTime::new(3, ExactTimeOptions::new(3)).unwrap();
        let mut out = Vec::new();
        assert!(matches!(
            s.push(3, 0, (), &mut out),
            Err(SyncError::InputOutOfRange { index: 3, .. })
        ));
    }

    #[test]
    fn matches_equal_stamps_only() {
        let mut s = ExactTime::new(3, ExactTimeOptions::new(10)).unwrap();
        let mut out = Out::new();
        s.push(0, 10, "a10", &mut out).unwrap();
        s.push(1, 10, "b10", &mut out).unwrap();
        s.push(2, 11, "c11", &mut out).unwrap();
        assert!(out.is_empty());
        assert_eq!(s.push(2, 10, "c10", &mut out).unwrap(), 1);
        let set = &out[0];
        assert_eq!(set.stamps(), &[10, 10, 10]);
        assert_eq!(set.message(2), Some(&"c10"));
        // c11 is newer than the emitted stamp and stays pending.
        assert_eq!(s.queue_len(2), Some(1));
        assert_eq!(s.last_signal_time(), Some(10));
    }

    #[test]
    fn emission_drops_older_partial_sets() {
        let mut s = ExactTime::new(2, ExactTimeOptions::new(10)).unwrap();
        let mut out = Out::new();
        s.push(0, 1, "a1", &mut out).unwrap();
        s.push(0, 2, "a2", &mut out).unwrap();
        s.push(1, 3, "b3", &mut out).unwrap();
        s.push(0, 3, "a3", &mut out).unwrap();
        assert_eq!(out.len(), 1);
        // a1 and a2 can never complete: dropped.
        assert_eq!(s.stats().inputs()[0].dropped, 2);
        assert_eq!(s.pending_stamps(), 0);
        // A late message (stamp <= last signal) waits until the next emission.
        s.push(1, 2, "b2", &mut out).unwrap();
        assert_eq!(s.pending_stamps(), 1);
        s.push(0, 4, "a4", &mut out).unwrap();
        s.push(1, 4, "b4", &mut out).unwrap();
        assert_eq!(out.len(), 2);
        assert_eq!(s.stats().inputs()[1].dropped, 1);
    }

    #[test]
    fn overflow_drops_oldest_stamp() {
        let mut s = ExactTime::new(2, ExactTimeOptions::new(2)).unwrap();
        let mut out = Out::new();
        s.push(0, 1, "a1", &mut out).unwrap();
        s.push(0, 2, "a2", &mut out).unwrap();
        s.push(1, 3, "b3", &mut out).unwrap(); // third stamp: 1 is dropped
        assert_eq!(s.pending_stamps(), 2);
        assert_eq!(s.stats().inputs()[0].dropped, 1);
        s.push(1, 1, "b1", &mut out).unwrap(); // 1 again: oldest, dropped again
        assert!(out.is_empty());
        assert_eq!(s.stats().inputs()[1].dropped, 1);
        s.push(1, 2, "b2", &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].stamps(), &[2, 2]);
    }

    #[test]
    fn duplicate_stamp_on_one_input_replaces() {
        let mut s = ExactTime::new(2, ExactTimeOptions::new(4)).unwrap();
        let mut out = Out::new();
        s.push(0, 5, "old", &mut out).unwrap();
        s.push(0, 5, "new", &mut out).unwrap();
        s.push(1, 5, "b", &mut out).unwrap();
        assert_eq!(out[0].message(0), Some(&"new"));
        let st = s.stats().inputs()[0];
        assert_eq!((st.pushed, st.matched, st.dropped), (2, 1, 1));
    }
}
