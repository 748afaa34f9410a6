//! Params files and `--ros-args`, as `denkf run` combines them, on arbitrary UTF-8.
//!
//! The input is a params file, optionally followed by command-line arguments, each after a NUL.
//! The file is parsed for the node `denkf`; with arguments, they are parsed as `--ros-args`, the
//! node's names resolved, the `-p` overrides set into the file's section and the result parsed
//! again (what `denkf run` does, without the files). Nothing may panic.

#![no_main]

use libfuzzer_sys::fuzz_target;
use serde_yaml::Value;
use tensegrity_denkf::node::ros_args::{apply_overrides, flatten_params, params_section_key};
use tensegrity_denkf::node::RosArgs;
use tensegrity_denkf::params::DenkfParams;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut pieces = text.split('\0');
    let file = pieces.next().unwrap_or_default();
    let args: Vec<&str> = pieces.collect();

    if let Ok(params) = DenkfParams::from_params_file(file, "denkf") {
        assert!(
            params.validate().is_ok(),
            "accepted parameters fail validation"
        );
        assert!(params.schedule.sensor_timeout_s() > 0.0);
        let _ = params.sync_topics();
    }
    if args.is_empty() {
        return;
    }

    let Ok(ros) = RosArgs::parse(&args) else {
        return;
    };
    let names = ros.names("denkf");
    let _ = names.fully_qualified();
    for topic in ["~/pose", "pose", "/tf", "~", "imu/l1"] {
        let _ = ros.remap(&names, topic);
    }
    let Ok(Value::Mapping(mut doc)) = serde_yaml::from_str::<Value>(file) else {
        return;
    };
    let key = params_section_key(&doc, &names).unwrap_or_else(|| names.name.clone());
    if apply_overrides(&mut doc, &key, &ros.params).is_err() {
        return;
    }
    let Ok(merged) = serde_yaml::to_string(&doc) else {
        return;
    };
    let _ = DenkfParams::from_params_file(&merged, &key);
    if let Some(section) = doc.get(key.as_str()).and_then(|s| s.get("ros__parameters")) {
        let _ = flatten_params(section);
    }
});
