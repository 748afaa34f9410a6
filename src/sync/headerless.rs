//! Stamps for headerless inputs (message_filters' `allow_headerless`).
//!
//! message_filters stamps a message without a `std_msgs/Header` with its
//! receipt time. Sans-io, the caller supplies that arrival time (from
//! whatever clock it uses); [`ArrivalStamper`] turns it into the stamp
//! handed to a policy. Arrival stamps are clamped to be non-decreasing per
//! input, so a clock stepping backwards cannot feed a policy out-of-order
//! messages (both policies assume per-input stamp order).

use crate::sync::error::{check_index, check_n_inputs};
use crate::sync::{MatchedSet, Nanos, SyncError, SyncPolicy, MAX_INPUTS};

/// Per-input arrival stamping for headerless messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArrivalStamper {
    n: usize,
    last: [Option<Nanos>; MAX_INPUTS],
}

impl ArrivalStamper {
    /// A stamper for `n_inputs` inputs (2..=9).
    pub fn new(n_inputs: usize) -> Result<Self, SyncError> {
        check_n_inputs(n_inputs)?;
        Ok(Self {
            n: n_inputs,
            last: [None; MAX_INPUTS],
        })
    }

    /// The stamp for a message of `input` that arrived at `arrival_ns`:
    /// `arrival_ns`, or the previous stamp of that input if the clock went
    /// backwards.
    pub fn stamp(&mut self, input: usize, arrival_ns: Nanos) -> Result<Nanos, SyncError> {
        check_index(input, self.n)?;
        let stamp = self.last[input].map_or(arrival_ns, |l| l.max(arrival_ns));
        self.last[input] = Some(stamp);
        Ok(stamp)
    }

    /// `header_ns` if the message has a header stamp, else the arrival stamp
    /// (what message_filters does per input with `allow_headerless`).
    pub fn stamp_or_arrival(
        &mut self,
        input: usize,
        header_ns: Option<Nanos>,
        arrival_ns: Nanos,
    ) -> Result<Nanos, SyncError> {
        match header_ns {
            Some(h) => {
                check_index(input, self.n)?;
                Ok(h)
            }
            None => self.stamp(input, arrival_ns),
        }
    }

    /// Stamps `msg` at arrival and pushes it into `policy`.
    pub fn push<M, P: SyncPolicy<M> + ?Sized>(
        &mut self,
        policy: &mut P,
        input: usize,
        arrival_ns: Nanos,
        msg: M,
        out: &mut Vec<MatchedSet<M>>,
    ) -> Result<usize, SyncError> {
        let stamp = self.stamp(input, arrival_ns)?;
        policy.push(input, stamp, msg, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sync::{ExactTime, ExactTimeOptions};

    #[test]
    fn stamps_are_monotonic_per_input() {
        let mut st = ArrivalStamper::new(2).unwrap();
        assert_eq!(st.stamp(0, 100).unwrap(), 100);
        assert_eq!(st.stamp(0, 90).unwrap(), 100);
        assert_eq!(st.stamp(1, 90).unwrap(), 90);
        assert_eq!(st.stamp_or_arrival(1, Some(5), 200).unwrap(), 5);
        assert_eq!(st.stamp_or_arrival(1, None, 200).unwrap(), 200);
        assert!(st.stamp(2, 0).is_err());
        assert!(ArrivalStamper::new(1).is_err());
    }

    #[test]
    fn pushes_into_a_policy() {
        let mut st = ArrivalStamper::new(2).unwrap();
        let mut sync = ExactTime::new(2, ExactTimeOptions::new(4)).unwrap();
        let mut out = Vec::new();
        st.push(&mut sync, 0, 7, 'a', &mut out).unwrap();
        st.push(&mut sync, 1, 7, 'b', &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].stamps(), &[7, 7]);
    }
}
