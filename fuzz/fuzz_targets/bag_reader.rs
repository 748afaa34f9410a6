//! The bag reader over arbitrary bytes, written to a file (the reader opens paths).
//!
//! Reading must end with messages and at most one error, never a panic, and must not allocate
//! more than the file could hold (run with `-malloc_limit_mb`). Every message is decoded as the
//! type its topic was recorded with, when the crate mirrors that type.

#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;
use tensegrity_denkf::bag::{BagMessage, BagReader};
use tensegrity_denkf::msg::RosMessage;

fn bag_path() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let shm = PathBuf::from("/dev/shm");
        let dir = if shm.is_dir() {
            shm
        } else {
            std::env::temp_dir()
        };
        dir.join(format!("denkf-fuzz-bag-{}.mcap", std::process::id()))
    })
}

type Decode = fn(&BagMessage) -> bool;

fn decode_as<T: RosMessage>(message: &BagMessage) -> bool {
    message.decode::<T>().is_ok()
}

fn decoders() -> &'static [(&'static str, Decode)] {
    static DECODERS: OnceLock<Vec<(&'static str, Decode)>> = OnceLock::new();
    DECODERS.get_or_init(|| {
        let mut all: Vec<(&'static str, Decode)> = Vec::new();
        macro_rules! add {
            ($ty:ty) => {
                all.push((<$ty as RosMessage>::type_name(), decode_as::<$ty>));
            };
        }
        tensegrity_denkf::for_each_message_type!(add);
        all
    })
}

fuzz_target!(|data: &[u8]| {
    let path = bag_path();
    std::fs::write(path, data).expect("writing the bag file");
    let Ok(mut reader) = BagReader::open(path) else {
        return;
    };
    let mut failed = false;
    for item in reader.by_ref() {
        assert!(!failed, "the reader went on after an error");
        match item {
            Ok(message) => {
                if let Some((_, decode)) = decoders()
                    .iter()
                    .find(|(name, _)| *name == message.topic.type_name)
                {
                    decode(&message);
                }
            }
            Err(e) => {
                let _ = e.to_string();
                failed = true;
            }
        }
    }
    assert!(reader.next().is_none(), "the reader went on after its end");
    let _ = reader.topics().count();
});
