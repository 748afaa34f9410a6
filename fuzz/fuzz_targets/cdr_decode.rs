//! CDR decoding of every message type the crate mirrors.
//!
//! The first byte picks the type (modulo their number), the rest is the payload, encapsulation
//! header included. Decoding must never panic; a payload that decodes must re-encode, the
//! re-encoding must decode, and encoding that again must give the same bytes (bytes, not values:
//! NaN != NaN). For stamped types, the leading header must decode alone and its encoding must be
//! the prefix of the message's.

#![no_main]

use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use tensegrity_denkf::msg::{cdr, RosMessage};

fn check<T: RosMessage>(payload: &[u8]) {
    let Ok(value) = cdr::decode::<T>(payload) else {
        return;
    };
    let name = T::type_name();
    let bytes = cdr::encode(&value).unwrap_or_else(|e| panic!("{name}: re-encoding failed: {e}"));
    let again: T = cdr::decode(&bytes).unwrap_or_else(|e| panic!("{name}: re-encoded bytes: {e}"));
    let bytes_again = cdr::encode(&again).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(bytes, bytes_again, "{name}: encoding does not round-trip");

    if cdr::definition_starts_with_header(T::DEF.definition) {
        let header = cdr::decode_header(payload)
            .unwrap_or_else(|e| panic!("{name}: message decodes but its header does not: {e}"));
        let header_bytes = cdr::encode(&header).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            bytes.starts_with(&header_bytes),
            "{name}: the header's encoding is not the message's prefix"
        );
    }
}

type Check = fn(&[u8]);

fn checks() -> &'static [Check] {
    static CHECKS: OnceLock<Vec<Check>> = OnceLock::new();
    CHECKS.get_or_init(|| {
        let mut all: Vec<Check> = Vec::new();
        macro_rules! add {
            ($ty:ty) => {
                all.push(check::<$ty>);
            };
        }
        tensegrity_denkf::for_each_message_type!(add);
        all
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&selector, payload)) = data.split_first() else {
        return;
    };
    let checks = checks();
    checks[selector as usize % checks.len()](payload);
});
