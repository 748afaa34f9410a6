//! Logging through `tracing` to stderr, filtered by RUST_LOG (default `info`). The DDS crates
//! log at `error` only unless RUST_LOG names them (`RUST_LOG=info,rustdds=warn`): their
//! warnings (e.g. per-packet send notes beside other middlewares) are nothing a user can act on.

use tracing_subscriber::EnvFilter;

/// The crates whose chatter is kept below WARN unless asked for.
const DDS_CRATES: [&str; 2] = ["rustdds", "ros2_client"];

/// The filter directives for a RUST_LOG value (`None` or empty: `info`).
fn directives(rust_log: Option<&str>) -> String {
    let mut d = rust_log
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .unwrap_or("info")
        .to_string();
    for c in DDS_CRATES {
        if !d.contains(c) {
            d.push_str(&format!(",{c}=error"));
        }
    }
    d
}

pub fn init() {
    let wanted = directives(std::env::var("RUST_LOG").ok().as_deref());
    let filter = EnvFilter::try_new(&wanted).unwrap_or_else(|e| {
        eprintln!("RUST_LOG={wanted:?} is not a valid filter ({e}); logging at info");
        EnvFilter::new(directives(None))
    });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

#[cfg(test)]
mod tests {
    use super::directives;

    #[test]
    fn the_dds_crates_stay_quiet_unless_named() {
        assert_eq!(directives(None), "info,rustdds=error,ros2_client=error");
        assert_eq!(
            directives(Some("  ")),
            "info,rustdds=error,ros2_client=error"
        );
        assert_eq!(
            directives(Some("debug")),
            "debug,rustdds=error,ros2_client=error"
        );
        assert_eq!(
            directives(Some("info,rustdds=debug")),
            "info,rustdds=debug,ros2_client=error"
        );
    }
}
