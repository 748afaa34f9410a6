//! Physics, determinism, averaging, fault and configuration tests of the simulated arm.

// Index loops over parallel arrays read more plainly here.
#![allow(clippy::needless_range_loop)]

use tensegrity_denkf::sim::imu::{ACCEL_LSB, GYRO_BIAS_BOUND, GYRO_LSB, GYRO_SCALE_STD};
use tensegrity_denkf::sim::kinematics::body_rate;
use tensegrity_denkf::sim::placements::{
    layer_of, paper_placement, PAPER_D5_SECOND, PAPER_TABLE_AS_PRINTED,
};
use tensegrity_denkf::sim::robot::{SEGMENT_LENGTH_M, TIP_OFFSET_M};
use tensegrity_denkf::sim::*;

const G: f64 = 9.81;

/// Simulated seconds for the long tests: full length in release, shorter unoptimised.
fn secs(release: usize, debug: usize) -> usize {
    if cfg!(debug_assertions) {
        debug
    } else {
        release
    }
}

fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    norm(&[a[0] - b[0], a[1] - b[1], a[2] - b[2]])
}

fn sim(config: SimConfig) -> Simulator {
    Simulator::new(config).expect("valid config")
}

fn rest() -> SimConfig {
    SimConfig::new().with_motion(MotionConfig::rest())
}

/// Every f64 of a sample, as bits (NaN-safe equality).
fn bits(s: &Sample) -> Vec<u64> {
    let mut v = vec![s.index, s.stamp_ns as u64, s.internal_steps as u64, s.trial];
    for r in &s.imus {
        v.extend([r.label as u64, r.stamp_ns as u64, r.deliver_ns as u64]);
        v.extend(r.linear_acceleration.iter().map(|x| x.to_bits()));
        v.extend(r.angular_velocity.iter().map(|x| x.to_bits()));
        v.push(r.valid as u64);
    }
    v.extend(s.missing_labels.iter().map(|&l| l as u64));
    for p in [&s.tip_true, &s.tip_mocap] {
        v.extend(p.position.iter().chain(&p.orientation).map(|x| x.to_bits()));
    }
    v.extend(
        s.pressure_command
            .iter()
            .chain(&s.pressure_current)
            .chain(&s.push.force)
            .chain(&s.push.point)
            .map(|x| x.to_bits()),
    );
    v.extend(
        s.segments
            .iter()
            .flat_map(|g| [g.kx.to_bits(), g.ky.to_bits(), g.strain.to_bits()]),
    );
    v
}

fn reading(s: &Sample, label: u8) -> Option<&ImuReading> {
    s.imus.iter().find(|r| r.label == label)
}

// ---------------------------------------------------------------- at rest

#[test]
fn at_rest_accel_norm_is_g_and_gyro_mean_within_bias_bound() {
    for robot in [
        RobotSpec::the_arm(),
        RobotSpec::from_seed(1),
        RobotSpec::from_seed(2),
    ] {
        let mut s = sim(rest()
            .with_robot(robot)
            .with_all_mounts()
            .with_output_rate_hz(10.0));
        let n = 200; // 20 s
        let mut acc = [[0.0; 3]; 20];
        let mut gyr = [[0.0; 3]; 20];
        for _ in 0..n {
            let sample = s.next_sample();
            assert_eq!(sample.imus.len(), 20);
            for (i, r) in sample.imus.iter().enumerate() {
                for c in 0..3 {
                    acc[i][c] += r.linear_acceleration[c] / n as f64;
                    gyr[i][c] += r.angular_velocity[c] / n as f64;
                }
            }
        }
        // Bias bound, with scale error and 20 s of bias walk (tiny) as margin.
        let bound = GYRO_BIAS_BOUND * (1.0 + 3.0 * GYRO_SCALE_STD) + 1e-3;
        for i in 0..20 {
            let rel = (norm(&acc[i]) - G).abs() / G;
            assert!(rel < 0.01, "IMU {}: |f| = {}", i + 1, norm(&acc[i]));
            for c in 0..3 {
                assert!(gyr[i][c].abs() <= bound, "IMU {} gyro {}", i + 1, gyr[i][c]);
            }
        }
    }
}

#[test]
fn ideal_imus_at_rest_read_gravity_up_in_their_own_frame() {
    let mut s = sim(rest().with_all_mounts().with_sensor_errors(false));
    let sample = s.next_sample();
    for r in &sample.imus {
        assert!((norm(&r.linear_acceleration) - G).abs() < 1e-9);
        assert!(norm(&r.angular_velocity) < 1e-9);
        // f = R^T (0, 0, g): the third row of R, times g.
        let q = s.mount_pose(r.label).unwrap().orientation;
        let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
        let r_zx = 2.0 * (x * z - w * y);
        let r_zy = 2.0 * (y * z + w * x);
        let r_zz = 1.0 - 2.0 * (x * x + y * y);
        let f = r.linear_acceleration;
        assert!((f[0] - G * r_zx).abs() < 1e-9);
        assert!((f[1] - G * r_zy).abs() < 1e-9);
        assert!((f[2] - G * r_zz).abs() < 1e-9);
    }
}

#[test]
fn ideal_imus_follow_the_kinematics_including_motion() {
    // At output rate = internal rate each output is one internal sample, so the signals can be
    // rebuilt from the true mount poses: f_n = R_{n-1}^T (a - g), w_n = log(R_{n-1}^T R_n) / dt.
    let label = 18;
    let cfg = SimConfig::new()
        .with_labels(&[label])
        .with_output_rate_hz(500.0)
        .with_sensor_errors(false)
        .with_pushes(PushConfig::random());
    let mut s = sim(cfg);
    let dt = 1.0 / 500.0;
    let to_rot = |q: [f64; 4]| {
        let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[3], q[0], q[1], q[2],
        ));
        *uq.to_rotation_matrix().matrix()
    };
    let mut hist: Vec<Pose> = vec![s.mount_pose(label).unwrap(); 2];
    let mut max_dyn: f64 = 0.0;
    for _ in 0..5000 {
        let sample = s.next_sample();
        let now = s.mount_pose(label).unwrap();
        let (p2, p1, p0) = (hist[0].position, hist[1].position, now.position);
        let a = nalgebra::Vector3::from_fn(|i, _| (p0[i] - 2.0 * p1[i] + p2[i]) / (dt * dt));
        let r1 = to_rot(hist[1].orientation);
        let f = r1.transpose() * (a - nalgebra::Vector3::new(0.0, 0.0, -G));
        let w = body_rate(&r1, &to_rot(now.orientation), dt);
        let r = &sample.imus[0];
        for c in 0..3 {
            // Poses pass through f64 quaternions: allow their rounding, amplified by 1/dt^2.
            assert!((r.linear_acceleration[c] - f[c]).abs() < 2e-3, "{c}");
            assert!((r.angular_velocity[c] - w[c]).abs() < 1e-6, "{c}");
        }
        max_dyn = max_dyn.max((norm(&r.linear_acceleration) - G).abs());
        hist = vec![hist[1], now];
    }
    assert!(
        max_dyn > 0.3,
        "the motion shows in the accelerometer: {max_dyn}"
    );
}

// ---------------------------------------------------------------- reach and physics

#[test]
fn tip_stays_within_reach_over_a_long_random_run() {
    let mut s = sim(SimConfig::new()
        .with_run_seed(3)
        .with_output_rate_hz(10.0)
        .with_pushes(PushConfig::random()));
    let reach = 5.0 * SEGMENT_LENGTH_M * 1.05 + TIP_OFFSET_M;
    let (mut min_xy, mut max_xy) = (f64::MAX, 0.0_f64);
    let mut trials = 0;
    let duration = secs(1800, 300);
    for _ in 0..(10 * duration) {
        let t = s.next_sample();
        let p = t.tip_true.position;
        assert!(p.iter().all(|x| x.is_finite()));
        assert!(norm(&p) <= reach, "tip {p:?} beyond reach");
        assert!(p[2] > 0.0, "tip below the base: {p:?}");
        assert!(dist(&p, &t.tip_mocap.position) < 3e-3);
        let xy = (p[0] * p[0] + p[1] * p[1]).sqrt();
        min_xy = min_xy.min(xy);
        max_xy = max_xy.max(xy);
        let q = t.tip_true.orientation;
        assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-9 && q[3] >= 0.0);
        trials = t.trial;
    }
    assert!(max_xy - min_xy > 0.3, "workspace {min_xy}..{max_xy}");
    // 1-4 s holds.
    let trials = trials as usize;
    assert!(
        (duration / 5..=duration).contains(&trials),
        "{trials} trials"
    );
}

#[test]
fn a_pressure_step_relaxes_with_a_little_overshoot() {
    let mut s = sim(rest()
        .with_output_rate_hz(100.0)
        .with_sensor_errors(false)
        .with_pressure_noise_std_mpa(0.0));
    let before = s.next_sample().segments[2].ky;
    let mut p = [0.0; 40];
    p[16] = 0.3; // layer 3, cylinder 0: bends toward +x, i.e. +ky
    s.set_pressure_command(p).unwrap();
    let ky: Vec<f64> = (0..800).map(|_| s.next_sample().segments[2].ky).collect();
    let last = *ky.last().unwrap();
    let peak = ky.iter().cloned().fold(f64::MIN, f64::max);
    let step = last - before;
    assert!(step > 0.2, "step {step}");
    let overshoot = (peak - last) / step;
    assert!((0.02..0.2).contains(&overshoot), "overshoot {overshoot}");
}

#[test]
fn valves_lag_the_command() {
    let mut s = sim(rest()
        .with_output_rate_hz(500.0)
        .with_pressure_noise_std_mpa(0.0));
    let mut p = [0.0; 40];
    p[5] = 0.05;
    s.set_pressure_command(p).unwrap();
    let tau = s.robot().valve_time_constants()[5];
    let n = (tau * 500.0).round() as usize;
    let mut cur = vec![];
    for _ in 0..(4 * n) {
        let t = s.next_sample();
        assert_eq!(t.pressure_command[5], 0.05);
        cur.push(t.pressure_current[5]);
    }
    assert!(cur.windows(2).all(|w| w[1] >= w[0]));
    let at_tau = cur[n - 1] / 0.05;
    assert!((0.6..0.67).contains(&at_tau), "{at_tau}");
    assert!(cur[4 * n - 1] / 0.05 > 0.97);
}

#[test]
fn gravity_sag_grows_with_reach() {
    let sag = |p: [f64; 40]| {
        let mut s = sim(SimConfig::new()
            .with_motion(MotionConfig::Hold { pressures: p })
            .with_output_rate_hz(10.0));
        let t = s.nth(30).unwrap();
        let eq = s.robot().equilibrium(&p);
        let d = &t.segments[0];
        ((d.kx - eq[0].kx).powi(2) + (d.ky - eq[0].ky).powi(2)).sqrt()
    };
    let upright = sag([0.0; 40]);
    let mut bent = [0.0; 40];
    for layer in 0..5 {
        bent[8 * layer] = 0.5; // every layer toward +x
    }
    let reaching = sag(bent);
    assert!(
        reaching > 3.0 * upright.max(1e-3),
        "{upright} vs {reaching}"
    );
}

#[test]
fn pushes_deflect_the_tip() {
    let cfg = SimConfig::new().with_run_seed(11).with_output_rate_hz(50.0);
    let mut calm = sim(cfg.clone());
    let mut pushed = sim(cfg.with_pushes(PushConfig::random()));
    let (mut windows, mut was_active) = (0, false);
    let mut deflections = vec![];
    let mut first_push = None;
    let duration = secs(120, 60);
    for k in 0..(50 * duration) {
        let a = calm.next_sample();
        let b = pushed.next_sample();
        if b.push.active {
            let f = norm(&b.push.force);
            assert!(f <= 30.0 + 1e-9);
            first_push.get_or_insert(k);
            if f > 0.9 * 5.0 {
                deflections.push((f, dist(&a.tip_true.position, &b.tip_true.position)));
            }
            assert!(b.push.point[2] > 0.5);
        } else {
            assert_eq!(b.push.force, [0.0; 3]);
        }
        if first_push.is_none() {
            // Before the first push the runs are the same (pushes draw from their own stream).
            assert_eq!(bits(&a), bits(&b));
        }
        if b.push.active && !was_active {
            windows += 1;
        }
        was_active = b.push.active;
    }
    assert!(windows >= duration / 24, "{windows} pushes in {duration} s");
    let strong: Vec<_> = deflections.iter().filter(|(f, _)| *f > 15.0).collect();
    assert!(!strong.is_empty());
    let max_d = deflections.iter().map(|d| d.1).fold(0.0, f64::max);
    assert!(max_d > 0.03, "largest deflection {max_d} m");
}

#[test]
fn a_scripted_push_moves_the_tip_along_the_force_and_it_springs_back() {
    let push = ScriptedPush {
        start_s: 2.0,
        duration_s: 1.5,
        force_n: [20.0, 0.0, 0.0],
        fraction: 1.0,
    };
    let mut s = sim(rest()
        .with_output_rate_hz(10.0)
        .with_pushes(PushConfig::off().with_scripted(push)));
    let x0 = s.nth(9).unwrap().tip_true.position[0]; // t = 1 s
    let during = s.nth(23).unwrap(); // t = 3.4 s
    assert!(during.push.active);
    assert_eq!(during.push.force, [20.0, 0.0, 0.0]);
    assert!(during.tip_true.position[0] - x0 > 0.05);
    let after = s.nth(50).unwrap(); // t = 8.5 s
    assert!(!after.push.active);
    assert!((after.tip_true.position[0] - x0).abs() < 2e-3);
}

// ---------------------------------------------------------------- seeds and placements

#[test]
fn identical_configs_give_bit_identical_samples() {
    let cfg = SimConfig::new()
        .with_run_seed(5)
        .with_pushes(PushConfig::random())
        .with_faults(
            FaultConfig::none()
                .with_stamp_jitter_ns(2e5)
                .with_drop_probability(0.05)
                .with_window(9, 1_000_000_000, 2_000_000_000, FaultKind::NaN),
        );
    let mut a = sim(cfg.clone());
    let mut b = sim(cfg);
    for _ in 0..(50 * secs(60, 20)) {
        assert_eq!(bits(&a.next_sample()), bits(&b.next_sample()));
    }
}

#[test]
fn different_run_seeds_differ_but_share_the_robot() {
    let mut a = sim(SimConfig::new().with_run_seed(1));
    let mut b = sim(SimConfig::new().with_run_seed(2));
    assert_eq!(a.robot(), b.robot());
    let (sa, sb) = (a.nth(100).unwrap(), b.nth(100).unwrap());
    assert_ne!(sa.pressure_command, sb.pressure_command);
    assert!(dist(&sa.tip_true.position, &sb.tip_true.position) > 1e-3);
    assert_ne!(bits(&sa), bits(&sb));
}

#[test]
fn different_robot_seeds_give_different_maps() {
    assert_eq!(RobotSpec::the_arm(), RobotSpec::from_seed(THE_ARM_SEED));
    assert_eq!(RobotSpec::from_seed(1), RobotSpec::from_seed(1));
    let mut p = [0.0; 40];
    for (i, v) in p.iter_mut().enumerate() {
        *v = 0.015 * (i % 7) as f64;
    }
    let maps: Vec<_> = [THE_ARM_SEED, 1, 2]
        .iter()
        .map(|&s| RobotSpec::from_seed(s).equilibrium(&p))
        .collect();
    for i in 0..3 {
        for j in (i + 1)..3 {
            let d: f64 = (0..5)
                .map(|l| {
                    (maps[i][l].kx - maps[j][l].kx).abs() + (maps[i][l].ky - maps[j][l].ky).abs()
                })
                .sum();
            assert!(d > 1e-2, "maps {i} and {j} differ by only {d}");
        }
    }
    // Same run seed, different robot: different recording.
    let mut a = sim(SimConfig::new().with_robot_seed(1));
    let mut b = sim(SimConfig::new().with_robot_seed(2));
    let (sa, sb) = (a.nth(50).unwrap(), b.nth(50).unwrap());
    assert_eq!(sa.pressure_command, sb.pressure_command);
    assert!(dist(&sa.tip_true.position, &sb.tip_true.position) > 1e-4);
}

#[test]
fn different_placements_give_different_imu_signals() {
    let run = |d: usize| {
        let mut s = sim(SimConfig::new()
            .with_paper_placement(d)
            .with_output_rate_hz(10.0));
        (0..100).map(|_| s.next_sample()).collect::<Vec<_>>()
    };
    let (d1, d2) = (run(1), run(2));
    assert_eq!(
        d1[0].imus.iter().map(|r| r.label).collect::<Vec<_>>(),
        vec![1, 4, 9, 14, 18]
    );
    assert_eq!(
        d2[0].imus.iter().map(|r| r.label).collect::<Vec<_>>(),
        vec![1, 5, 9, 15, 19]
    );
    let mut differ = 0;
    for (a, b) in d1.iter().zip(&d2) {
        // The physics is the same...
        assert_eq!(a.tip_true, b.tip_true);
        // ...a shared label reads the same (each IMU has its own noise stream)...
        assert_eq!(reading(a, 9).unwrap(), reading(b, 9).unwrap());
        // ...and the other positions read differently.
        for i in [1, 3, 4] {
            if a.imus[i].linear_acceleration != b.imus[i].linear_acceleration {
                differ += 1;
            }
        }
    }
    assert_eq!(differ, 300);
    // Mounts on one layer differ in orientation (struts at 90 degrees).
    let s = sim(rest());
    let q: Vec<_> = (13..=16).map(|l| s.mount_pose(l).unwrap()).collect();
    for i in 0..4 {
        for j in (i + 1)..4 {
            assert!(dist(&q[i].position, &q[j].position) > 0.05);
        }
    }
}

#[test]
fn the_paper_placement_table() {
    assert_eq!(PAPER_TABLE_AS_PRINTED.len(), 11);
    assert_eq!(paper_placement(1).unwrap(), [1, 4, 9, 14, 18]);
    assert_eq!(paper_placement(5).unwrap(), [2, 6, 10, 13, 17]);
    assert_eq!(paper_placement(10).unwrap(), [4, 8, 12, 15, 19]);
    assert_eq!(PAPER_D5_SECOND, [3, 7, 11, 13, 17]);
    for d in 1..=10 {
        let z = paper_placement(d).unwrap();
        assert_eq!(Placement::Paper(d).resolve().unwrap(), z.to_vec());
        // Every entry as printed appears in the table.
        assert!(PAPER_TABLE_AS_PRINTED.iter().any(|(_, t)| *t == z));
        if d > 1 {
            let layers: Vec<_> = z.iter().map(|&l| layer_of(l)).collect();
            assert_eq!(layers, vec![0, 1, 2, 3, 4], "D{d}");
        }
    }
    assert_eq!(paper_placement(0), Err(SimError::BadPaperPlacement(0)));
    assert_eq!(paper_placement(11), Err(SimError::BadPaperPlacement(11)));
}

// ---------------------------------------------------------------- output averaging

#[test]
fn outputs_at_5_10_30_50_hz_are_box_averages_of_the_same_internal_samples() {
    let base = SimConfig::new()
        .with_run_seed(9)
        .with_pushes(PushConfig::random());
    let run = |hz: f64, n: usize| {
        let mut s = sim(base.clone().with_output_rate_hz(hz));
        (0..n).map(|_| s.next_sample()).collect::<Vec<_>>()
    };
    let secs = 20;
    let s50 = run(50.0, 50 * secs);
    let s30 = run(30.0, 30 * secs);
    let s10 = run(10.0, 10 * secs);
    let s5 = run(5.0, 5 * secs);
    for (hz, s) in [(50.0, &s50), (30.0, &s30), (10.0, &s10), (5.0, &s5)] {
        for (k, t) in s.iter().enumerate() {
            let k = k as u64 + 1;
            assert_eq!(t.index, k);
            assert_eq!(t.stamp_ns, (k as f64 * 1e9 / hz).round() as i64);
        }
        let steps: u32 = s.iter().map(|t| t.internal_steps).sum();
        assert_eq!(steps, 500 * secs as u32, "{hz} Hz");
    }
    // Coarse outputs are the count-weighted means of the fine outputs they span, and poses are
    // sampled at the output instant.
    let check = |coarse: &[Sample], fine: &[Sample], ratio: usize| {
        for (k, c) in coarse.iter().enumerate() {
            let group = &fine[k * ratio..(k + 1) * ratio];
            assert_eq!(c.tip_true, group[ratio - 1].tip_true);
            assert_eq!(c.pressure_command, group[ratio - 1].pressure_command);
            let total: u32 = group.iter().map(|f| f.internal_steps).sum();
            assert_eq!(total, c.internal_steps);
            for i in 0..5 {
                for ax in 0..3 {
                    let w = |f: &Sample, g: bool| {
                        let r = &f.imus[i];
                        let v = if g {
                            r.angular_velocity[ax]
                        } else {
                            r.linear_acceleration[ax]
                        };
                        v * f.internal_steps as f64
                    };
                    let acc: f64 = group.iter().map(|f| w(f, false)).sum::<f64>() / total as f64;
                    let gyr: f64 = group.iter().map(|f| w(f, true)).sum::<f64>() / total as f64;
                    assert!((acc - c.imus[i].linear_acceleration[ax]).abs() < 1e-9);
                    assert!((gyr - c.imus[i].angular_velocity[ax]).abs() < 1e-9);
                }
            }
        }
    };
    check(&s5, &s50, 10);
    check(&s10, &s50, 5);
    check(&s10, &s30, 3);
    assert_eq!(
        s30.iter()
            .take(3)
            .map(|t| t.internal_steps)
            .collect::<Vec<_>>(),
        vec![16, 17, 17]
    );
}

#[test]
fn averaging_lowers_the_noise_as_the_rate_falls() {
    let spread = |hz: f64| {
        let mut s = sim(rest().with_labels(&[3]).with_output_rate_hz(hz));
        let v: Vec<f64> = (0..(hz as usize * secs(40, 20)))
            .map(|_| s.next_sample().imus[0].angular_velocity[0])
            .collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    let (a, b) = (spread(50.0), spread(5.0));
    let ratio = a / b;
    assert!(
        (2.4..4.2).contains(&ratio),
        "{a} / {b} = {ratio} (sqrt(10) expected)"
    );
}

#[test]
fn single_internal_samples_are_quantised_to_16_bits() {
    let mut s = sim(SimConfig::new().with_output_rate_hz(500.0));
    for _ in 0..200 {
        for r in s.next_sample().imus {
            for v in r.linear_acceleration {
                let c = v / ACCEL_LSB;
                assert!((c - c.round()).abs() < 1e-6 && c.abs() <= 32768.0);
            }
            for v in r.angular_velocity {
                let c = v / GYRO_LSB;
                assert!((c - c.round()).abs() < 1e-6);
            }
        }
    }
}

// ---------------------------------------------------------------- faults

#[test]
fn faults_do_what_they_say_and_leave_the_physics_alone() {
    let sec = 1_000_000_000i64;
    let faults = FaultConfig::none()
        .with_window(5, 2 * sec, 3 * sec, FaultKind::Silent)
        .with_window(9, 2 * sec, 3 * sec, FaultKind::NaN)
        .with_window(14, 4 * sec, 5 * sec, FaultKind::Stuck)
        .with_window(
            18,
            sec,
            2 * sec,
            FaultKind::Late {
                delay_ns: 40_000_000,
            },
        )
        .with_clock_offset_ns(1, 7_000_000)
        .with_latency_ns(1_000_000);
    let cfg = SimConfig::new().with_output_rate_hz(20.0);
    let mut clean = sim(cfg.clone());
    let mut faulty = sim(cfg.with_faults(faults));
    let mut stuck_value = None;
    for _ in 0..(20 * 6) {
        let a = clean.next_sample();
        let b = faulty.next_sample();
        let t = b.stamp_ns;
        assert_eq!(a.tip_true, b.tip_true);
        assert_eq!(a.pressure_current, b.pressure_current);
        let in_win = |s: i64, e: i64| t >= s * sec && t < e * sec;
        // Silent: nothing emitted, and said so.
        assert_eq!(reading(&b, 5).is_none(), in_win(2, 3));
        assert_eq!(b.missing_labels.contains(&5), in_win(2, 3));
        // NaN.
        let r9 = reading(&b, 9).unwrap();
        if in_win(2, 3) {
            assert!(r9
                .linear_acceleration
                .iter()
                .chain(&r9.angular_velocity)
                .all(|v| v.is_nan()));
            assert!(!r9.valid);
            assert_eq!(r9.status, ImuStatus::NaN);
        } else {
            assert!(r9.valid);
            let c9 = reading(&a, 9).unwrap();
            assert_eq!(r9.linear_acceleration, c9.linear_acceleration);
            assert_eq!(r9.angular_velocity, c9.angular_velocity);
        }
        // Stuck: the last values from before the window.
        let r14 = reading(&b, 14).unwrap();
        if in_win(4, 5) {
            assert_eq!(r14.status, ImuStatus::Stuck);
            assert_eq!(
                Some((r14.linear_acceleration, r14.angular_velocity)),
                stuck_value
            );
        } else {
            stuck_value = Some((r14.linear_acceleration, r14.angular_velocity));
        }
        // Clock offset shifts stamps; latency and lateness shift deliveries.
        let r1 = reading(&b, 1).unwrap();
        assert_eq!(r1.stamp_ns, t + 7_000_000);
        assert_eq!(r1.deliver_ns, t + 1_000_000);
        let r18 = reading(&b, 18).unwrap();
        assert_eq!(r18.stamp_ns, t);
        if in_win(1, 2) {
            assert_eq!(r18.deliver_ns, t + 41_000_000);
            assert_eq!(r18.status, ImuStatus::Late);
        } else {
            assert_eq!(r18.deliver_ns, t + 1_000_000);
        }
        // Values of unaffected IMUs are untouched.
        assert_eq!(
            reading(&a, 19).map(|r| r.linear_acceleration),
            reading(&b, 19).map(|r| r.linear_acceleration)
        );
    }
}

#[test]
fn jitter_and_drops_have_their_configured_statistics() {
    let cfg = SimConfig::new().with_output_rate_hz(50.0).with_faults(
        FaultConfig::none()
            .with_stamp_jitter_ns(100_000.0)
            .with_drop_probability(0.2),
    );
    let mut s = sim(cfg);
    let (mut n, mut dropped, mut sq) = (0usize, 0usize, 0.0);
    for _ in 0..2000 {
        let t = s.next_sample();
        dropped += t.missing_labels.len();
        for r in &t.imus {
            n += 1;
            sq += ((r.stamp_ns - t.stamp_ns) as f64).powi(2);
        }
        assert_eq!(t.imus.len() + t.missing_labels.len(), 5);
    }
    let rate = dropped as f64 / (n + dropped) as f64;
    assert!((0.18..0.22).contains(&rate), "drop rate {rate}");
    let std = (sq / n as f64).sqrt();
    assert!((95_000.0..105_000.0).contains(&std), "jitter {std}");
}

// ---------------------------------------------------------------- configuration errors

#[test]
fn config_errors_are_typed() {
    let err = |c: SimConfig| Simulator::new(c).unwrap_err();
    assert_eq!(
        err(SimConfig::new().with_labels(&[0, 5])),
        SimError::BadLabel(0)
    );
    assert_eq!(
        err(SimConfig::new().with_labels(&[1, 21])),
        SimError::BadLabel(21)
    );
    assert_eq!(
        err(SimConfig::new().with_labels(&[3, 3])),
        SimError::DuplicateLabel(3)
    );
    assert_eq!(
        err(SimConfig::new().with_labels(&[])),
        SimError::EmptyPlacement
    );
    assert_eq!(
        err(SimConfig::new().with_paper_placement(11)),
        SimError::BadPaperPlacement(11)
    );
    assert_eq!(
        err(SimConfig::new().with_output_rate_hz(0.0)),
        SimError::BadOutputRate(0.0)
    );
    assert_eq!(
        err(SimConfig::new().with_output_rate_hz(-5.0)),
        SimError::BadOutputRate(-5.0)
    );
    assert!(matches!(
        err(SimConfig::new().with_output_rate_hz(f64::NAN)),
        SimError::BadOutputRate(_)
    ));
    assert!(matches!(
        err(SimConfig::new().with_output_rate_hz(501.0)),
        SimError::OutputAboveInternal {
            internal_hz: 500,
            ..
        }
    ));
    assert_eq!(
        err(SimConfig::new().with_internal_rate_hz(499)),
        SimError::BadInternalRate(499)
    );
    assert_eq!(
        err(SimConfig::new().with_faults(FaultConfig::none().with_clock_offset_ns(30, 1))),
        SimError::BadLabel(30)
    );
    assert!(matches!(
        err(SimConfig::new().with_motion(MotionConfig::Hold {
            pressures: [0.7; 40]
        })),
        SimError::BadParameter {
            field: "motion.pressures",
            ..
        }
    ));
    let mut bad_push = PushConfig::random();
    bad_push.force_min_n = 40.0;
    assert!(matches!(
        err(SimConfig::new().with_pushes(bad_push)),
        SimError::BadParameter { .. }
    ));
    let mut s = sim(SimConfig::new());
    assert!(s.set_pressure_command([f64::NAN; 40]).is_err());
    assert!(s.mount_pose(0).is_err());
    // Other internal rates work, and so does any output rate up to them.
    let mut s = sim(SimConfig::new()
        .with_internal_rate_hz(1000)
        .with_output_rate_hz(7.0));
    let t = s.next_sample();
    assert_eq!(t.stamp_ns, 142_857_143);
    assert_eq!(t.internal_steps, 142);
}

// ---------------------------------------------------------------- properties

mod properties {
    use proptest::prelude::*;
    use tensegrity_denkf::sim::kinematics::segment_frame;
    use tensegrity_denkf::sim::{RobotSpec, P_MAX_MPA};

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn maps_are_finite_and_bounded(seed in 0u64..1_000_000, scale in 0.0f64..=1.0, phase in 0usize..40) {
            let robot = RobotSpec::from_seed(seed);
            let mut p = [0.0; 40];
            for (i, v) in p.iter_mut().enumerate() {
                *v = P_MAX_MPA * scale * (((i + phase) * 7919 % 40) as f64 / 39.0);
            }
            for g in robot.equilibrium(&p) {
                prop_assert!(g.kx.is_finite() && g.ky.is_finite() && g.strain.is_finite());
                prop_assert!((g.kx * g.kx + g.ky * g.ky).sqrt() < 4.5);
                prop_assert!(g.strain.abs() < 0.05);
            }
        }

        #[test]
        fn segments_are_rigid_motions_no_longer_than_their_arc(kx in -5.0f64..5.0, ky in -5.0f64..5.0, len in 0.15f64..0.25) {
            let f = segment_frame(kx, ky, len);
            let rtr = f.rot.transpose() * f.rot;
            prop_assert!((rtr - nalgebra::Matrix3::identity()).norm() < 1e-12);
            prop_assert!((f.rot.determinant() - 1.0).abs() < 1e-12);
            prop_assert!(f.pos.norm() <= len + 1e-12);
            // Tiny curvatures join the closed form continuously.
            let g = segment_frame(kx * 1e-6, ky * 1e-6, len);
            prop_assert!((g.pos - nalgebra::Vector3::new(0.0, 0.0, len)).norm() < 1e-5);
        }
    }
}
