//! The common subset of ROS 2's `--ros-args` (sans-io): namespace and node-name remaps, topic
//! remaps, `-p` parameter overrides, and ROS 2 name resolution (`~/x`, relative, absolute).
//!
//! ```
//! use tensegrity_denkf::node::RosArgs;
//! let args = RosArgs::parse(["--ros-args", "-r", "__ns:=/arm1", "-r", "pose:=est/pose", "-p", "schedule.rate_hz:=50.0"]).unwrap();
//! let names = args.names("denkf");
//! assert_eq!(names.resolve("~/pose"), "/arm1/denkf/pose");
//! assert_eq!(names.resolve("/arm/imu/mount_01"), "/arm/imu/mount_01");
//! assert_eq!(args.remap(&names, "~/pose"), "/arm1/denkf/pose");
//! assert_eq!(args.remap(&names, "/arm1/pose"), "/arm1/est/pose");
//! ```

use serde_yaml::{Mapping, Value};

/// Why a command line or an override was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RosArgsError {
    /// Something after `--ros-args` that is not one of the supported flags.
    #[error("--ros-args: unsupported argument {0:?} (supported: -r/--remap FROM:=TO, -p/--param NAME:=VALUE, --params-file FILE, --log-level LEVEL)")]
    Unsupported(String),
    /// A flag without its value.
    #[error("--ros-args: {0} needs a value")]
    MissingValue(String),
    /// A rule without `:=`, or with an empty side.
    #[error("--ros-args: {flag} {rule:?} is not NAME:=VALUE")]
    BadRule {
        /// The flag.
        flag: &'static str,
        /// The text.
        rule: String,
    },
    /// Extra arguments outside `--ros-args ... [--]`.
    #[error("unexpected argument {0:?} (ROS arguments go after --ros-args)")]
    Stray(String),
    /// `__ns` or `__node` does not follow the ROS 2 naming rules.
    #[error("--ros-args: {what} {value:?}: {reason}")]
    BadName {
        /// `__ns` or `__node`.
        what: &'static str,
        /// The value.
        value: String,
        /// Why.
        reason: &'static str,
    },
    /// A `-p` value that is not YAML.
    #[error("--ros-args: -p {name}:={value}: not a YAML value: {reason}")]
    BadValue {
        /// The parameter.
        name: String,
        /// The text.
        value: String,
        /// The YAML parser's message.
        reason: String,
    },
    /// A `-p` override cannot be placed into the params file's section.
    #[error("-p {name}: {reason}")]
    Override {
        /// The parameter.
        name: String,
        /// Why.
        reason: String,
    },
}

/// One `-r FROM:=TO` rule, optionally limited to a node (`node:FROM:=TO`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Remap {
    /// The node the rule applies to, if limited.
    pub node: Option<String>,
    /// The name matched (resolved against the node's namespace before matching).
    pub from: String,
    /// The replacement.
    pub to: String,
}

/// The parsed `--ros-args`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// `__ns:=...`.
    pub namespace: Option<String>,
    /// `__node:=...` (or `__name:=`).
    pub node_name: Option<String>,
    /// Topic remaps, in command-line order (the first matching rule wins, as in ROS 2).
    pub remaps: Vec<Remap>,
    /// `-p name:=value` overrides: dotted name and YAML value, in order (later ones win).
    pub params: Vec<(String, Value)>,
    /// `--params-file` files given after `--ros-args` (applied after the main one, in order).
    pub params_files: Vec<String>,
    /// `--log-level` if given (the caller decides what to do with it).
    pub log_level: Option<String>,
}

/// The node's resolved name: namespace and base name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeNames {
    /// Absolute namespace, `/` or `/a/b` (no trailing slash).
    pub namespace: String,
    /// Base name.
    pub name: String,
}

impl NodeNames {
    /// `/ns/name`.
    pub fn fully_qualified(&self) -> String {
        if self.namespace == "/" {
            format!("/{}", self.name)
        } else {
            format!("{}/{}", self.namespace, self.name)
        }
    }

    /// Resolves a topic name as ROS 2 does: `~` and `~/x` are private (`/ns/node/x`), a
    /// relative name goes under the namespace, an absolute one stays.
    pub fn resolve(&self, topic: &str) -> String {
        if topic == "~" {
            return self.fully_qualified();
        }
        if let Some(rest) = topic.strip_prefix("~/") {
            return format!("{}/{rest}", self.fully_qualified());
        }
        if topic.starts_with('/') {
            return topic.to_string();
        }
        if self.namespace == "/" {
            format!("/{topic}")
        } else {
            format!("{}/{topic}", self.namespace)
        }
    }
}

fn split_rule(flag: &'static str, rule: &str) -> Result<(String, String), RosArgsError> {
    match rule.split_once(":=") {
        Some((a, b)) if !a.is_empty() && !b.is_empty() => Ok((a.to_string(), b.to_string())),
        _ => Err(RosArgsError::BadRule {
            flag,
            rule: rule.to_string(),
        }),
    }
}

fn check_base_name(value: &str) -> Result<(), &'static str> {
    let mut chars = value.chars();
    match chars.next() {
        None => return Err("is empty"),
        Some(c) if c.is_ascii_digit() => return Err("starts with a digit"),
        _ => {}
    }
    if !value.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err("may only hold letters, digits and _");
    }
    if value.contains("__") {
        return Err("may not hold __");
    }
    Ok(())
}

fn check_namespace(value: &str) -> Result<String, &'static str> {
    if !value.starts_with('/') {
        return Err("must be absolute (start with /)");
    }
    let trimmed = value.trim_end_matches('/');
    if trimmed.is_empty() {
        // Only slashes: the root namespace, trailing slashes dropped as for any namespace.
        return Ok("/".to_string());
    }
    for token in trimmed[1..].split('/') {
        check_base_name(token)?;
    }
    Ok(trimmed.to_string())
}

impl RosArgs {
    /// Parses the arguments after the program's own: `--ros-args ARGS... [--]`, possibly
    /// several sections. Supported: `-r`/`--remap`, `-p`/`--param`, `--params-file`,
    /// `--log-level` (`--log-level` and `--enclave` values are accepted; `-e`/`--enclave` ignored).
    pub fn parse<I, S>(args: I) -> Result<Self, RosArgsError>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<str>,
    {
        let args: Vec<String> = args.into_iter().map(|a| a.as_ref().to_string()).collect();
        let mut out = RosArgs::default();
        let mut i = 0;
        let mut in_ros = false;
        while i < args.len() {
            let a = args[i].as_str();
            if !in_ros {
                if a == "--ros-args" {
                    in_ros = true;
                    i += 1;
                    continue;
                }
                return Err(RosArgsError::Stray(a.to_string()));
            }
            let value = |i: usize| {
                args.get(i + 1)
                    .cloned()
                    .ok_or_else(|| RosArgsError::MissingValue(a.to_string()))
            };
            match a {
                "--" => in_ros = false,
                "--ros-args" => {}
                "-r" | "--remap" => {
                    let rule = value(i)?;
                    let (from, to) = split_rule("-r", &rule)?;
                    // `node:from:=to` limits the rule to a node; `__ns`/`__node` never are.
                    let (node, from) = match from.split_once(':') {
                        Some((n, f)) if !n.is_empty() && !f.is_empty() => {
                            (Some(n.to_string()), f.to_string())
                        }
                        _ => (None, from),
                    };
                    match from.as_str() {
                        "__ns" => {
                            let ns =
                                check_namespace(&to).map_err(|reason| RosArgsError::BadName {
                                    what: "__ns",
                                    value: to.clone(),
                                    reason,
                                })?;
                            out.namespace = Some(ns);
                        }
                        "__node" | "__name" => {
                            check_base_name(&to).map_err(|reason| RosArgsError::BadName {
                                what: "__node",
                                value: to.clone(),
                                reason,
                            })?;
                            out.node_name = Some(to);
                        }
                        _ => out.remaps.push(Remap { node, from, to }),
                    }
                    i += 1;
                }
                "-p" | "--param" => {
                    let rule = value(i)?;
                    let (name, text) = split_rule("-p", &rule)?;
                    let v: Value =
                        serde_yaml::from_str(&text).map_err(|e| RosArgsError::BadValue {
                            name: name.clone(),
                            value: text.clone(),
                            reason: e.to_string(),
                        })?;
                    // `node:name:=value` is accepted; the prefix is dropped (one node here).
                    let name = name.rsplit(':').next().unwrap_or(&name).to_string();
                    out.params.push((name, v));
                    i += 1;
                }
                "--params-file" => {
                    out.params_files.push(value(i)?);
                    i += 1;
                }
                "--log-level" => {
                    out.log_level = Some(value(i)?);
                    i += 1;
                }
                "-e" | "--enclave" => i += 1,
                other => return Err(RosArgsError::Unsupported(other.to_string())),
            }
            i += 1;
        }
        Ok(out)
    }

    /// The node's names: `__ns` / `__node` if given, else `/` and `default_name`.
    pub fn names(&self, default_name: &str) -> NodeNames {
        NodeNames {
            namespace: self.namespace.clone().unwrap_or_else(|| "/".to_string()),
            name: self
                .node_name
                .clone()
                .unwrap_or_else(|| default_name.to_string()),
        }
    }

    /// `topic` resolved, then remapped by the first rule whose resolved `from` equals it (rules
    /// limited to another node are skipped); the result is resolved too.
    pub fn remap(&self, names: &NodeNames, topic: &str) -> String {
        let resolved = names.resolve(topic);
        for r in &self.remaps {
            if r.node.as_deref().is_some_and(|n| n != names.name) {
                continue;
            }
            if names.resolve(&r.from) == resolved {
                return names.resolve(&r.to);
            }
        }
        resolved
    }
}

/// The key of `doc`'s section for a node, as ROS 2 looks it up: the fully qualified name, the
/// base name (with or without a leading `/`), then the wildcard `/**`.
pub fn params_section_key(doc: &Mapping, names: &NodeNames) -> Option<String> {
    let fq = names.fully_qualified();
    let slashed = format!("/{}", names.name);
    let found = [fq.as_str(), names.name.as_str(), slashed.as_str(), "/**"]
        .into_iter()
        .find(|k| doc.contains_key(*k))
        .map(str::to_string);
    found
}

/// Sets `-p` overrides into the `ros__parameters` of section `key` of a params document:
/// `sync.queue_size:=5` sets `sync: {queue_size: 5}`. Creates the section when missing. The
/// values are checked later, with the file's own validation.
pub fn apply_overrides(
    doc: &mut Mapping,
    key: &str,
    overrides: &[(String, Value)],
) -> Result<(), RosArgsError> {
    if overrides.is_empty() {
        return Ok(());
    }
    let section = doc
        .entry(Value::String(key.to_string()))
        .or_insert_with(|| Value::Mapping(Mapping::new()));
    let fail = |name: &str, reason: &str| RosArgsError::Override {
        name: name.to_string(),
        reason: reason.to_string(),
    };
    for (name, value) in overrides {
        let Value::Mapping(section) = section else {
            return Err(fail(name, "the node's section is not a mapping"));
        };
        let mut here = section
            .entry(Value::String("ros__parameters".into()))
            .or_insert_with(|| Value::Mapping(Mapping::new()));
        let parts: Vec<&str> = name.split('.').collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(fail(name, "empty part in the dotted name"));
        }
        for (k, part) in parts.iter().enumerate() {
            let Value::Mapping(map) = here else {
                return Err(fail(name, "a parent of it is not a mapping"));
            };
            let key = Value::String(part.to_string());
            if k + 1 == parts.len() {
                map.insert(key, value.clone());
                break;
            }
            here = map
                .entry(key)
                .or_insert_with(|| Value::Mapping(Mapping::new()));
        }
    }
    Ok(())
}

/// Merges `other`'s mappings into `base`, recursively (`other` wins on leaves).
pub fn merge_yaml(base: &mut Value, other: Value) {
    match (base, other) {
        (Value::Mapping(b), Value::Mapping(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(existing) => merge_yaml(existing, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// The leaves of a `ros__parameters` mapping as dotted names and values, sorted by name.
pub fn flatten_params(params: &Value) -> Vec<(String, Value)> {
    fn walk(prefix: &str, v: &Value, out: &mut Vec<(String, Value)>) {
        match v {
            Value::Mapping(m) => {
                for (k, v) in m {
                    let k = match k {
                        Value::String(s) => s.clone(),
                        other => serde_yaml::to_string(other)
                            .unwrap_or_default()
                            .trim()
                            .to_string(),
                    };
                    let name = if prefix.is_empty() {
                        k
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&name, v, out);
                }
            }
            leaf => out.push((prefix.to_string(), leaf.clone())),
        }
    }
    let mut out = Vec::new();
    walk("", params, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_common_subset() {
        let a = RosArgs::parse([
            "--ros-args",
            "-r",
            "__ns:=/arm1",
            "--remap",
            "__node:=est",
            "-r",
            "/arm/pressure/command:=/cmd",
            "-r",
            "other:x:=y",
            "-p",
            "rate_hz:=50",
            "--param",
            "sync.queue_size:=4",
            "--log-level",
            "debug",
            "--",
        ])
        .unwrap();
        assert_eq!(a.namespace.as_deref(), Some("/arm1"));
        assert_eq!(a.node_name.as_deref(), Some("est"));
        assert_eq!(a.remaps.len(), 2);
        assert_eq!(a.params[0], ("rate_hz".to_string(), Value::from(50)));
        assert_eq!(a.log_level.as_deref(), Some("debug"));
        let n = a.names("denkf");
        assert_eq!(n.fully_qualified(), "/arm1/est");
        assert_eq!(a.remap(&n, "/arm/pressure/command"), "/cmd");
        assert_eq!(a.remap(&n, "x"), "/arm1/x", "rule for another node");
        assert_eq!(a.remap(&n, "~/pose"), "/arm1/est/pose");
        assert_eq!(
            RosArgs::parse(Vec::<String>::new()).unwrap(),
            RosArgs::default()
        );
    }

    #[test]
    fn refuses_what_it_does_not_know() {
        assert!(matches!(
            RosArgs::parse(["--ros-args", "--foo"]),
            Err(RosArgsError::Unsupported(_))
        ));
        assert!(matches!(
            RosArgs::parse(["stray"]),
            Err(RosArgsError::Stray(_))
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-p"]),
            Err(RosArgsError::MissingValue(_))
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-p", "rate_hz=3"]),
            Err(RosArgsError::BadRule { .. })
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-r", "__ns:=arm"]),
            Err(RosArgsError::BadName { .. })
        ));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-r", "__node:=9x"]),
            Err(RosArgsError::BadName { .. })
        ));
    }

    #[test]
    fn a_namespace_of_slashes_is_the_root() {
        // Regression: `__ns:=//` sliced an empty string past its end (a panic).
        for ns in ["/", "//", "///"] {
            let rule = format!("__ns:={ns}");
            let args = RosArgs::parse(["--ros-args", "-r", rule.as_str()]).unwrap();
            assert_eq!(args.names("denkf").fully_qualified(), "/denkf", "{ns}");
        }
        let args = RosArgs::parse(["--ros-args", "-r", "__ns:=/arm1//"]).unwrap();
        assert_eq!(args.namespace.as_deref(), Some("/arm1"));
        assert!(matches!(
            RosArgs::parse(["--ros-args", "-r", "__ns:=//arm1"]),
            Err(RosArgsError::BadName { .. })
        ));
    }

    #[test]
    fn overrides_land_in_the_section() {
        let mut doc: Mapping = serde_yaml::from_str(
            "denkf:\n  ros__parameters:\n    rate_hz: 30.0\n    sync:\n      queue_size: 10\n",
        )
        .unwrap();
        let names = NodeNames {
            namespace: "/".into(),
            name: "denkf".into(),
        };
        let key = params_section_key(&doc, &names).unwrap();
        assert_eq!(key, "denkf");
        apply_overrides(
            &mut doc,
            &key,
            &[
                ("rate_hz".into(), Value::from(50.0)),
                ("sync.queue_size".into(), Value::from(3)),
            ],
        )
        .unwrap();
        let p = &doc["denkf"]["ros__parameters"];
        assert_eq!(p["rate_hz"], Value::from(50.0));
        assert_eq!(p["sync"]["queue_size"], Value::from(3));
        let flat = flatten_params(p);
        assert_eq!(flat[0].0, "rate_hz");
        assert_eq!(flat[1].0, "sync.queue_size");
    }
}
