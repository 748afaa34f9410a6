//! Unit tests of the tick rule and the input checks, over a toy [`Models`].

use super::*;
use crate::filter::ModelError;
use crate::msg::geometry_msgs::{Point, Vector3};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// x' = x, the sensor reports the identity pose shifted by the first IMU value on x; it records
/// what it was given.
#[derive(Default)]
struct Toy {
    last_obs0: f64,
    last_action0: f64,
}

impl Models for Toy {
    fn feature_dim(&self) -> usize {
        0
    }
    fn transition(
        &mut self,
        x: &DMatrix<f64>,
        action: &[f64],
        _rate_hz: f64,
        out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        self.last_action0 = action[0];
        for j in 0..x.ncols() {
            for i in 0..x.nrows() {
                out[(i, j)] = x[(i, j)] + 1e-3 * ((i * 7 + j) % 5) as f64;
            }
        }
        Ok(())
    }
    fn sensor(
        &mut self,
        obs: &Observation<'_>,
        y: &mut DMatrix<f64>,
        _f: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        self.last_obs0 = obs.values[0];
        for j in 0..y.ncols() {
            for i in 0..y.nrows() {
                let base = if i == 6 { 1.0 } else { 0.0 };
                let shift = if i == 0 { obs.values[0] } else { 0.0 };
                y[(i, j)] = base + shift + 1e-2 * ((i + 3 * j) % 7) as f64;
            }
        }
        Ok(())
    }
    fn observation(&mut self, x: &DMatrix<f64>, hx: &mut DMatrix<f64>) -> Result<(), ModelError> {
        hx.copy_from(x);
        Ok(())
    }
    fn noise(
        &mut self,
        _f: &DMatrix<f64>,
        _y: &DMatrix<f64>,
        r: &mut DVector<f64>,
    ) -> Result<(), ModelError> {
        r.fill(1e-4);
        Ok(())
    }
}

impl PipelineModels for Toy {
    fn base_config(&self, _mode: FilterMode) -> FilterConfig {
        FilterConfig::default().with_ensemble_size(8)
    }
    fn obs_raw_dim(&self) -> usize {
        30
    }
    fn action_units(&self) -> Vec<String> {
        vec!["kPa".to_string(); 40]
    }
}

const MS: Nanos = 1_000_000;

fn params(policy: &str) -> DenkfParams {
    params_with(policy, "timer")
}

fn params_with(policy: &str, step_on: &str) -> DenkfParams {
    let text = format!(
        "denkf:\n  ros__parameters:\n    inputs:\n      imu_topics: [/i1, /i2, /i3, /i4, /i5]\n      \
         imu_labels: [1, 5, 9, 14, 18]\n      pressure_topic: /p\n    schedule:\n      \
         rate_hz: 10.0\n      step_on: {step_on}\n    filter:\n      ensemble_size: 8\n    \
         sync:\n      policy: {policy}\n"
    );
    DenkfParams::from_params_file(&text, "denkf").unwrap()
}

fn pipeline() -> Pipeline<Toy> {
    Pipeline::new(params("exact"), Toy::default()).unwrap()
}

fn imu(stamp: Nanos, ax: f64) -> Imu {
    let mut m = Imu::default();
    m.header.stamp = Time::from_nanos(stamp);
    m.linear_acceleration = Vector3 {
        x: ax,
        y: 0.0,
        z: 9.81,
    };
    m
}

fn pressure(stamp: Nanos, n: usize) -> PressureCommand {
    PressureCommand {
        header: Header {
            stamp: Time::from_nanos(stamp),
            frame_id: String::new(),
        },
        pressures: vec![150_000.0; n],
    }
}

/// One complete set stamped `stamp`, arriving at `stamp`.
fn push_set(p: &mut Pipeline<Toy>, stamp: Nanos, ax: f64) {
    for i in 0..5 {
        p.push_imu(i, stamp, &imu(stamp, ax)).unwrap();
    }
    p.push_pressure(stamp, &pressure(stamp, 40)).unwrap();
}

#[test]
fn ticks_follow_the_rate_and_catch_up() {
    let mut p = pipeline();
    let first = p.tick(5 * MS).unwrap();
    assert_eq!(first.outcome, TickOutcome::Waiting);
    assert_eq!(first.stamp_ns, 5 * MS);
    assert!(p.tick(50 * MS).is_none());
    let mut stamps = Vec::new();
    while let Some(out) = p.tick(1005 * MS) {
        stamps.push(out.stamp_ns);
    }
    assert_eq!(stamps.len(), 10);
    assert_eq!(stamps[0], 105 * MS);
    assert_eq!(*stamps.last().unwrap(), 1005 * MS);
    assert_eq!(p.next_tick_ns(), Some(1105 * MS));
}

#[test]
fn predict_only_on_timeout() {
    let mut p = pipeline();
    assert_eq!(p.tick(0).unwrap().outcome, TickOutcome::Waiting);
    push_set(&mut p, 50 * MS, 0.0);
    let init = p.tick(100 * MS).unwrap();
    assert_eq!(init.outcome, TickOutcome::Initialised);
    assert!(init.messages.is_some());
    // 150 ms since the set: a gap, not yet a timeout (2 / 10 Hz = 200 ms).
    let gap = p.tick(200 * MS).unwrap();
    assert_eq!(gap.outcome, TickOutcome::PredictedOnly);
    assert!(!gap.sensor_timeout);
    let late = p.tick(300 * MS).unwrap();
    assert_eq!(late.outcome, TickOutcome::PredictedOnly);
    assert!(late.sensor_timeout);
    let m = late.messages.unwrap();
    assert!(!m.ensemble.used_observation);
    assert_eq!(m.pose.header.frame_id, "base");
    assert_eq!(m.tf.unwrap().child_frame_id, "tip");
    push_set(&mut p, 350 * MS, 0.0);
    let back = p.tick(400 * MS).unwrap();
    assert_eq!(back.outcome, TickOutcome::Updated);
    let c = back.counters;
    assert_eq!((c.ticks, c.waiting, c.initialised, c.updated), (5, 1, 1, 1));
    assert_eq!((c.predicted_only, c.timeouts), (2, 1));
    assert!((c.predict_only_share() - 0.5).abs() < 1e-12);
}

#[test]
fn older_unused_sets_are_superseded() {
    let mut p = pipeline();
    p.tick(0);
    push_set(&mut p, 10 * MS, 0.0);
    assert_eq!(p.tick(100 * MS).unwrap().outcome, TickOutcome::Initialised);
    push_set(&mut p, 110 * MS, 0.01);
    push_set(&mut p, 120 * MS, 0.02);
    push_set(&mut p, 130 * MS, 0.03);
    let out = p.tick(200 * MS).unwrap();
    assert_eq!(out.outcome, TickOutcome::Updated);
    assert_eq!(out.counters.sets, 4);
    assert_eq!(out.counters.superseded_sets, 2);
    // The newest set went in.
    assert_eq!(p.filter().models().last_obs0, 0.03);
    // Pa -> kPa for the models.
    assert!((p.filter().models().last_action0 - 150.0).abs() < 1e-9);
    // A set is used once: the next tick predicts.
    assert_eq!(
        p.tick(300 * MS).unwrap().outcome,
        TickOutcome::PredictedOnly
    );
}

#[test]
fn backwards_zero_and_duplicate_stamps_are_rejected() {
    let mut p = pipeline();
    p.push_imu(0, 0, &imu(100 * MS, 0.0)).unwrap();
    assert_eq!(
        p.push_imu(0, 1, &imu(90 * MS, 0.0)),
        Err(Rejection::StampBackwards {
            previous: 100 * MS,
            stamp: 90 * MS
        })
    );
    assert_eq!(
        p.push_imu(0, 2, &imu(100 * MS, 0.0)),
        Err(Rejection::Duplicate { stamp: 100 * MS })
    );
    assert_eq!(p.push_imu(1, 3, &imu(0, 0.0)), Err(Rejection::ZeroStamp));
    assert_eq!(
        p.push_pressure(4, &pressure(100 * MS, 40))
            .and(p.push_pressure(5, &pressure(50 * MS, 40))),
        Err(Rejection::StampBackwards {
            previous: 100 * MS,
            stamp: 50 * MS
        })
    );
    // Another input is independent; a later stamp is fine again.
    p.push_imu(1, 6, &imu(95 * MS, 0.0)).unwrap();
    p.push_imu(0, 7, &imu(110 * MS, 0.0)).unwrap();
    let c = p.counters();
    assert_eq!(c.input[0].rejected_for(RejectReason::StampBackwards), 1);
    assert_eq!(c.input[0].rejected_for(RejectReason::Duplicate), 1);
    assert_eq!(c.input[1].rejected_for(RejectReason::ZeroStamp), 1);
    assert_eq!(c.input[5].rejected_for(RejectReason::StampBackwards), 1);
    assert_eq!(c.rejected_total(), 4);
    assert_eq!((c.input[0].received, c.input[0].accepted), (4, 2));
}

#[test]
fn wrong_pressure_count_and_non_finite_values_are_rejected() {
    let mut p = pipeline();
    assert_eq!(
        p.push_pressure(0, &pressure(10 * MS, 39)),
        Err(Rejection::WrongPressureCount {
            expected: 40,
            got: 39
        })
    );
    let mut nan = pressure(20 * MS, 40);
    nan.pressures[7] = f64::NAN;
    assert_eq!(p.push_pressure(1, &nan), Err(Rejection::NonFinite));
    assert_eq!(
        p.push_imu(2, 2, &imu(10 * MS, f64::INFINITY)),
        Err(Rejection::NonFinite)
    );
    assert_eq!(
        p.push_imu(7, 3, &imu(10 * MS, 0.0)),
        Err(Rejection::UnknownInput { index: 7 })
    );
    let c = p.counters();
    assert_eq!(c.rejected_for(RejectReason::WrongPressureCount), 1);
    assert_eq!(c.rejected_for(RejectReason::NonFinite), 2);
    // Without an accepted command the pipeline waits.
    assert_eq!(p.tick(0).unwrap().outcome, TickOutcome::Waiting);
}

#[test]
fn approximate_policy_and_mismatches() {
    let mut p = Pipeline::new(params("approximate"), Toy::default()).unwrap();
    p.tick(0);
    for k in 1..=3 {
        push_set(&mut p, k * 30 * MS, 0.0);
    }
    // ApproximateTime emits a set once a later message proves it optimal.
    assert!(p.counters().sets >= 1);
    let mut wrong = params("exact");
    wrong.inputs.pressure_count = 39;
    let e = Pipeline::new(wrong, Toy::default()).unwrap_err();
    assert!(e.to_string().contains("pressure_count"), "{e}");
    let mut wrong = params("exact");
    wrong.filter.ensemble_size = 16;
    let e = Pipeline::new(wrong, Toy::default()).unwrap_err();
    assert!(e.to_string().contains("ensemble_size"), "{e}");
    assert_eq!(pascal_factor("kPa"), Some(1e-3));
    assert_eq!(pascal_factor("psi"), None);
}

/// The ticks due at `now`, as the node and replay run them.
fn ticks(p: &mut Pipeline<Toy>, now: Nanos) -> Vec<StepOutput> {
    std::iter::from_fn(|| p.tick(now)).collect()
}

/// A set pushed the way the node and replay do: the ticks due before each input, then it.
fn drive_set(p: &mut Pipeline<Toy>, stamp: Nanos, arrival: Nanos, ax: f64) -> Vec<StepOutput> {
    let mut out = Vec::new();
    for i in 0..5 {
        out.extend(ticks(p, arrival));
        p.push_imu(i, arrival, &imu(stamp, ax)).unwrap();
    }
    out.extend(ticks(p, arrival));
    p.push_pressure(arrival, &pressure(stamp, 40)).unwrap();
    out.extend(ticks(p, arrival));
    out
}

fn pose_request(frame: &str, xyz: [f64; 3], variance: f64) -> PoseWithCovarianceStamped {
    let mut m = PoseWithCovarianceStamped::default();
    m.header.frame_id = frame.to_string();
    m.pose.pose.position = Point {
        x: xyz[0],
        y: xyz[1],
        z: xyz[2],
    };
    m.pose.pose.orientation.w = 1.0;
    for i in 0..6 {
        m.pose.covariance[i * 7] = variance;
    }
    m
}

#[test]
fn reset_drops_the_ensemble_and_the_waiting_set() {
    let mut p = pipeline();
    p.tick(0);
    push_set(&mut p, 50 * MS, 0.0);
    assert_eq!(p.tick(100 * MS).unwrap().outcome, TickOutcome::Initialised);
    push_set(&mut p, 150 * MS, 0.0);
    assert_eq!(p.tick(200 * MS).unwrap().outcome, TickOutcome::Updated);
    // A set arrives, then the reset: the set is dropped, nothing is estimated until a new one.
    push_set(&mut p, 250 * MS, 0.0);
    p.reset();
    assert_eq!(
        p.filter().state(),
        crate::filter::FilterState::Uninitialised
    );
    let out = p.tick(300 * MS).unwrap();
    assert_eq!(out.outcome, TickOutcome::Waiting);
    assert!(out.messages.is_none());
    push_set(&mut p, 350 * MS, 0.02);
    let out = p.tick(400 * MS).unwrap();
    assert_eq!(out.outcome, TickOutcome::Initialised);
    assert!(out.messages.is_some());
    let c = out.counters;
    assert_eq!((c.resets, c.superseded_sets, c.initialised), (1, 1, 2));
    // The re-initialisation is the one a fresh pipeline makes from the same set.
    let mut fresh = pipeline();
    fresh.tick(0);
    push_set(&mut fresh, 350 * MS, 0.02);
    let first = fresh.tick(400 * MS).unwrap();
    assert_eq!(
        first.messages.unwrap().ensemble.members,
        out.messages.unwrap().ensemble.members
    );
}

#[test]
fn set_pose_is_the_next_tick_output() {
    let mut p = pipeline();
    p.tick(0);
    push_set(&mut p, 50 * MS, 0.0);
    p.tick(100 * MS).unwrap();
    // Refused requests change nothing.
    assert_eq!(
        p.set_pose(110 * MS, &pose_request("map", [1.0, 2.0, 3.0], 0.0)),
        Err(SetPoseError::WrongFrame {
            frame: "map".into(),
            expected: "base".into()
        })
    );
    let mut nan = pose_request("base", [1.0, 2.0, 3.0], 0.0);
    nan.pose.covariance[14] = f64::NAN;
    assert!(matches!(
        p.set_pose(111 * MS, &nan),
        Err(SetPoseError::NonFinite { .. })
    ));
    let mut zero_q = pose_request("", [1.0, 2.0, 3.0], 0.0);
    zero_q.pose.pose.orientation.w = 0.0;
    assert!(matches!(
        p.set_pose(112 * MS, &zero_q),
        Err(SetPoseError::DegenerateQuaternion { .. })
    ));
    // A set waiting, then the pose: the set is dropped and the next tick is the pose.
    push_set(&mut p, 150 * MS, 0.0);
    p.set_pose(160 * MS, &pose_request("base", [1.0, 2.0, 3.0], 1e-10))
        .unwrap();
    // A set arriving between the call and the tick waits for the following tick.
    push_set(&mut p, 170 * MS, 0.0);
    let out = p.tick(200 * MS).unwrap();
    assert_eq!(out.outcome, TickOutcome::PoseSet);
    assert_eq!(out.stamp_ns, 200 * MS);
    let m = out.messages.unwrap();
    let pos = m.pose.pose.pose.position;
    assert!((pos.x - 1.0).abs() < 1e-4 && (pos.y - 2.0).abs() < 1e-4 && (pos.z - 3.0).abs() < 1e-4);
    // The spread asked for (1e-5 m std) is what comes out, not the configured 0.1.
    assert!(
        m.pose.pose.covariance[0] < 1e-8,
        "{}",
        m.pose.pose.covariance[0]
    );
    assert!(m.ensemble.used_observation);
    let next = p.tick(300 * MS).unwrap();
    assert_eq!(next.outcome, TickOutcome::Updated);
    let c = next.counters;
    assert_eq!(
        (c.set_pose_calls, c.set_pose_refused, c.pose_set),
        (1, 3, 1)
    );
    assert_eq!(c.superseded_sets, 1);
    assert_eq!(c.steps(), 3);
    // Zero variances: the configured spread (0.1 model units, identity normalisation).
    p.set_pose(310 * MS, &pose_request("base", [0.0; 3], 0.0))
        .unwrap();
    let out = p.tick(400 * MS).unwrap();
    let var_x = out.messages.unwrap().pose.pose.covariance[0];
    assert!(var_x > 1e-4, "{var_x}");
    // A reset forgets a pending pose.
    p.set_pose(410 * MS, &pose_request("base", [0.0; 3], 0.0))
        .unwrap();
    p.reset();
    assert_eq!(p.tick(500 * MS).unwrap().outcome, TickOutcome::Waiting);
}

#[test]
fn step_on_set_steps_at_each_set() {
    let mut p = Pipeline::new(params_with("exact", "set"), Toy::default()).unwrap();
    // Nothing ticks before the first set; a partial set makes no tick.
    assert!(p.tick(10 * MS).is_none());
    assert_eq!(p.next_tick_ns(), None);
    let out = drive_set(&mut p, 20 * MS, 23 * MS, 0.0);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].outcome, TickOutcome::Initialised);
    assert_eq!(out[0].stamp_ns, 23 * MS);
    // Each set: one step at its arrival, with that very set.
    let out = drive_set(&mut p, 120 * MS, 121 * MS, 0.04);
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].outcome, out[0].stamp_ns),
        (TickOutcome::Updated, 121 * MS)
    );
    assert_eq!(p.filter().models().last_obs0, 0.04);
    // A gap shorter than the timeout (200 ms) adds no tick.
    assert_eq!(p.next_tick_ns(), Some(321 * MS));
    assert!(ticks(&mut p, 320 * MS).is_empty());
    let out = drive_set(&mut p, 300 * MS, 310 * MS, 0.0);
    assert_eq!((out.len(), out[0].stamp_ns), (1, 310 * MS));
    // No set: predict only at last + timeout, then every period, each a sensor timeout.
    let out = ticks(&mut p, 720 * MS);
    let stamps: Vec<Nanos> = out.iter().map(|o| o.stamp_ns).collect();
    assert_eq!(stamps, vec![510 * MS, 610 * MS, 710 * MS]);
    assert!(out
        .iter()
        .all(|o| o.outcome == TickOutcome::PredictedOnly && o.sensor_timeout));
    // A set arriving exactly at the next timeout: the timeout tick first, the set 1 ns later.
    let out = drive_set(&mut p, 800 * MS, 810 * MS, 0.0);
    assert_eq!(out.len(), 2);
    assert_eq!(
        (out[0].stamp_ns, out[0].outcome),
        (810 * MS, TickOutcome::PredictedOnly)
    );
    assert_eq!(
        (out[1].stamp_ns, out[1].outcome),
        (810 * MS + 1, TickOutcome::Updated)
    );
    // set_pose ticks at the call.
    p.set_pose(850 * MS, &pose_request("base", [0.5, 0.0, 0.0], 1e-6))
        .unwrap();
    let out = ticks(&mut p, 850 * MS);
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].stamp_ns, out[0].outcome),
        (850 * MS, TickOutcome::PoseSet)
    );
    let c = p.counters();
    assert_eq!(c.superseded_sets, 0);
    assert_eq!((c.timeouts, c.updated, c.pose_set), (4, 3, 1));
    // Late caller: a set waiting past a due timeout; the timeout goes first without the set.
    let mut q = Pipeline::new(params_with("exact", "set"), Toy::default()).unwrap();
    drive_set(&mut q, 20 * MS, 20 * MS, 0.0);
    push_set(&mut q, 400 * MS, 0.0);
    let out = ticks(&mut q, 400 * MS);
    let what: Vec<(Nanos, TickOutcome)> = out.iter().map(|o| (o.stamp_ns, o.outcome)).collect();
    assert_eq!(
        what,
        vec![
            (220 * MS, TickOutcome::PredictedOnly),
            (320 * MS, TickOutcome::PredictedOnly),
            (400 * MS, TickOutcome::Updated),
        ]
    );
}

#[test]
fn step_on_timer_is_unchanged_by_ticking_after_each_input() {
    // The node and replay tick before and after each input; with the timer that adds nothing.
    let mut a = pipeline();
    let mut b = pipeline();
    let mut outs_a = Vec::new();
    let mut outs_b = Vec::new();
    for k in 0..20 {
        let t = k * 37 * MS + 5 * MS;
        outs_a.extend(ticks(&mut a, t));
        push_set(&mut a, t, 0.001 * k as f64);
        outs_b.extend(drive_set(&mut b, t, t, 0.001 * k as f64));
    }
    assert_eq!(outs_a, outs_b);
    assert!(outs_a.len() >= 7);
}

fn pipeline_with(edit: impl FnOnce(&mut DenkfParams)) -> Pipeline<Toy> {
    let mut params = params("exact");
    edit(&mut params);
    params.validate().unwrap();
    Pipeline::new(params, Toy::default()).unwrap()
}

#[test]
fn future_stamps_and_wrong_frames_are_rejected() {
    let mut p = pipeline_with(|q| {
        q.inputs.imu_frames = (1..=5).map(|l| format!("imu_{l}")).collect();
    });
    let mut m = imu(2500 * MS, 0.0);
    m.header.frame_id = "imu_1".into();
    // 2.5 s ahead of its arrival at 1 s: more than max_stamp_lead (1 s).
    assert!(matches!(
        p.push_imu(0, 1000 * MS, &m),
        Err(Rejection::FutureStamp { lead_ns, .. }) if lead_ns == 1500 * MS
    ));
    m.header.stamp = Time::from_nanos(1500 * MS);
    p.push_imu(0, 1000 * MS, &m).unwrap();
    let mut other = imu(1500 * MS, 0.0);
    other.header.frame_id = "imu_9".into();
    assert_eq!(p.push_imu(1, 1000 * MS, &other), Err(Rejection::WrongFrame));
    let c = p.counters();
    assert_eq!(c.rejected_for(RejectReason::FutureStamp), 1);
    assert_eq!(c.rejected_for(RejectReason::WrongFrame), 1);
    // Off when 0.
    let mut q = pipeline_with(|q| q.checks.max_stamp_lead = 0.0);
    q.push_imu(0, 0, &imu(3600 * 1000 * MS, 0.0)).unwrap();
}

#[test]
fn a_time_jump_restarts_the_inputs_and_the_filter() {
    let mut p = pipeline();
    p.tick(0);
    for k in 1..=15 {
        push_set(&mut p, k * 100 * MS, 0.0);
        p.tick(k * 100 * MS + 50 * MS);
    }
    assert!(p.filter().estimate().is_some());
    // The bag loops: stamps start again from 100 ms (1.4 s back), arrivals go on.
    for i in 0..5 {
        p.push_imu(i, 1600 * MS, &imu(100 * MS, 0.0)).unwrap();
    }
    p.push_pressure(1600 * MS, &pressure(100 * MS, 40)).unwrap();
    let c = *p.counters();
    assert_eq!(c.time_jumps, 1);
    assert_eq!(c.rejected_total(), 0);
    // The filter restarted: the next tick re-initialises from the set that came after the jump.
    let out = p.tick(1650 * MS).unwrap();
    assert_eq!(out.outcome, TickOutcome::Initialised);
    // A small step back is still refused, not a jump.
    assert!(matches!(
        p.push_imu(0, 1700 * MS, &imu(90 * MS, 0.0)),
        Err(Rejection::StampBackwards { .. })
    ));
    assert_eq!(p.counters().time_jumps, 1);
}

#[test]
fn a_silent_imu_is_left_out_of_the_sets_until_it_returns() {
    let mut p = pipeline();
    p.tick(0);
    let mut t = 100 * MS;
    let mut partial_ticks = 0;
    for k in 0..20 {
        // IMU 2 stops after the third set and comes back at the fifteenth.
        for i in 0..5 {
            if i != 2 || !(3..15).contains(&k) {
                p.push_imu(i, t, &imu(t, 0.0)).unwrap();
            }
        }
        p.push_pressure(t, &pressure(t, 40)).unwrap();
        let out = p.tick(t + 50 * MS).unwrap();
        if (6..15).contains(&k) {
            // Past the 200 ms timeout: sets without IMU 2 keep the filter updating.
            assert_eq!(out.outcome, TickOutcome::Updated, "set {k}");
            assert!(
                !p.inputs().present()[2] && p.inputs().present()[1],
                "set {k}"
            );
            partial_ticks += 1;
        }
        t += 100 * MS;
    }
    let c = p.counters();
    assert_eq!((c.imu_silenced, c.imu_returned, c.silent_imus), (1, 1, 0));
    assert!(c.partial_sets >= partial_ticks, "{c:?}");
    assert!(p.inputs().present().iter().all(|b| *b));
}

/// IMUs `which` stamped `stamp` and the pressure command, arriving at `stamp`.
fn push_some(p: &mut Pipeline<Toy>, stamp: Nanos, which: &[usize], ax: f64) {
    for i in which {
        p.push_imu(*i, stamp, &imu(stamp, ax)).unwrap();
    }
    p.push_pressure(stamp, &pressure(stamp, 40)).unwrap();
}

#[test]
fn a_tick_without_a_complete_set_is_corrected_with_the_imus_that_arrived() {
    let mut p = pipeline();
    p.tick(0);
    push_set(&mut p, 10 * MS, 0.0);
    assert_eq!(p.tick(100 * MS).unwrap().outcome, TickOutcome::Initialised);
    // IMU 4's message is lost on every other tick: no complete set, four IMUs heard.
    for k in 1..=6_i64 {
        let t = (100 * k + 10) * MS;
        let which: &[usize] = if k % 2 == 1 {
            &[0, 1, 2, 3]
        } else {
            &[0, 1, 2, 3, 4]
        };
        push_some(&mut p, t, which, 0.01 * k as f64);
        let out = p.tick((100 * k + 100) * MS).unwrap();
        assert_eq!(out.outcome, TickOutcome::Updated, "tick {k}");
        assert_eq!(
            p.inputs().present(),
            &[true, true, true, true, k % 2 == 0],
            "tick {k}"
        );
        assert_eq!(p.filter().models().last_obs0, 0.01 * k as f64, "tick {k}");
    }
    let c = p.counters();
    assert_eq!(
        (c.partial_observations, c.sets, c.predicted_only),
        (3, 4, 0)
    );
    // Nothing new heard: predict only (an observation is used once).
    assert_eq!(
        p.tick(800 * MS).unwrap().outcome,
        TickOutcome::PredictedOnly
    );
}

#[test]
fn too_few_imus_or_partial_observations_off_predict_only() {
    for (min, which, expected) in [
        (3, &[0, 1][..], TickOutcome::PredictedOnly),
        (3, &[0, 1, 4][..], TickOutcome::Updated),
        (0, &[0, 1, 2, 3][..], TickOutcome::PredictedOnly),
    ] {
        let mut p = pipeline_with(|params| params.sync.partial_min_imus = min);
        p.tick(0);
        push_set(&mut p, 10 * MS, 0.0);
        assert_eq!(p.tick(100 * MS).unwrap().outcome, TickOutcome::Initialised);
        push_some(&mut p, 110 * MS, which, 0.5);
        let out = p.tick(200 * MS).unwrap();
        assert_eq!(out.outcome, expected, "min {min}, IMUs {which:?}");
        let used = expected == TickOutcome::Updated;
        assert_eq!(out.counters.partial_observations, used as u64);
        assert!(!out.sensor_timeout);
    }
}

#[test]
fn a_partial_observation_keeps_the_imus_within_max_interval_of_the_newest() {
    let mut p = pipeline();
    p.tick(0);
    push_set(&mut p, 10 * MS, 0.0);
    assert_eq!(p.tick(100 * MS).unwrap().outcome, TickOutcome::Initialised);
    // IMU 0 heard at 110 ms, IMUs 1-3 at 150 ms: 40 ms apart, more than max_interval (10 ms).
    push_some(&mut p, 110 * MS, &[0], 0.1);
    push_some(&mut p, 150 * MS, &[1, 2, 3], 0.2);
    assert_eq!(p.tick(200 * MS).unwrap().outcome, TickOutcome::Updated);
    assert_eq!(p.inputs().present(), &[false, true, true, true, false]);
    // Its old message is used up with that observation: it does not come back later.
    push_some(&mut p, 250 * MS, &[1, 2, 3], 0.3);
    assert_eq!(p.tick(300 * MS).unwrap().outcome, TickOutcome::Updated);
    assert_eq!(p.inputs().present(), &[false, true, true, true, false]);
}

#[test]
fn a_complete_set_older_than_a_partial_observation_is_dropped() {
    let mut p = pipeline();
    p.tick(0);
    push_set(&mut p, 10 * MS, 0.0);
    assert_eq!(p.tick(100 * MS).unwrap().outcome, TickOutcome::Initialised);
    push_some(&mut p, 110 * MS, &[0, 1, 2, 3], 0.1);
    assert_eq!(p.tick(200 * MS).unwrap().outcome, TickOutcome::Updated);
    assert_eq!(p.counters().partial_observations, 1);
    // IMU 4's message of 110 ms arrives late and completes the set: older than what the
    // filter has seen, so it is dropped rather than used out of order.
    p.push_imu(4, 210 * MS, &imu(110 * MS, 0.1)).unwrap();
    assert_eq!(p.counters().sets, 2);
    let out = p.tick(300 * MS).unwrap();
    assert_eq!(out.outcome, TickOutcome::PredictedOnly);
    assert_eq!(out.counters.superseded_sets, 1);
}

#[test]
fn step_on_set_corrects_its_timeout_ticks_with_a_partial_observation() {
    let mut p = Pipeline::new(params_with("exact", "set"), Toy::default()).unwrap();
    let mut outs = drive_set(&mut p, 10 * MS, 10 * MS, 0.0);
    assert_eq!(outs.pop().unwrap().outcome, TickOutcome::Initialised);
    // No complete set after it: the timeout tick (2 periods on) takes the four IMUs heard.
    push_some(&mut p, 110 * MS, &[0, 1, 2, 3], 0.4);
    let outs = ticks(&mut p, 210 * MS);
    let last = outs.last().unwrap();
    assert_eq!(last.stamp_ns, 210 * MS);
    assert_eq!(last.outcome, TickOutcome::Updated);
    assert!(!last.sensor_timeout);
    assert_eq!(p.counters().partial_observations, 1);
}

/// IMUs `which` stamped 1 ms apart from `t` (as real drivers are), then the pressure command,
/// each arriving at its stamp, the ticks due before each run first (as the node does).
fn drive_staggered(p: &mut Pipeline<Toy>, t: Nanos, which: &[usize], ax: f64) -> Vec<StepOutput> {
    let mut out = Vec::new();
    for i in which {
        let stamp = t + *i as Nanos * MS;
        out.extend(ticks(p, stamp));
        p.push_imu(*i, stamp, &imu(stamp, ax)).unwrap();
    }
    out.extend(ticks(p, t + 5 * MS));
    p.push_pressure(t + 5 * MS, &pressure(t + 5 * MS, 40))
        .unwrap();
    out
}

#[test]
fn with_approximate_time_a_partial_observation_has_the_latency_of_a_set() {
    let mut p = Pipeline::new(params("approximate"), Toy::default()).unwrap();
    p.tick(0);
    // Groups every 100 ms, ticks at 0, 100, 200, ... ms. ApproximateTime emits each set once
    // the next group comes, so a tick uses the group before the newest.
    let all = [0, 1, 2, 3, 4];
    drive_staggered(&mut p, 10 * MS, &all, 0.1);
    // IMU 4 lost at 110 ms.
    let tick_100 = drive_staggered(&mut p, 110 * MS, &[0, 1, 2, 3], 0.2);
    assert_eq!(tick_100[0].outcome, TickOutcome::Waiting);
    let tick_200 = drive_staggered(&mut p, 210 * MS, &all, 0.3);
    assert_eq!(tick_200[0].outcome, TickOutcome::Initialised);
    assert_eq!(p.filter().models().last_obs0, 0.1);
    // No set for the 110 ms group: the tick takes it without IMU 4, when its set would have
    // come.
    let tick_300 = drive_staggered(&mut p, 310 * MS, &all, 0.4);
    assert_eq!(tick_300[0].outcome, TickOutcome::Updated);
    assert_eq!(p.filter().models().last_obs0, 0.2);
    assert_eq!(p.inputs().present(), &[true, true, true, true, false]);
    assert_eq!(p.counters().partial_observations, 1);
    let tick_400 = drive_staggered(&mut p, 410 * MS, &all, 0.5);
    assert_eq!(tick_400[0].outcome, TickOutcome::Updated);
    assert_eq!(p.filter().models().last_obs0, 0.3);
    assert!(p.inputs().present().iter().all(|b| *b));
    assert_eq!(p.counters().partial_observations, 1);
}

/// What the node's loop meets, in the order it meets it.
#[derive(Debug, Clone, Copy)]
enum LiveEvent {
    /// An input whose arrival was read `lag` before the loop took it (a wake-up may have come
    /// in between: the node then raises it to its time floor).
    Input {
        taken: Nanos,
        lag: Nanos,
        what: Given,
    },
    /// The loop wakes at this clock value; it ticks when a tick is due by then.
    Wake(Nanos),
}

#[derive(Debug, Clone, Copy)]
enum Given {
    Imu(usize, Nanos),
    Pressure(Nanos),
    Reset,
    SetPose,
}

fn hand(p: &mut Pipeline<Toy>, at: Nanos, what: Given, outs: &mut Vec<StepOutput>) {
    let (m_imu, m_pressure, m_pose);
    let input = match what {
        Given::Imu(i, stamp) => {
            m_imu = imu(stamp, 0.01 * i as f64 + stamp as f64 * 1e-10);
            Input::Imu(i, &m_imu)
        }
        Given::Pressure(stamp) => {
            m_pressure = pressure(stamp, 40);
            Input::Pressure(&m_pressure)
        }
        Given::Reset => Input::Reset,
        Given::SetPose => {
            m_pose = pose_request("", [0.1, 0.0, 0.0], 0.0);
            Input::SetPose(&m_pose)
        }
    };
    let Ok(_) = p.handle(at, input, &mut |out, _| {
        outs.push(out);
        Ok::<(), std::convert::Infallible>(())
    });
}

fn advance(p: &mut Pipeline<Toy>, now: Nanos, outs: &mut Vec<StepOutput>) {
    let Ok(()) = p.advance(now, &mut |out, _| {
        outs.push(out);
        Ok::<(), std::convert::Infallible>(())
    });
}

/// The node's way: arrivals raised to the time floor (the last input's arrival or the last
/// tick's stamp), each input handed over as taken, the ticks due at each wake-up. Returns the
/// outputs and the recording (raised arrival, input).
fn drive_live(params: DenkfParams, events: &[LiveEvent]) -> (Vec<StepOutput>, Vec<(Nanos, Given)>) {
    let mut p = Pipeline::new(params, Toy::default()).unwrap();
    let (mut outs, mut recorded) = (Vec::new(), Vec::new());
    let mut floor = Nanos::MIN;
    for e in events {
        match *e {
            LiveEvent::Input { taken, lag, what } => {
                let at = (taken - lag).max(floor);
                floor = at;
                recorded.push((at, what));
                hand(&mut p, at, what, &mut outs);
            }
            // The loop sleeps until the next tick is due (none before the first input).
            LiveEvent::Wake(now) => {
                if p.next_tick_ns().is_some_and(|t| t <= now) {
                    advance(&mut p, now.max(floor), &mut outs);
                }
            }
        }
        floor = floor.max(outs.last().map_or(Nanos::MIN, |o| o.stamp_ns));
    }
    (outs, recorded)
}

/// Replay's way: the recording in log-time order, the ticks due before each message, then it.
fn drive_replay(params: DenkfParams, recorded: &[(Nanos, Given)], end: Nanos) -> Vec<StepOutput> {
    let mut p = Pipeline::new(params, Toy::default()).unwrap();
    let mut outs = Vec::new();
    for &(at, what) in recorded {
        advance(&mut p, at, &mut outs);
        hand(&mut p, at, what, &mut outs);
    }
    advance(&mut p, end, &mut outs);
    outs
}

/// 30 Hz sets of five IMUs and a command over 1.5 s, each message delayed by up to 25 ms and
/// some lost, wake-ups between, a reset and a set_pose somewhere: in the order a loop takes
/// them.
fn live_events() -> impl Strategy<Value = Vec<LiveEvent>> {
    let message = (0..6usize, 0u64..25, 0u64..100, 0u64..6);
    (
        proptest::collection::vec(proptest::collection::vec(message, 6), 45),
        proptest::collection::vec(0u64..1600, 0..40),
        0u64..1600,
        0u64..1600,
    )
        .prop_map(|(sets, wakes, reset_at, pose_at)| {
            let t0 = 1_000 * MS;
            let mut timed: Vec<(Nanos, LiveEvent)> = Vec::new();
            for (k, set) in sets.into_iter().enumerate() {
                let stamp = t0 + k as Nanos * 33_333_333;
                for (input, delay_ms, keep, lag_ms) in set {
                    if keep < 5 {
                        continue; // lost
                    }
                    let taken = stamp + delay_ms as Nanos * MS;
                    let what = match input {
                        5 => Given::Pressure(stamp),
                        i => Given::Imu(i, stamp),
                    };
                    let lag = lag_ms as Nanos * MS;
                    timed.push((taken, LiveEvent::Input { taken, lag, what }));
                }
            }
            for w in wakes {
                timed.push((t0 + w as Nanos * MS, LiveEvent::Wake(t0 + w as Nanos * MS)));
            }
            for (at, what) in [(reset_at, Given::Reset), (pose_at, Given::SetPose)] {
                let taken = t0 + at as Nanos * MS;
                timed.push((
                    taken,
                    LiveEvent::Input {
                        taken,
                        lag: 0,
                        what,
                    },
                ));
            }
            timed.sort_by_key(|(t, _)| *t);
            timed.into_iter().map(|(_, e)| e).collect()
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Live and replay are one pipeline: for any interleaving of the inputs with the loop's
    /// wake-ups, replaying what the node recorded gives the node's estimates, under both tick
    /// rules and both synchronisers.
    #[test]
    fn replay_of_a_recording_gives_the_live_estimates(
        events in live_events(),
        step_on in prop_oneof![Just("timer"), Just("set")],
        policy in prop_oneof![Just("approximate"), Just("exact")],
    ) {
        let params = params_with(policy, step_on);
        let (live, recorded) = drive_live(params.clone(), &events);
        let end = live.last().map_or(0, |o| o.stamp_ns);
        let replayed = drive_replay(params, &recorded, end);
        prop_assert!(live.iter().any(|o| o.messages.is_some()), "no estimate at all");
        prop_assert_eq!(live.len(), replayed.len());
        for (l, r) in live.iter().zip(&replayed) {
            prop_assert_eq!(l, r);
        }
    }
}
