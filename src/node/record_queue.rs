//! The recording's writer thread: the event loop hands records to a bounded queue and never
//! waits on the disk. A disk that falls behind fills the queue; what does not fit is dropped
//! from the recording (counted, and logged at most once per [`DROP_WARN_EVERY`]), never from
//! the estimates. The first failed write stops the recording (the sink's chunks written before
//! it stay readable). At the stop the writer gets a grace period for what is queued; what it
//! has not written by then is counted and left, and the sink is closed (a bag with its index,
//! within the few seconds a launch system waits before it kills a process).

use std::fmt::Display;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::node::diagnostics::RecordingHealth;

/// How often a recording that drops records says so.
pub const DROP_WARN_EVERY: Duration = Duration::from_secs(5);

/// Where the writer thread puts the records.
pub(super) trait RecordSink: Send + 'static {
    /// What it records.
    type Record: Send + 'static;
    /// Why a write or the finish failed.
    type Error: Display;
    /// Writes one record.
    fn write(&mut self, record: &Self::Record) -> Result<(), Self::Error>;
    /// Closes the recording; what it wrote, for the log.
    fn finish(self) -> Result<String, Self::Error>;
}

/// How a recording ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct RecordingEnd {
    /// Records written.
    pub written: u64,
    /// Records dropped because the queue was full (the sink behind).
    pub dropped: u64,
    /// Records still queued when the grace period at the stop ran out: not written.
    pub abandoned: u64,
    /// How the sink ended.
    pub outcome: Outcome,
}

/// How the sink ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Outcome {
    /// Closed: what it wrote.
    Finished(String),
    /// A write failed (why): the recording stopped there, not closed.
    WriteFailed(String),
    /// Closing it failed (why).
    FinishFailed(String),
}

/// What the writer thread has done so far, read by the event loop.
#[derive(Debug, Default)]
struct Progress {
    written: AtomicU64,
    stopped: AtomicBool,
    /// Set when the grace period at the stop ran out: the writer skips what is left.
    abandon: AtomicBool,
}

/// The event loop's side: a bounded queue to the writer thread.
/// A failed write ends the writer thread, which closes the queue: later pushes find it closed.
pub(super) struct RecordQueue<R: Send + 'static> {
    tx: SyncSender<R>,
    writer: JoinHandle<Written>,
    progress: Arc<Progress>,
    capacity: usize,
    /// Records the queue took.
    queued: u64,
    dropped: u64,
    warned_at: Option<Instant>,
}

impl<R: Send + 'static> RecordQueue<R> {
    /// Starts the writer thread over `sink`, with room for `capacity` records in the queue.
    pub(super) fn spawn<S: RecordSink<Record = R>>(
        sink: S,
        capacity: usize,
    ) -> std::io::Result<Self> {
        let (tx, rx) = sync_channel(capacity);
        let progress = Arc::new(Progress::default());
        let shared = Arc::clone(&progress);
        let writer = std::thread::Builder::new()
            .name("denkf-record".into())
            .spawn(move || write_all(sink, rx, &shared))?;
        Ok(Self {
            tx,
            writer,
            progress,
            capacity,
            queued: 0,
            dropped: 0,
            warned_at: None,
        })
    }

    /// Where the recording stands: written, dropped, waiting in the queue, stopped.
    pub(super) fn health(&self) -> RecordingHealth {
        let written = self.progress.written.load(Ordering::Relaxed);
        let stopped = self.progress.stopped.load(Ordering::Relaxed);
        RecordingHealth {
            written,
            dropped: self.dropped,
            backlog: if stopped {
                0
            } else {
                self.queued.saturating_sub(written)
            },
            capacity: self.capacity as u64,
            stopped,
        }
    }

    /// Queues `record` without waiting: dropped (counted) when the queue is full, ignored once a
    /// write failed.
    pub(super) fn push(&mut self, record: R) {
        match self.tx.try_send(record) {
            Ok(()) => self.queued += 1,
            Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.dropped += 1;
                let due = self
                    .warned_at
                    .is_none_or(|t| t.elapsed() >= DROP_WARN_EVERY);
                if due {
                    self.warned_at = Some(Instant::now());
                    tracing::warn!(
                        dropped = self.dropped,
                        "recording: the disk is behind, records dropped from the recording (the \
                         estimates are not affected); record to a faster disk"
                    );
                }
            }
        }
    }

    /// Waits up to `grace` for the writer to write what is queued, then has it skip what is
    /// left, and waits for it to close the sink.
    pub(super) fn finish(self, grace: Duration) -> RecordingEnd {
        drop(self.tx);
        let until = Instant::now() + grace;
        while !self.writer.is_finished() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.progress.abandon.store(true, Ordering::Relaxed);
        let done = self.writer.join().unwrap_or_else(|_| Written {
            written: 0,
            abandoned: 0,
            outcome: Outcome::WriteFailed("the recording's writer thread panicked".into()),
        });
        RecordingEnd {
            written: done.written,
            dropped: self.dropped,
            abandoned: done.abandoned,
            outcome: done.outcome,
        }
    }
}

/// What the writer thread did.
struct Written {
    written: u64,
    abandoned: u64,
    outcome: Outcome,
}

/// The writer thread: every record in order until the queue closes, then the sink's finish. The
/// first failed write ends it (the sink is not finished: a full disk takes no summary), and with
/// it the queue. Once told to abandon, it counts the records left instead of writing them.
fn write_all<S: RecordSink>(mut sink: S, rx: Receiver<S::Record>, progress: &Progress) -> Written {
    let (mut written, mut abandoned) = (0, 0);
    for record in rx {
        if progress.abandon.load(Ordering::Relaxed) {
            abandoned += 1;
            continue;
        }
        if let Err(e) = sink.write(&record) {
            progress.stopped.store(true, Ordering::Relaxed);
            tracing::warn!("recording: {e} (recording stopped)");
            let outcome = Outcome::WriteFailed(e.to_string());
            return Written {
                written,
                abandoned,
                outcome,
            };
        }
        written += 1;
        progress.written.store(written, Ordering::Relaxed);
    }
    let outcome = match sink.finish() {
        Ok(summary) => Outcome::Finished(summary),
        Err(e) => Outcome::FinishFailed(e.to_string()),
    };
    Written {
        written,
        abandoned,
        outcome,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::{channel, Sender};
    use std::sync::{Arc, Mutex};

    /// A sink that waits on `gate` before each write (a stalled disk) and tells `entered`.
    struct StalledSink {
        gate: Arc<Mutex<()>>,
        entered: Sender<u32>,
        written: Arc<Mutex<Vec<u32>>>,
        fail_at: Option<u32>,
    }

    impl RecordSink for StalledSink {
        type Record = u32;
        type Error = String;
        fn write(&mut self, record: &u32) -> Result<(), String> {
            let _ = self.entered.send(*record);
            let _open = self.gate.lock().unwrap();
            if Some(*record) == self.fail_at {
                return Err("No space left on device".into());
            }
            self.written.lock().unwrap().push(*record);
            Ok(())
        }
        fn finish(self) -> Result<String, String> {
            Ok(format!("{} records", self.written.lock().unwrap().len()))
        }
    }

    /// The test's handles on a [`StalledSink`]: its gate, its "entered a write" channel and
    /// what it wrote.
    struct Handles {
        gate: Arc<Mutex<()>>,
        entered: Receiver<u32>,
        written: Arc<Mutex<Vec<u32>>>,
    }

    fn stalled(fail_at: Option<u32>) -> (StalledSink, Handles) {
        let gate = Arc::new(Mutex::new(()));
        let (entered, rx) = channel();
        let written = Arc::new(Mutex::new(Vec::new()));
        let sink = StalledSink {
            gate: Arc::clone(&gate),
            entered,
            written: Arc::clone(&written),
            fail_at,
        };
        let handles = Handles {
            gate,
            entered: rx,
            written,
        };
        (sink, handles)
    }

    #[test]
    fn a_stalled_disk_never_blocks_the_pushes_and_costs_only_what_does_not_fit() {
        const CAPACITY: usize = 8;
        let (
            sink,
            Handles {
                gate,
                entered,
                written,
            },
        ) = stalled(None);
        let mut queue = RecordQueue::spawn(sink, CAPACITY).unwrap();
        let stall = gate.lock().unwrap();
        // The first record is in the writer, stuck on the disk.
        queue.push(0);
        assert_eq!(entered.recv_timeout(Duration::from_secs(5)), Ok(0));
        // 8 more fill the queue, 5 beyond are dropped: every push returns at once (a push that
        // waited on the disk would hang this thread, so the pushes run on their own).
        let (done_tx, done) = channel();
        let pusher = std::thread::spawn(move || {
            for k in 1..=(CAPACITY as u32 + 5) {
                queue.push(k);
            }
            done_tx.send(()).unwrap();
            queue
        });
        assert!(
            done.recv_timeout(Duration::from_secs(5)).is_ok(),
            "a push waited on the stalled disk"
        );
        let queue = pusher.join().unwrap();
        // The one in the writer and the 8 queued wait for the disk; 5 are lost.
        let behind = queue.health();
        assert_eq!(
            (
                behind.written,
                behind.backlog,
                behind.dropped,
                behind.stopped
            ),
            (0, 1 + CAPACITY as u64, 5, false)
        );
        // The disk catches up: everything queued is written, in order.
        drop(stall);
        let end = queue.finish(Duration::from_secs(30));
        assert_eq!(end.written, 1 + CAPACITY as u64);
        assert_eq!(end.dropped, 5);
        assert_eq!(end.abandoned, 0);
        assert_eq!(end.outcome, Outcome::Finished("9 records".to_string()));
        assert_eq!(
            *written.lock().unwrap(),
            (0..=CAPACITY as u32).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_failed_write_stops_the_recording_and_says_why() {
        let (sink, Handles { written, .. }) = stalled(Some(3));
        let mut queue = RecordQueue::spawn(sink, 64).unwrap();
        for k in 0..10 {
            queue.push(k);
        }
        let waited = Instant::now();
        while !queue.health().stopped {
            assert!(waited.elapsed() < Duration::from_secs(5), "never stopped");
            std::thread::sleep(Duration::from_millis(1));
        }
        // Stopped: nothing waits any more, what was written stays counted.
        let health = queue.health();
        assert_eq!((health.written, health.backlog), (3, 0));
        let end = queue.finish(Duration::from_secs(30));
        assert_eq!(end.written, 3);
        assert_eq!(end.dropped, 0);
        assert_eq!(
            end.outcome,
            Outcome::WriteFailed("No space left on device".to_string())
        );
        assert_eq!(*written.lock().unwrap(), vec![0, 1, 2]);
    }

    #[test]
    fn at_the_stop_a_disk_still_behind_after_the_grace_costs_what_is_left_and_the_sink_closes() {
        const CAPACITY: usize = 8;
        let (sink, disk) = stalled(None);
        let mut queue = RecordQueue::spawn(sink, CAPACITY).unwrap();
        let stall = disk.gate.lock().unwrap();
        queue.push(0);
        assert_eq!(disk.entered.recv_timeout(Duration::from_secs(5)), Ok(0));
        for k in 1..=CAPACITY as u32 {
            queue.push(k);
        }
        // The disk comes back only after the grace has run out.
        let stopping = std::thread::spawn(move || {
            let started = Instant::now();
            let end = queue.finish(Duration::from_millis(50));
            (end, started.elapsed())
        });
        std::thread::sleep(Duration::from_millis(300));
        drop(stall);
        let (end, took) = stopping.join().unwrap();
        assert!(took >= Duration::from_millis(250), "{took:?}");
        // The write under way finishes; the 8 queued behind it are counted, not written; the
        // sink is closed.
        assert_eq!(
            (end.written, end.abandoned, end.dropped),
            (1, CAPACITY as u64, 0)
        );
        assert_eq!(end.outcome, Outcome::Finished("1 records".to_string()));
        assert_eq!(*disk.written.lock().unwrap(), vec![0]);
    }
}
