//! `denkf bag info|cat`: look inside a rosbag2 MCAP bag.

use anyhow::Context;
use std::collections::BTreeMap;
use std::path::PathBuf;
use tensegrity_denkf::bag::{BagMessage, BagReader};
use tensegrity_denkf::msg::RosMessage;

#[derive(Debug, clap::Subcommand)]
pub enum BagCommand {
    /// Topics, types, message counts, time range and QoS of a bag (file or rosbag2 directory).
    Info {
        /// The bag: a .mcap file or a rosbag2 directory.
        bag: PathBuf,
    },
    /// Print the messages of one or more topics as JSON lines (types this crate knows).
    Cat {
        /// The bag: a .mcap file or a rosbag2 directory.
        bag: PathBuf,
        /// Topic to print; repeat for several. All topics when omitted.
        #[arg(long = "topic")]
        topics: Vec<String>,
        /// Stop after this many messages.
        #[arg(long)]
        limit: Option<usize>,
    },
}

pub fn run(cmd: BagCommand) -> anyhow::Result<()> {
    match cmd {
        BagCommand::Info { bag } => info(bag),
        BagCommand::Cat { bag, topics, limit } => cat(bag, &topics, limit),
    }
}

#[derive(Default)]
struct TopicStats {
    type_name: String,
    count: u64,
    first: u64,
    last: u64,
    qos: String,
}

fn info(bag: PathBuf) -> anyhow::Result<()> {
    let reader = BagReader::open(&bag)?;
    let mut stats: BTreeMap<String, TopicStats> = BTreeMap::new();
    let mut damage = None;
    for item in reader {
        match item {
            Ok(m) => {
                let entry = stats
                    .entry(m.topic.name.clone())
                    .or_insert_with(|| TopicStats {
                        type_name: m.topic.type_name.clone(),
                        first: m.log_time_ns,
                        qos: m
                            .topic
                            .qos
                            .first()
                            .map(|q| {
                                format!(
                                    "{}/{}/depth {}",
                                    q.reliability.as_str(),
                                    q.durability.as_str(),
                                    q.depth
                                )
                            })
                            .unwrap_or_else(|| "-".into()),
                        ..Default::default()
                    });
                entry.count += 1;
                entry.first = entry.first.min(m.log_time_ns);
                entry.last = entry.last.max(m.log_time_ns);
            }
            Err(e) => damage = Some(e),
        }
    }
    println!("bag: {}", bag.display());
    let total: u64 = stats.values().map(|s| s.count).sum();
    let first = stats.values().map(|s| s.first).min().unwrap_or(0);
    let last = stats.values().map(|s| s.last).max().unwrap_or(0);
    println!(
        "messages: {total}, duration: {:.3} s",
        (last.saturating_sub(first)) as f64 * 1e-9
    );
    for (name, s) in &stats {
        let span = (s.last - s.first) as f64 * 1e-9;
        let rate = if span > 0.0 {
            (s.count - 1) as f64 / span
        } else {
            0.0
        };
        println!(
            "  {name:<28} {:<44} {:>8} msgs  {rate:>7.2} Hz  qos {}",
            s.type_name, s.count, s.qos
        );
    }
    if let Some(e) = damage {
        return Err(e).context("the bag is damaged; the figures above cover what was readable");
    }
    Ok(())
}

/// Decodes a message of any type this crate mirrors into JSON.
fn to_json(message: &BagMessage) -> anyhow::Result<serde_json::Value> {
    macro_rules! try_type {
        ($ty:ty) => {
            if message.topic.type_name == <$ty as RosMessage>::type_name() {
                let value: $ty = message.decode()?;
                return Ok(serde_json::to_value(value)?);
            }
        };
    }
    tensegrity_denkf::for_each_message_type!(try_type);
    anyhow::bail!(
        "topic {}: type {} is not one this tool decodes",
        message.topic.name,
        message.topic.type_name
    )
}

fn cat(bag: PathBuf, topics: &[String], limit: Option<usize>) -> anyhow::Result<()> {
    let reader = BagReader::open(&bag)?;
    let mut printed = 0usize;
    for item in reader {
        let message = item?;
        if !topics.is_empty() && !topics.iter().any(|t| *t == message.topic.name) {
            continue;
        }
        let line = serde_json::json!({
            "topic": message.topic.name,
            "log_time_ns": message.log_time_ns,
            "message": to_json(&message)?,
        });
        println!("{line}");
        printed += 1;
        if limit.is_some_and(|l| printed >= l) {
            break;
        }
    }
    Ok(())
}
