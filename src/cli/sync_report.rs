//! `denkf sync-report`: how well a bag's topics synchronise under a message_filters policy.

use anyhow::{bail, Context};
use std::path::PathBuf;
use tensegrity_denkf::bag::BagReader;
use tensegrity_denkf::msg::cdr;
use tensegrity_denkf::params::{DenkfParams, SyncPolicyName};
use tensegrity_denkf::sync::{
    ApproximateTime, ApproximateTimeOptions, ArrivalStamper, ExactTime, ExactTimeOptions,
    MatchedSet, Nanos, SyncPolicy, DEFAULT_AGE_PENALTY,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Policy {
    /// message_filters' ApproximateTime (C++ policy).
    Approximate,
    /// message_filters' ExactTime.
    Exact,
}

/// Runs the synchroniser over a bag and prints each matched set, then a summary.
///
/// Messages are fed in the bag's log-time order, keyed by their header stamps (topics without a
/// header, or named in --headerless, are stamped with their log time, like allow_headerless).
#[derive(Debug, clap::Args)]
pub struct SyncReportArgs {
    /// The bag: a .mcap file or a rosbag2 directory.
    pub bag: PathBuf,
    /// Take the topics and the synchroniser settings from a ROS 2 params file (node `denkf`),
    /// e.g. launch_configs/arm_default.yaml; the flags below override it.
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// The topics to synchronise, in order (2 to 9), comma-separated.
    #[arg(long, value_delimiter = ',', required_unless_present = "params_file")]
    pub topics: Vec<String>,
    /// Synchronisation policy [default: approximate].
    #[arg(long, value_enum)]
    pub policy: Option<Policy>,
    /// Messages kept per topic (message_filters' queue_size) [default: 10].
    #[arg(long)]
    pub queue_size: Option<usize>,
    /// Largest span of a set in seconds (ApproximateTime's max_interval_duration)
    /// [default: unbounded, as message_filters].
    #[arg(long)]
    pub max_interval: Option<f64>,
    /// ApproximateTime's age_penalty [default: 0.1].
    #[arg(long)]
    pub age_penalty: Option<f64>,
    /// Inter-message lower bound of a topic, TOPIC=SECONDS; repeatable.
    #[arg(long = "lower-bound", value_parser = parse_lower_bound)]
    pub lower_bounds: Vec<(String, f64)>,
    /// Topics to stamp at their log time instead of their header stamp.
    #[arg(long, value_delimiter = ',')]
    pub headerless: Vec<String>,
    /// One JSON object per line: {"stamps_ns": [...]} per set, then {"summary": {...}}.
    #[arg(long)]
    pub json: bool,
    /// Print only the summary, not every set.
    #[arg(long)]
    pub summary_only: bool,
}

fn parse_lower_bound(text: &str) -> Result<(String, f64), String> {
    let (topic, secs) = text
        .split_once('=')
        .ok_or_else(|| format!("expected TOPIC=SECONDS, got {text:?}"))?;
    let secs: f64 = secs
        .parse()
        .map_err(|e| format!("{text:?}: bad seconds: {e}"))?;
    if !(secs >= 0.0 && secs.is_finite()) {
        return Err(format!(
            "{text:?}: the bound must be a non-negative number of seconds"
        ));
    }
    Ok((topic.to_string(), secs))
}

fn seconds_to_ns(s: f64) -> Nanos {
    (s * 1e9).round() as Nanos
}

/// One message to feed: its input index, stamp and log time.
struct Feed {
    log_time_ns: u64,
    input: usize,
    stamp: Option<Nanos>,
}

/// Fills what the command line left open from the params file, if one is given.
fn resolve(mut args: SyncReportArgs) -> anyhow::Result<SyncReportArgs> {
    let Some(path) = &args.params_file else {
        return Ok(args);
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let params = DenkfParams::from_params_file(&text, "denkf")
        .with_context(|| path.display().to_string())?;
    if args.topics.is_empty() {
        args.topics = params.sync_topics();
        for (topic, bound) in args
            .topics
            .iter()
            .zip(&params.sync.inter_message_lower_bound)
        {
            if !args.lower_bounds.iter().any(|(t, _)| t == topic) {
                args.lower_bounds.push((topic.clone(), *bound));
            }
        }
    }
    args.policy.get_or_insert(match params.sync.policy {
        SyncPolicyName::Approximate => Policy::Approximate,
        SyncPolicyName::Exact => Policy::Exact,
    });
    args.queue_size.get_or_insert(params.sync.queue_size);
    args.max_interval.get_or_insert(params.sync.max_interval);
    args.age_penalty.get_or_insert(params.sync.age_penalty);
    Ok(args)
}

pub fn run(args: SyncReportArgs) -> anyhow::Result<()> {
    let args = resolve(args)?;
    let policy_name = args.policy.unwrap_or(Policy::Approximate);
    let queue_size = args.queue_size.unwrap_or(10);
    let age_penalty = args.age_penalty.unwrap_or(DEFAULT_AGE_PENALTY);
    let n = args.topics.len();
    if !(2..=9).contains(&n) {
        bail!("--topics takes 2 to 9 topics, got {n}");
    }
    for (topic, _) in &args.lower_bounds {
        if !args.topics.contains(topic) {
            bail!("--lower-bound names {topic}, which is not one of --topics");
        }
    }
    let mut policy: Box<dyn SyncPolicy<u64>> = match policy_name {
        Policy::Approximate => {
            let mut options = ApproximateTimeOptions::new(queue_size).with_age_penalty(age_penalty);
            if let Some(s) = args.max_interval {
                options = options.with_max_interval(seconds_to_ns(s));
            }
            for (topic, secs) in &args.lower_bounds {
                let input = args
                    .topics
                    .iter()
                    .position(|t| t == topic)
                    .unwrap_or_default();
                options = options.with_inter_message_lower_bound(input, seconds_to_ns(*secs));
            }
            Box::new(ApproximateTime::new(n, options)?)
        }
        Policy::Exact => Box::new(ExactTime::new(n, ExactTimeOptions::new(queue_size))?),
    };

    let mut feeds = Vec::new();
    let mut headerless = vec![false; n];
    let mut seen = vec![false; n];
    let mut read_error = None;
    for item in BagReader::open(&args.bag)? {
        let message = match item {
            Ok(m) => m,
            Err(e) => {
                read_error = Some(e);
                break;
            }
        };
        let Some(input) = args.topics.iter().position(|t| *t == message.topic.name) else {
            continue;
        };
        if !seen[input] {
            seen[input] = true;
            headerless[input] = args.headerless.contains(&message.topic.name)
                || !cdr::definition_starts_with_header(&message.topic.schema_text);
        }
        let stamp = if headerless[input] {
            None
        } else {
            Some(
                cdr::decode_header(&message.data)
                    .with_context(|| {
                        format!(
                            "{}: header of the message at log time {}",
                            message.topic.name, message.log_time_ns
                        )
                    })?
                    .stamp
                    .as_nanos(),
            )
        };
        feeds.push(Feed {
            log_time_ns: message.log_time_ns,
            input,
            stamp,
        });
    }
    for (topic, seen) in args.topics.iter().zip(&seen) {
        if !seen {
            tracing::warn!(%topic, "no message on this topic in the bag");
        }
    }
    feeds.sort_by_key(|f| f.log_time_ns);

    let mut stamper = ArrivalStamper::new(n)?;
    let mut sets: Vec<MatchedSet<u64>> = Vec::new();
    let mut largest_span: Nanos = 0;
    let mut span_sum: i128 = 0;
    let mut emitted = 0u64;
    for feed in &feeds {
        let stamp = stamper.stamp_or_arrival(feed.input, feed.stamp, feed.log_time_ns as Nanos)?;
        policy.push(feed.input, stamp, feed.log_time_ns, &mut sets)?;
        for set in sets.drain(..) {
            emitted += 1;
            largest_span = largest_span.max(set.span());
            span_sum += set.span() as i128;
            if args.summary_only {
                continue;
            }
            if args.json {
                println!("{}", serde_json::json!({ "stamps_ns": set.stamps() }));
            } else {
                let parts: Vec<String> = args
                    .topics
                    .iter()
                    .zip(set.stamps())
                    .map(|(t, s)| format!("{t}={:.6}", *s as f64 * 1e-9))
                    .collect();
                println!(
                    "set {emitted:>6}: {}  span {:.3} ms",
                    parts.join(" "),
                    set.span() as f64 * 1e-6
                );
            }
        }
    }

    let stats = policy.stats();
    let per_topic: Vec<serde_json::Value> = args
        .topics
        .iter()
        .enumerate()
        .map(|(i, topic)| {
            let s = stats.input(i).copied().unwrap_or_default();
            serde_json::json!({
                "topic": topic,
                "pushed": s.pushed,
                "matched": s.matched,
                "dropped": s.dropped,
                "queued": policy.queue_len(i).unwrap_or(0),
                "out_of_order": s.out_of_order,
                "bound_violations": s.bound_violations,
                "headerless": headerless[i],
            })
        })
        .collect();
    let mean_span = if emitted > 0 {
        (span_sum / emitted as i128) as i64
    } else {
        0
    };
    let summary = serde_json::json!({
        "bag": args.bag.display().to_string(),
        "policy": format!("{policy_name:?}").to_lowercase(),
        "sets": emitted,
        "largest_span_ns": largest_span,
        "mean_span_ns": mean_span,
        "dropped_total": stats.total_dropped(),
        "topics": per_topic,
    });
    if args.json {
        println!("{}", serde_json::json!({ "summary": summary }));
    } else {
        println!(
            "summary: {emitted} sets, largest span {:.3} ms, mean span {:.3} ms",
            largest_span as f64 * 1e-6,
            mean_span as f64 * 1e-6
        );
        for t in summary["topics"].as_array().into_iter().flatten() {
            println!(
                "  {:<28} pushed {:>7}  matched {:>7}  dropped {:>6}  queued {:>3}{}",
                t["topic"].as_str().unwrap_or(""),
                t["pushed"],
                t["matched"],
                t["dropped"],
                t["queued"],
                if t["headerless"].as_bool() == Some(true) {
                    "  (stamped at log time)"
                } else {
                    ""
                }
            );
        }
    }
    if let Some(e) = read_error {
        return Err(e).context("the bag is damaged; the report covers what was readable before it");
    }
    Ok(())
}
