//! The `.msg` files and rosbags' standard ROS 2 definitions are the reference for every message
//! type's CDR layout: values serialised by rosbags decode in Rust to the same values, our bytes
//! decode in rosbags to the same values and equal rosbags' bytes, and our schema texts parse to
//! the reference fields.

mod common;

use tensegrity_denkf::msg::{cdr, RosMessage};

fn safe(type_name: &str) -> String {
    type_name.replace('/', "__")
}

#[test]
fn every_message_matches_rosbags_both_ways() {
    let dir = tempfile::tempdir().unwrap();
    let mut names: Vec<&'static str> = Vec::new();
    macro_rules! name {
        ($ty:ty) => {
            names.push(<$ty as RosMessage>::type_name());
        };
    }
    tensegrity_denkf::for_each_message_type!(name);
    assert!(names.len() >= 22);

    let mut args: Vec<std::ffi::OsString> = vec![
        "generate".into(),
        dir.path().into(),
        common::msgs_dir().into(),
    ];
    args.extend(names.iter().map(Into::into));
    common::run_python("msg_layout.py", &args);

    // Rosbags' bytes decode in Rust to the values rosbags serialised; then our own encoding.
    let mut checked = 0;
    macro_rules! check {
        ($ty:ty) => {{
            let stem = safe(<$ty as RosMessage>::type_name());
            let json = std::fs::read_to_string(dir.path().join(format!("{stem}.json"))).unwrap();
            let expected: $ty = serde_json::from_str(&json)
                .unwrap_or_else(|e| panic!("{stem}: JSON does not fit the Rust type: {e}"));
            let theirs = std::fs::read(dir.path().join(format!("{stem}.py.cdr"))).unwrap();
            let decoded: $ty = cdr::decode(&theirs)
                .unwrap_or_else(|e| panic!("{stem}: rosbags' bytes do not decode in Rust: {e}"));
            assert_eq!(
                decoded, expected,
                "{stem}: rosbags' bytes decode to other values"
            );
            let ours = cdr::encode(&expected).unwrap();
            std::fs::write(dir.path().join(format!("{stem}.rs.cdr")), &ours).unwrap();
            std::fs::write(
                dir.path().join(format!("{stem}.schema")),
                <$ty as RosMessage>::schema_text(),
            )
            .unwrap();
            checked += 1;
        }};
    }
    tensegrity_denkf::for_each_message_type!(check);
    assert_eq!(checked, names.len());

    args[0] = "check".into();
    let report = common::run_python("msg_layout.py", &args);
    assert!(
        report.contains(&format!(
            "checked {} message types, 0 failures",
            names.len()
        )),
        "{report}"
    );
}

#[test]
fn truncated_and_foreign_payloads_are_errors() {
    use tensegrity_denkf::msg::sensor_msgs::Imu;
    let bytes = cdr::encode(&Imu::default()).unwrap();
    for cut in [0, 3, 4, 20, bytes.len() - 1] {
        assert!(
            cdr::decode::<Imu>(&bytes[..cut]).is_err(),
            "cut at {cut} decoded"
        );
    }
    let mut xcdr2 = bytes.clone();
    xcdr2[1] = 0x07;
    assert!(matches!(
        cdr::decode::<Imu>(&xcdr2),
        Err(cdr::CdrError::UnsupportedEncapsulation(0x0007))
    ));
}
