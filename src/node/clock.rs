//! The node's clock and its stop signal.

use std::time::Duration;

use crate::sync::Nanos;
use tokio::time::Instant;

/// The node's clock: the system clock at start, advanced by the monotonic clock.
#[derive(Debug, Clone, Copy)]
pub struct NodeClock {
    start: Instant,
    wall0_ns: Nanos,
}

impl NodeClock {
    /// Reads the system clock now.
    pub fn start() -> Self {
        let wall0_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as Nanos)
            .unwrap_or(0);
        Self {
            start: Instant::now(),
            wall0_ns,
        }
    }

    /// Nanoseconds since the Unix epoch, now.
    pub fn now_ns(&self) -> Nanos {
        self.wall0_ns + self.start.elapsed().as_nanos() as Nanos
    }

    /// The monotonic instant of clock value `ns`.
    pub fn instant_at(&self, ns: Nanos) -> Instant {
        self.start + Duration::from_nanos((ns - self.wall0_ns).max(0) as u64)
    }
}

/// Resolves on SIGINT or SIGTERM with the signal's name.
pub async fn termination() -> std::io::Result<&'static str> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut term = signal(SignalKind::terminate())?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r.map(|()| "SIGINT"),
            _ = term.recv() => Ok("SIGTERM"),
        }
    }
    #[cfg(not(unix))]
    {
        tokio::signal::ctrl_c().await.map(|()| "SIGINT")
    }
}
