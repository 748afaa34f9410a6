//! The recording's writer thread: the event loop hands records to a bounded queue and never
//! waits on the disk. A disk that falls behind fills the queue; what does not fit is dropped
//! from the recording (counted, and logged at most once per [`DROP_WARN_EVERY`]), never from
//! the estimates. The first failed write stops the recording (the sink's chunks written before
//! it stay readable).

use std::fmt::Display;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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

/// The event loop's side: a bounded queue to the writer thread.
/// A failed write ends the writer thread, which closes the queue: later pushes find it closed.
pub(super) struct RecordQueue<R: Send + 'static> {
    tx: SyncSender<R>,
    writer: JoinHandle<(u64, Outcome)>,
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
        let writer = std::thread::Builder::new()
            .name("denkf-record".into())
            .spawn(move || write_all(sink, rx))?;
        Ok(Self {
            tx,
            writer,
            dropped: 0,
            warned_at: None,
        })
    }

    /// Queues `record` without waiting: dropped (counted) when the queue is full, ignored once a
    /// write failed.
    pub(super) fn push(&mut self, record: R) {
        match self.tx.try_send(record) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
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

    /// Records dropped so far.
    #[cfg(test)]
    pub(super) fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Waits for the writer to write what is queued and close the sink.
    pub(super) fn finish(self) -> RecordingEnd {
        drop(self.tx);
        let (written, outcome) = self.writer.join().unwrap_or_else(|_| {
            (
                0,
                Outcome::WriteFailed("the recording's writer thread panicked".into()),
            )
        });
        RecordingEnd {
            written,
            dropped: self.dropped,
            outcome,
        }
    }
}

/// The writer thread: every record in order until the queue closes, then the sink's finish. The
/// first failed write ends it (the sink is not finished: a full disk takes no summary), and with
/// it the queue.
fn write_all<S: RecordSink>(mut sink: S, rx: Receiver<S::Record>) -> (u64, Outcome) {
    let mut written = 0;
    for record in rx {
        if let Err(e) = sink.write(&record) {
            tracing::warn!("recording: {e} (recording stopped)");
            return (written, Outcome::WriteFailed(e.to_string()));
        }
        written += 1;
    }
    match sink.finish() {
        Ok(summary) => (written, Outcome::Finished(summary)),
        Err(e) => (written, Outcome::FinishFailed(e.to_string())),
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
        assert_eq!(queue.dropped(), 5);
        // The disk catches up: everything queued is written, in order.
        drop(stall);
        let end = queue.finish();
        assert_eq!(end.written, 1 + CAPACITY as u64);
        assert_eq!(end.dropped, 5);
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
        let end = queue.finish();
        assert_eq!(end.written, 3);
        assert_eq!(end.dropped, 0);
        assert_eq!(
            end.outcome,
            Outcome::WriteFailed("No space left on device".to_string())
        );
        assert_eq!(*written.lock().unwrap(), vec![0, 1, 2]);
    }
}
