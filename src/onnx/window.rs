//! The sensor's observation window: what one row of the sensor's `obs` and `imu_present`
//! inputs holds (models/README.md, "Observation window").
//!
//! Two kinds, as the manifest says (`dims.obs_window`, `dims.obs_window_time`):
//! - **the last W observations** (the default): each observation moves the window by one entry;
//! - **a window fixed in time**: entry j (newest last) is the observation interpolated at
//!   `t_n - (W - 1 - j) * spacing`, `t_n` the newest observation's stamp, IMU by IMU: linear
//!   between the two observations holding that IMU that bracket that time (a time within
//!   [`SNAP_NS`] of an observation's stamp is that observation), so an IMU missing from one
//!   observation (a message lost) is interpolated across it. Absent before the oldest
//!   observation kept, after the IMU's newest one, and across a gap of the IMU's longer than
//!   `max_gap_s`. The same input at every rate.
//!
//! The trainer builds the same windows (`models/training/data.py`: `history`, `timed_history`);
//! `tests/data/timed_window_case.json` holds one case both must reproduce.
//!
//! No allocation after construction: the timed window keeps a ring of the newest observations
//! (enough for the window's span at [`MAX_RATE_HZ`]; older ones drop out first).

use super::manifest::WindowTime;

/// Two times closer than this are the same instant (the trainer's `SNAP_S`, 1 us).
pub const SNAP_NS: i64 = 1_000;

/// The fastest observation rate whose whole span the timed window's ring holds.
pub const MAX_RATE_HZ: f64 = 400.0;

/// One row of the sensor's `obs` (`W * raw` values) and `imu_present` (`W * slots` flags).
#[derive(Debug, Clone)]
pub struct ObservationWindow {
    raw: usize,
    slots: usize,
    window: usize,
    /// The window's values, W entries of `raw`, the newest last.
    obs: Vec<f32>,
    /// Presence 0/1 of the window's entries, W entries of `slots`, the newest last.
    present: Vec<f32>,
    timed: Option<TimedHistory>,
}

/// The newest observations with their stamps, a ring, for the window fixed in time.
#[derive(Debug, Clone)]
struct TimedHistory {
    spacing_ns: f64,
    max_gap_ns: f64,
    capacity: usize,
    /// Entries held (<= capacity), and the slot of the newest.
    len: usize,
    newest: usize,
    stamps: Vec<i64>,
    values: Vec<f32>,
    present: Vec<f32>,
}

/// A push the window refuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowError {
    /// Stamps must not go back in time (a reset clears the window first).
    StampBackwards,
}

impl ObservationWindow {
    /// An empty window of `window` entries of `raw` values over `slots` IMUs (`raw / slots`
    /// values each, IMU by IMU, as the manifest's dims hold); fixed in time when `time` is given.
    pub fn new(raw: usize, slots: usize, window: usize, time: Option<WindowTime>) -> Self {
        let timed = time.map(|t| {
            let span_s = t.spacing_s * (window.saturating_sub(1)) as f64;
            // Every observation within the span at MAX_RATE_HZ, and one older to bracket it.
            let capacity = (span_s * MAX_RATE_HZ).ceil() as usize + 2;
            TimedHistory {
                spacing_ns: t.spacing_s * 1e9,
                max_gap_ns: t.max_gap_s * 1e9,
                capacity,
                len: 0,
                newest: 0,
                stamps: vec![0; capacity],
                values: vec![0.0; capacity * raw],
                present: vec![0.0; capacity * slots],
            }
        });
        Self {
            raw,
            slots,
            window,
            obs: vec![0.0; raw * window],
            present: vec![0.0; slots * window],
            timed,
        }
    }

    /// The newest observation's stamp in a window fixed in time that holds one.
    pub fn newest_stamp(&self) -> Option<i64> {
        self.timed
            .as_ref()
            .and_then(|h| (h.len > 0).then(|| h.stamps[h.newest]))
    }

    /// The window's values (one row of `obs`).
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// The window's presence flags (one row of `imu_present`).
    pub fn present(&self) -> &[f32] {
        &self.present
    }

    /// Forget every observation: all entries absent.
    pub fn clear(&mut self) {
        self.obs.fill(0.0);
        self.present.fill(0.0);
        if let Some(h) = &mut self.timed {
            h.len = 0;
        }
    }

    /// Add the newest observation: `values` (`raw`, normalised), `present` (`slots`), its stamp
    /// (read by a window fixed in time). On an error the window is unchanged.
    pub fn push(
        &mut self,
        stamp_ns: i64,
        values: impl Fn(usize) -> f32,
        present: impl Fn(usize) -> bool,
    ) -> Result<(), WindowError> {
        let (raw, slots) = (self.raw, self.slots);
        let Some(h) = &mut self.timed else {
            // The last W observations: shift by one entry, the newest last.
            self.obs.copy_within(raw.., 0);
            self.present.copy_within(slots.., 0);
            let (o, p) = (self.obs.len() - raw, self.present.len() - slots);
            for i in 0..raw {
                self.obs[o + i] = values(i);
            }
            for k in 0..slots {
                self.present[p + k] = f32::from(u8::from(present(k)));
            }
            return Ok(());
        };
        let stamp = stamp_ns;
        if h.len > 0 && stamp < h.stamps[h.newest] {
            return Err(WindowError::StampBackwards);
        }
        h.newest = if h.len == 0 {
            0
        } else {
            (h.newest + 1) % h.capacity
        };
        h.len = (h.len + 1).min(h.capacity);
        h.stamps[h.newest] = stamp;
        for i in 0..raw {
            h.values[h.newest * raw + i] = values(i);
        }
        for k in 0..slots {
            h.present[h.newest * slots + k] = f32::from(u8::from(present(k)));
        }
        h.fill(self.window, raw, slots, &mut self.obs, &mut self.present);
        Ok(())
    }
}

impl TimedHistory {
    /// The ring slot of the entry `back` observations before the newest (0: the newest).
    fn slot(&self, back: usize) -> usize {
        (self.newest + self.capacity - back) % self.capacity
    }

    /// Interpolate the window's W entries from the ring, in ages before the newest stamp
    /// (exact integer nanoseconds; the lag of entry j is (W - 1 - j) * spacing), each IMU from
    /// the observations that hold it: an IMU missing from one observation is interpolated
    /// between its neighbours there, as if that observation had not been made for it.
    fn fill(&self, window: usize, raw: usize, slots: usize, obs: &mut [f32], present: &mut [f32]) {
        let per = raw / slots;
        let t_n = self.stamps[self.newest];
        let age = |back: usize| (t_n - self.stamps[self.slot(back)]) as f64;
        let holds = |back: usize, k: usize| self.present[self.slot(back) * slots + k] > 0.0;
        let snap = SNAP_NS as f64;
        for k in 0..slots {
            // `back` walks from the newest observation to older ones as the lags grow; `newer`
            // is the oldest observation newer than `back` that holds IMU k.
            let mut back = 0;
            let mut newer = None;
            for j in (0..window).rev() {
                let lag = (window - 1 - j) as f64 * self.spacing_ns;
                // The newest observation holding IMU k at or before the time (within SNAP_NS).
                while back < self.len && (age(back) < lag - snap || !holds(back, k)) {
                    if holds(back, k) {
                        newer = Some(back);
                    }
                    back += 1;
                }
                let at = j * raw + k * per;
                let o = &mut obs[at..at + per];
                let p = &mut present[j * slots + k];
                *p = 0.0;
                o.fill(0.0);
                if back >= self.len {
                    continue;
                }
                let older = self.slot(back) * raw + k * per;
                let a0 = age(back);
                if (a0 - lag).abs() <= snap {
                    o.copy_from_slice(&self.values[older..older + per]);
                    *p = 1.0;
                    continue;
                }
                // The time lies after `older`: absent unless an observation of IMU k brackets it.
                let Some(nb) = newer else { continue };
                let a1 = age(nb);
                if a0 - a1 > self.max_gap_ns {
                    continue;
                }
                let newer_at = self.slot(nb) * raw + k * per;
                // w = (q - t0) / (t1 - t0): entry = (1 - w) * older + w * newer
                let w = (a0 - lag) / (a0 - a1);
                for (i, v) in o.iter_mut().enumerate() {
                    let (x0, x1) = (self.values[older + i], self.values[newer_at + i]);
                    *v = ((1.0 - w) * f64::from(x0) + w * f64::from(x1)) as f32;
                }
                *p = 1.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case() -> serde_json::Value {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/timed_window_case.json"
        );
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    fn floats(v: &serde_json::Value) -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    }

    /// The trainer's windows (models/tools/make_window_case.py), observation by observation:
    /// interpolation between jittered stamps, an IMU missing, a gap, a stamp on the grid.
    #[test]
    fn the_timed_window_is_the_trainers() {
        let c = case();
        let w = c["window"].as_u64().unwrap() as usize;
        let time = WindowTime {
            spacing_s: c["spacing_s"].as_f64().unwrap(),
            max_gap_s: c["max_gap_s"].as_f64().unwrap(),
        };
        let mut win = ObservationWindow::new(30, 5, w, Some(time));
        let observations = c["observations"].as_array().unwrap();
        let windows = c["windows"].as_array().unwrap();
        assert_eq!(observations.len(), windows.len());
        for (k, (o, want)) in observations.iter().zip(windows).enumerate() {
            let values = floats(&o["values"]);
            let present = floats(&o["present"]);
            let stamp = o["stamp_ns"].as_i64().unwrap();
            win.push(stamp, |i| values[i] as f32, |s| present[s] > 0.5)
                .unwrap();
            let want_present = floats(&want["present"]);
            let want_obs = floats(&want["obs"]);
            let got_present: Vec<f64> = win.present().iter().map(|&p| f64::from(p)).collect();
            assert_eq!(got_present, want_present, "presence after observation {k}");
            for (i, (&got, &exp)) in win.obs().iter().zip(&want_obs).enumerate() {
                // Values count where present (the sensor multiplies them by the flag).
                if want_present[i / 30 * 5 + (i % 30) / 6] > 0.0 {
                    assert!(
                        (f64::from(got) - exp).abs() < 1e-5,
                        "value {i} after observation {k}: {got} against the trainer's {exp}"
                    );
                }
            }
        }
        // The gap's window was refilled from scratch, so the case exercises it.
        assert!(windows
            .iter()
            .any(|w| floats(&w["present"])[..5].iter().all(|&p| p == 0.0)));
    }

    #[test]
    fn a_timed_window_refuses_stamps_that_go_back() {
        let time = WindowTime {
            spacing_s: 0.05,
            max_gap_s: 0.2,
        };
        let mut win = ObservationWindow::new(6, 1, 3, Some(time));
        assert_eq!(win.newest_stamp(), None);
        win.push(1_000_000_000, |_| 1.0, |_| true).unwrap();
        assert_eq!(win.newest_stamp(), Some(1_000_000_000));
        let before = (win.obs().to_vec(), win.present().to_vec());
        assert_eq!(
            win.push(999_000_000, |_| 2.0, |_| true),
            Err(WindowError::StampBackwards)
        );
        assert_eq!((win.obs().to_vec(), win.present().to_vec()), before);
        win.clear();
        assert!(win.present().iter().all(|&p| p == 0.0));
        assert_eq!(win.newest_stamp(), None);
        // After a reset an earlier stamp is fine.
        win.push(5, |_| 3.0, |_| true).unwrap();
        assert_eq!(win.present(), &[0.0, 0.0, 1.0]);
    }

    /// A lost message: the IMU missing from one observation is interpolated between its own
    /// neighbours there, the others as before; missing from the newest, only its newest entry
    /// is absent.
    #[test]
    fn an_imu_missing_from_one_observation_is_interpolated_across_it() {
        let time = WindowTime {
            spacing_s: 0.1,
            max_gap_s: 0.5,
        };
        let mut win = ObservationWindow::new(12, 2, 3, Some(time));
        let ms = 1_000_000;
        // Values ramp with time (slot 1 ten above slot 0); slot 1 lost at 100 ms.
        let ramp =
            |t_ms: i64| move |i: usize| (t_ms as f32) * 1e-3 + if i < 6 { 0.0 } else { 10.0 };
        win.push(0, ramp(0), |_| true).unwrap();
        win.push(100 * ms, ramp(100), |s| s == 0).unwrap();
        // Entries at -100 (none yet), 0 and 100 ms: slot 1 absent after its newest message.
        assert_eq!(win.present(), &[0.0, 0.0, 1.0, 1.0, 1.0, 0.0]);
        win.push(200 * ms, ramp(200), |_| true).unwrap();
        // Entries at 0, 100 and 200 ms: all present, slot 1 at 100 ms from 0 and 200 ms.
        assert_eq!(win.present(), &[1.0; 6]);
        for (j, t) in [0.0f32, 0.1, 0.2].iter().enumerate() {
            assert!((win.obs()[j * 12] - t).abs() < 1e-6, "slot 0, entry {j}");
            assert!(
                (win.obs()[j * 12 + 6] - (t + 10.0)).abs() < 1e-5,
                "slot 1, entry {j}"
            );
        }
        win.push(300 * ms, ramp(300), |s| s == 0).unwrap();
        assert_eq!(win.present(), &[1.0, 1.0, 1.0, 1.0, 1.0, 0.0]);
    }

    #[test]
    fn the_sample_window_moves_by_one_entry_whatever_the_stamps() {
        let mut win = ObservationWindow::new(6, 1, 2, None);
        win.push(0, |i| i as f32, |_| true).unwrap();
        win.push(0, |i| 10.0 + i as f32, |_| false).unwrap();
        assert_eq!(&win.obs()[..6], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(&win.obs()[6..], &[10.0, 11.0, 12.0, 13.0, 14.0, 15.0]);
        assert_eq!(win.present(), &[1.0, 0.0]);
    }

    #[test]
    fn the_ring_holds_the_span_at_the_fastest_rate() {
        let time = WindowTime {
            spacing_s: 1.0 / 30.0,
            max_gap_s: 0.5,
        };
        let w = 12;
        let mut win = ObservationWindow::new(6, 1, w, Some(time));
        let period_ns = (1e9 / MAX_RATE_HZ) as i64;
        for k in 0..1000 {
            let t = k * period_ns;
            win.push(t, |_| t as f32 * 1e-9, |_| true).unwrap();
        }
        // Every entry present, each the time it stands for (the values ramp with time).
        assert!(win.present().iter().all(|&p| p == 1.0));
        let t_n = 999.0 * period_ns as f64 * 1e-9;
        for j in 0..w {
            let want = t_n - (w - 1 - j) as f64 / 30.0;
            assert!(
                (f64::from(win.obs()[j * 6]) - want).abs() < 1e-5,
                "entry {j}"
            );
        }
    }
}
