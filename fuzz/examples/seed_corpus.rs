//! Writes seed inputs for the `cdr_decode` and `bag_reader` targets:
//! `cargo run --manifest-path fuzz/Cargo.toml --example seed_corpus -- OUT_DIR [BAG...]`.
//!
//! `OUT_DIR/cdr_decode/` gets, for every message type, its default value and a filled-in one
//! (CDR little endian), a big-endian header, and the first messages of each topic of the given
//! bags; `OUT_DIR/bag_reader/` gets small bags holding one message of every type, uncompressed,
//! zstd and lz4, in one chunk or many, and small bags of one short-schema topic.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tensegrity_denkf::bag::{BagCompression, BagReader, BagWriter, BagWriterOptions, QosProfile};
use tensegrity_denkf::msg::builtin_interfaces::Time;
use tensegrity_denkf::msg::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use tensegrity_denkf::msg::geometry_msgs::{
    Point, PoseWithCovarianceStamped, Quaternion, TransformStamped, Vector3, WrenchStamped,
};
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::std_msgs::Header;
use tensegrity_denkf::msg::tf2_msgs::TFMessage;
use tensegrity_denkf::msg::{cdr, EnsembleState, PressureCommand, RosMessage, VirtualForce};

/// The selector byte of each type name in the `cdr_decode` target (its order of types).
fn selectors() -> HashMap<&'static str, u8> {
    let mut names: Vec<&'static str> = Vec::new();
    macro_rules! add {
        ($ty:ty) => {
            names.push(<$ty as RosMessage>::type_name());
        };
    }
    tensegrity_denkf::for_each_message_type!(add);
    names
        .into_iter()
        .enumerate()
        .map(|(i, n)| (n, i as u8))
        .collect()
}

fn header(frame: &str) -> Header {
    Header {
        stamp: Time {
            sec: 1_767_225_600,
            nanosec: 33_333_333,
        },
        frame_id: frame.into(),
    }
}

fn samples() -> (
    Imu,
    PressureCommand,
    EnsembleState,
    VirtualForce,
    TFMessage,
    DiagnosticArray,
    PoseWithCovarianceStamped,
    WrenchStamped,
) {
    let mut imu = Imu {
        header: header("imu_05"),
        ..Default::default()
    };
    imu.linear_acceleration = Vector3 {
        x: 0.1,
        y: -0.2,
        z: 9.81,
    };
    imu.orientation_covariance[0] = -1.0;
    let pressure = PressureCommand {
        header: header("base"),
        pressures: (0..24).map(|i| 1000.0 * i as f64).collect(),
    };
    let ensemble = EnsembleState {
        header: header("base"),
        ensemble_size: 2,
        state_dim: 7,
        rate_hz: 30.0,
        used_observation: true,
        mean: vec![0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0],
        covariance: vec![1e-4; 49],
        members: vec![0.25; 14],
    };
    let force = VirtualForce {
        header: header("base"),
        delta: 1.5,
        p: 10.0,
        position_scale: 1000.0,
        residual: vec![1e-3; 7],
        contact_threshold: 5.0,
        contact: false,
    };
    let mut transform = TransformStamped {
        header: header("base"),
        child_frame_id: "tip".into(),
        ..Default::default()
    };
    transform.transform.rotation = Quaternion {
        x: 0.0,
        y: 0.0,
        z: std::f64::consts::FRAC_1_SQRT_2,
        w: std::f64::consts::FRAC_1_SQRT_2,
    };
    let tf = TFMessage {
        transforms: vec![transform.clone(), transform],
    };
    let diagnostics = DiagnosticArray {
        header: header(""),
        status: vec![DiagnosticStatus {
            level: 1,
            name: "denkf: inputs".into(),
            message: "IMU 5 late".into(),
            hardware_id: "arm".into(),
            values: vec![
                KeyValue {
                    key: "rate_hz".into(),
                    value: "30.0".into(),
                },
                KeyValue {
                    key: "ticks".into(),
                    value: "12".into(),
                },
            ],
        }],
    };
    let mut pose = PoseWithCovarianceStamped {
        header: header("base"),
        ..Default::default()
    };
    pose.pose.pose.position = Point {
        x: 0.01,
        y: 0.02,
        z: 0.5,
    };
    pose.pose.covariance[0] = 1e-6;
    let mut wrench = WrenchStamped {
        header: header("tip"),
        ..Default::default()
    };
    wrench.wrench.force.z = -2.0;
    (
        imu,
        pressure,
        ensemble,
        force,
        tf,
        diagnostics,
        pose,
        wrench,
    )
}

struct Seeds {
    dir: PathBuf,
    selectors: HashMap<&'static str, u8>,
    count: usize,
}

impl Seeds {
    fn raw(&mut self, type_name: &str, payload: &[u8]) {
        let selector = self.selectors[type_name];
        let mut data = vec![selector];
        data.extend_from_slice(payload);
        let name = format!(
            "{:02}-{}-{}",
            selector,
            type_name.replace('/', "_"),
            self.count
        );
        std::fs::write(self.dir.join(name), data).expect("writing a seed");
        self.count += 1;
    }

    fn message<T: RosMessage>(&mut self, value: &T) {
        let payload = cdr::encode(value).expect("encoding a seed");
        self.raw(T::type_name(), &payload);
    }
}

fn cdr_seeds(out: &Path, bags: &[String]) {
    let dir = out.join("cdr_decode");
    std::fs::create_dir_all(&dir).expect("creating the seed directory");
    let mut seeds = Seeds {
        dir,
        selectors: selectors(),
        count: 0,
    };
    macro_rules! default_seed {
        ($ty:ty) => {
            seeds.message(&<$ty>::default());
        };
    }
    tensegrity_denkf::for_each_message_type!(default_seed);

    let (imu, pressure, ensemble, force, tf, diagnostics, pose, wrench) = samples();
    seeds.message(&imu);
    seeds.message(&pressure);
    seeds.message(&ensemble);
    seeds.message(&force);
    seeds.message(&tf);
    seeds.message(&diagnostics);
    seeds.message(&pose);
    seeds.message(&wrench);
    seeds.message(&header("base"));

    // A big-endian (CDR_BE) header: sec, nanosec, then the string "base" with its NUL.
    let mut be = vec![0x00, 0x00, 0x00, 0x00];
    be.extend_from_slice(&7i32.to_be_bytes());
    be.extend_from_slice(&5u32.to_be_bytes());
    be.extend_from_slice(&5u32.to_be_bytes());
    be.extend_from_slice(b"base\0");
    seeds.raw(Header::type_name(), &be);

    for bag in bags {
        let mut per_topic: HashMap<String, usize> = HashMap::new();
        for item in BagReader::open(bag).expect("opening a seed bag") {
            let message = item.expect("reading a seed bag");
            if !seeds
                .selectors
                .contains_key(message.topic.type_name.as_str())
            {
                continue;
            }
            let n = per_topic.entry(message.topic.name.clone()).or_default();
            if *n < 1 {
                seeds.raw(&message.topic.type_name, &message.data);
            }
            *n += 1;
        }
    }
}

fn bag_seeds(out: &Path) {
    let dir = out.join("bag_reader");
    std::fs::create_dir_all(&dir).expect("creating the seed directory");
    let (imu, pressure, ensemble, force, tf, diagnostics, pose, wrench) = samples();
    for (compression, chunk_size, name) in [
        (BagCompression::None, 768 * 1024, "all-types-none.mcap"),
        (BagCompression::Zstd, 768 * 1024, "all-types-zstd.mcap"),
        (BagCompression::Lz4, 768 * 1024, "all-types-lz4.mcap"),
        (
            BagCompression::Zstd,
            256,
            "all-types-zstd-small-chunks.mcap",
        ),
    ] {
        let path = dir.join(name);
        let options = BagWriterOptions::default()
            .with_compression(compression)
            .with_chunk_size(chunk_size);
        let mut w = BagWriter::create(&path, options).expect("creating a seed bag");
        put(&mut w, "/arm/imu/mount_05", &imu);
        put(&mut w, "/arm/pressure", &pressure);
        put(&mut w, "/denkf/ensemble", &ensemble);
        put(&mut w, "/denkf/virtual_force", &force);
        put(&mut w, "/tf", &tf);
        put(&mut w, "/diagnostics", &diagnostics);
        put(&mut w, "/denkf/pose", &pose);
        put(&mut w, "/sim/push_wrench", &wrench);
        w.finish().expect("finishing a seed bag");
    }
    // Small ones: one topic of a short schema, three messages.
    for (compression, chunk_size, name) in [
        (BagCompression::None, 64, "points-none.mcap"),
        (BagCompression::Zstd, 768 * 1024, "points-zstd.mcap"),
        (BagCompression::Lz4, 64, "points-lz4.mcap"),
    ] {
        let options = BagWriterOptions::default()
            .with_compression(compression)
            .with_chunk_size(chunk_size);
        let mut w = BagWriter::create(dir.join(name), options).expect("creating a seed bag");
        let id = w
            .add_topic::<Point>("/p", &QosProfile::sensor_data(5))
            .expect("adding a seed topic");
        for i in 0..3u32 {
            let p = Point {
                x: f64::from(i),
                y: 0.5,
                z: -1.0,
            };
            w.write(id, u64::from(i) * 10, u64::from(i) * 10, &p)
                .expect("writing a seed bag");
        }
        w.finish().expect("finishing a seed bag");
    }
}

/// Adds a topic of `value`'s type and writes `value` on it.
fn put<T: RosMessage>(writer: &mut BagWriter, topic: &str, value: &T) {
    let id = writer
        .add_topic::<T>(topic, &QosProfile::reliable(10))
        .expect("adding a seed topic");
    writer
        .write(id, 1_000, 1_000, value)
        .expect("writing a seed bag");
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some((out, bags)) = args.split_first() else {
        eprintln!("usage: seed_corpus OUT_DIR [BAG...]");
        std::process::exit(2);
    };
    let out = PathBuf::from(out);
    cdr_seeds(&out, bags);
    bag_seeds(&out);
}
