//! Loading the estimator's params the way `denkf run` and `denkf replay` share: the params
//! file, then `--ros-args --params-file` files, then `-p` overrides, validated as one file.

use std::path::Path;

use anyhow::{bail, Context};
use tensegrity_denkf::node::ros_args::{
    apply_overrides, flatten_params, merge_yaml, params_section_key,
};
use tensegrity_denkf::node::RosArgs;
use tensegrity_denkf::params::DenkfParams;

/// Params as loaded, with what the node declares.
pub struct LoadedParams {
    /// The validated params.
    pub params: DenkfParams,
    /// Every `ros__parameters` leaf (dotted name, YAML value), for declaring.
    pub declared: Vec<(String, serde_yaml::Value)>,
}

fn read_yaml(path: &Path) -> anyhow::Result<serde_yaml::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_yaml::from_str(&text).with_context(|| format!("{}: not YAML", path.display()))
}

/// Reads `params_file` and applies `ros` (extra params files, `-p` overrides) for the node
/// named `default_node` (or its remapped name).
pub fn load_params(
    params_file: &Path,
    ros: &RosArgs,
    default_node: &str,
) -> anyhow::Result<LoadedParams> {
    let names = ros.names(default_node);
    let mut doc = read_yaml(params_file)?;
    for extra in &ros.params_files {
        merge_yaml(&mut doc, read_yaml(Path::new(extra))?);
    }
    let serde_yaml::Value::Mapping(mut doc) = doc else {
        bail!("{}: not a ROS 2 params file", params_file.display());
    };
    let key = params_section_key(&doc, &names).unwrap_or_else(|| names.name.clone());
    apply_overrides(&mut doc, &key, &ros.params)?;
    let text = serde_yaml::to_string(&doc)?;
    let params = DenkfParams::from_params_file(&text, &key).with_context(|| {
        format!(
            "{} (node {})",
            params_file.display(),
            names.fully_qualified()
        )
    })?;
    let declared = doc
        .get(key.as_str())
        .and_then(|s| s.get("ros__parameters"))
        .map(flatten_params)
        .unwrap_or_default();
    Ok(LoadedParams { params, declared })
}
