//! The model manifest's parser and validator on arbitrary UTF-8.
//!
//! Parsing must never panic; a manifest that is accepted must serialise, and its JSON must be
//! accepted again and serialise to the same text.

#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;
use tensegrity_denkf::onnx::Manifest;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz/manifest.json");
    let Ok(manifest) = Manifest::from_json(text, path) else {
        return;
    };
    let json = manifest.to_json();
    let again = Manifest::from_json(&json, path)
        .unwrap_or_else(|e| panic!("an accepted manifest's JSON is refused: {e}"));
    assert_eq!(
        json,
        again.to_json(),
        "the manifest's JSON does not round-trip"
    );
    let _ = manifest.state_normalisation();
});
