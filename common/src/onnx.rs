//! A trained policy as one ONNX graph, for running it outside rfsr
//! (onnxruntime from C++, Python or a ROS 2 node; docs/DEPLOY.md).
//!
//! The graph is the deterministic policy `learner eval` applies, float32:
//! input `obs` `[batch, obs_dim]` → the observation normalizer (`(obs -
//! mean) / sqrt(var + 1e-8)`, clipped to ± the checkpoint's clip; the mean
//! subtracted as two float32 terms) → the
//! actor's MLP (`Gemm` per layer, `Tanh` between) → the action clamp to
//! [-1, 1] → output `action` `[batch, action_dim]`. ONNX opset [`OPSET`]
//! (IR version [`IR_VERSION`]). The model's `metadata_props` carry the
//! config's observation layout (`rfsr.observation`, a JSON list of entry
//! names, [`crate::env::obs_names`]), the action layout (`rfsr.action`), the
//! action scales, the network and where it came from.
//!
//! The messages are declared here with prost's derive from the fields of
//! onnx.proto3 they use (field numbers as there), so no protoc is needed.

use crate::checkpoint::Checkpoint;
use crate::config::RunConfig;
use anyhow::Context;
use std::path::Path;

/// The ONNX operator set the graph uses (`Clip` with tensor bounds needs 11).
pub const OPSET: i64 = 17;
/// The ONNX IR version written (8, which opset 17 belongs to).
pub const IR_VERSION: i64 = 8;
/// `TensorProto.DataType.FLOAT`.
const FLOAT: i32 = 1;
/// The normalizer's variance floor (as [`crate::rl::RunningNormalizer`]).
const VAR_EPS: f64 = 1e-8;

/// `onnx.ModelProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct ModelProto {
    /// The IR version.
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    /// The tool that wrote it.
    #[prost(string, tag = "2")]
    pub producer_name: String,
    /// Its version.
    #[prost(string, tag = "3")]
    pub producer_version: String,
    /// A description.
    #[prost(string, tag = "6")]
    pub doc_string: String,
    /// The graph.
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    /// The operator sets used.
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    /// Named metadata.
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

/// `onnx.OperatorSetIdProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct OperatorSetIdProto {
    /// Empty: the default ONNX domain.
    #[prost(string, tag = "1")]
    pub domain: String,
    /// The opset version.
    #[prost(int64, tag = "2")]
    pub version: i64,
}

/// `onnx.StringStringEntryProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct StringStringEntryProto {
    /// The key.
    #[prost(string, tag = "1")]
    pub key: String,
    /// The value.
    #[prost(string, tag = "2")]
    pub value: String,
}

/// `onnx.GraphProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct GraphProto {
    /// Nodes, in topological order.
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    /// The graph's name.
    #[prost(string, tag = "2")]
    pub name: String,
    /// Constant tensors.
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    /// A description.
    #[prost(string, tag = "10")]
    pub doc_string: String,
    /// Graph inputs.
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    /// Graph outputs.
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// `onnx.NodeProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct NodeProto {
    /// Input value names.
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    /// Output value names.
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    /// The node's name.
    #[prost(string, tag = "3")]
    pub name: String,
    /// The operator.
    #[prost(string, tag = "4")]
    pub op_type: String,
}

/// `onnx.TensorProto`: a float tensor with its values in `float_data`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct TensorProto {
    /// Shape.
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    /// Element type (1: float).
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    /// Values, row-major.
    #[prost(float, repeated, tag = "4")]
    pub float_data: Vec<f32>,
    /// The name nodes refer to it by.
    #[prost(string, tag = "8")]
    pub name: String,
}

/// `onnx.ValueInfoProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct ValueInfoProto {
    /// The value's name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Its type.
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
    /// A description.
    #[prost(string, tag = "3")]
    pub doc_string: String,
}

/// `onnx.TypeProto` (tensor types only).
#[derive(Clone, PartialEq, prost::Message)]
pub struct TypeProto {
    /// A tensor's element type and shape.
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

/// `onnx.TypeProto.Tensor`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct TensorTypeProto {
    /// Element type (1: float).
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    /// Shape.
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

/// `onnx.TensorShapeProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct TensorShapeProto {
    /// The dimensions.
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

/// `onnx.TensorShapeProto.Dimension`: a size or a symbolic name.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Dimension {
    /// A fixed size.
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    /// A symbolic size (`batch`).
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

fn tensor(name: &str, dims: &[usize], values: Vec<f32>) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: FLOAT,
        float_data: values,
        name: name.into(),
    }
}

fn node(op: &str, inputs: &[&str], output: &str) -> NodeProto {
    NodeProto {
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        name: output.into(),
        op_type: op.into(),
    }
}

/// A `[batch, width]` float tensor value.
fn batch_value(name: &str, width: usize, doc: &str) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        Dimension {
                            dim_value: None,
                            dim_param: Some("batch".into()),
                        },
                        Dimension {
                            dim_value: Some(width as i64),
                            dim_param: None,
                        },
                    ],
                }),
            }),
        }),
        doc_string: doc.into(),
    }
}

/// The action entries' names for `config`: `wheel/<joint>` then
/// `joint/<joint>`, each a rate command in [-1, 1] (times
/// `action.wheel_speed` or `action.joint_speed` [rad/s]).
pub fn action_names(config: &RunConfig) -> Vec<String> {
    let task = &config.task;
    task.wheel_joints
        .iter()
        .map(|j| format!("wheel/{j}"))
        .chain(task.arm_joints.iter().map(|j| format!("joint/{j}")))
        .collect()
}

/// The policy of `checkpoint`, trained on `config` (named `config_name` in
/// errors and the metadata), as an ONNX model. Refused where the config's
/// observation or action does not have the checkpoint's length.
pub fn policy_model<T>(
    checkpoint: &Checkpoint<T>,
    config: &RunConfig,
    config_name: &str,
) -> anyhow::Result<ModelProto> {
    let (obs_names, act_names) = layout_names(checkpoint, config, config_name)?;
    let (mut init, mut nodes) = normalizer_graph(checkpoint);
    actor_graph(checkpoint, &mut init, &mut nodes);
    let d = checkpoint.obs_dim;
    let graph = GraphProto {
        node: nodes,
        name: "rfsr_policy".into(),
        initializer: init,
        doc_string: "observation normalizer, actor MLP (tanh), action clamp to [-1, 1]".into(),
        input: vec![batch_value(
            "obs",
            d,
            "raw observations, one row each, in the layout of metadata rfsr.observation",
        )],
        output: vec![batch_value(
            "action",
            checkpoint.act_dim,
            "rate commands in [-1, 1], in the layout of metadata rfsr.action",
        )],
    };
    let meta = metadata(checkpoint, config, config_name, &obs_names, &act_names)?;
    Ok(ModelProto {
        ir_version: IR_VERSION,
        producer_name: "rfsr".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "rfsr policy: the deterministic action (the Gaussian's mean, clamped)".into(),
        graph: Some(graph),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        metadata_props: meta
            .into_iter()
            .map(|(key, value)| StringStringEntryProto {
                key: key.into(),
                value,
            })
            .collect(),
    })
}

/// The observation's and the action's entry names, checked against the
/// checkpoint's sizes (a config other than the one the policy was trained
/// with is refused).
fn layout_names<T>(
    checkpoint: &Checkpoint<T>,
    config: &RunConfig,
    config_name: &str,
) -> anyhow::Result<(Vec<String>, Vec<String>)> {
    let obs_names = crate::env::obs_names(config);
    anyhow::ensure!(
        obs_names.len() == checkpoint.obs_dim,
        "unable to export: the checkpoint's policy takes {} observation entries, but \
         {config_name} describes {} (observation.kind and its options); pass the config \
         the policy was trained with (its run folder's config.toml)",
        checkpoint.obs_dim,
        obs_names.len()
    );
    let act_names = action_names(config);
    anyhow::ensure!(
        act_names.len() == checkpoint.act_dim,
        "unable to export: the checkpoint's policy gives {} action entries, but {config_name} \
         has {} (task.wheel_joints and task.arm_joints); pass the config the policy was \
         trained with",
        checkpoint.act_dim,
        act_names.len()
    );
    Ok((obs_names, act_names))
}

/// The normalizer's constants and nodes: `obs` centred, scaled and clipped
/// into `obs_normalized`; the action bounds' constants.
fn normalizer_graph<T>(checkpoint: &Checkpoint<T>) -> (Vec<TensorProto>, Vec<NodeProto>) {
    let d = checkpoint.obs_dim;
    let std: Vec<f32> = checkpoint
        .obs_var
        .iter()
        .map(|v| (v + VAR_EPS).sqrt() as f32)
        .collect();
    // The mean as two float32 terms (hi + lo = the float64 mean to ~1e-15):
    // an entry that hardly varies has a tiny std, and the mean's own float32
    // rounding divided by it would move the normalized value by up to 1e-3.
    let mean_hi: Vec<f32> = checkpoint.obs_mean.iter().map(|&m| m as f32).collect();
    let mean_lo: Vec<f32> = checkpoint
        .obs_mean
        .iter()
        .zip(&mean_hi)
        .map(|(&m, &hi)| (m - f64::from(hi)) as f32)
        .collect();
    let clip = checkpoint.obs_clip as f32;
    let init = vec![
        tensor("obs_mean_hi", &[d], mean_hi),
        tensor("obs_mean_lo", &[d], mean_lo),
        tensor("obs_std", &[d], std),
        tensor("obs_clip_low", &[], vec![-clip]),
        tensor("obs_clip_high", &[], vec![clip]),
        tensor("action_low", &[], vec![-1.0]),
        tensor("action_high", &[], vec![1.0]),
    ];
    let nodes = vec![
        node("Sub", &["obs", "obs_mean_hi"], "obs_centered_hi"),
        node("Sub", &["obs_centered_hi", "obs_mean_lo"], "obs_centered"),
        node("Div", &["obs_centered", "obs_std"], "obs_scaled"),
        node(
            "Clip",
            &["obs_scaled", "obs_clip_low", "obs_clip_high"],
            "obs_normalized",
        ),
    ];
    (init, nodes)
}

/// The actor's layers after `obs_normalized` (Gemm, tanh between them), then
/// the clamp into `action`.
fn actor_graph<T>(
    checkpoint: &Checkpoint<T>,
    init: &mut Vec<TensorProto>,
    nodes: &mut Vec<NodeProto>,
) {
    let layers = checkpoint.actor().layers();
    let mut x = "obs_normalized".to_string();
    for (i, l) in layers.iter().enumerate() {
        let (w, b) = (format!("actor_{i}_weight"), format!("actor_{i}_bias"));
        init.push(tensor(&w, &[l.inputs, l.outputs], l.weight.clone()));
        init.push(tensor(&b, &[l.outputs], l.bias.clone()));
        let y = format!("actor_{i}_linear");
        nodes.push(node("Gemm", &[&x, &w, &b], &y));
        x = if i + 1 < layers.len() {
            let h = format!("actor_{i}_tanh");
            nodes.push(node("Tanh", &[&y], &h));
            h
        } else {
            y
        };
    }
    nodes.push(node("Clip", &[&x, "action_low", "action_high"], "action"));
}

/// The model's metadata: the layouts, the action's scale, the network, the
/// config (its name and text) and how long it trained.
fn metadata<T>(
    checkpoint: &Checkpoint<T>,
    config: &RunConfig,
    config_name: &str,
    obs_names: &[String],
    act_names: &[String],
) -> anyhow::Result<[(&'static str, String); 7]> {
    let json = |v: serde_json::Value| v.to_string();
    Ok([
        ("rfsr.observation", json(serde_json::json!(obs_names))),
        ("rfsr.action", json(serde_json::json!(act_names))),
        (
            "rfsr.action_scale",
            json(serde_json::json!({
                "wheel_speed_rad_per_s": config.action.wheel_speed,
                "joint_speed_rad_per_s": config.action.joint_speed,
            })),
        ),
        ("rfsr.hidden", json(serde_json::json!(checkpoint.hidden))),
        ("rfsr.config", config_name.to_string()),
        (
            "rfsr.config_toml",
            config.to_toml().context("unable to serialize the config")?,
        ),
        (
            "rfsr.trained",
            format!(
                "{} updates, {} env steps",
                checkpoint.updates, checkpoint.env_steps
            ),
        ),
    ])
}

/// Writes [`policy_model`] to `path` (atomically: a failed write leaves what
/// was there).
pub fn write_policy<T>(
    checkpoint: &Checkpoint<T>,
    config: &RunConfig,
    config_name: &str,
    path: &Path,
) -> anyhow::Result<()> {
    let model = policy_model(checkpoint, config, config_name)?;
    crate::fsio::write_atomic(path, &prost::Message::encode_to_vec(&model))
        .with_context(|| format!("unable to write the ONNX model {}", path.display()))
}

#[cfg(test)]
mod tests {
    //! The graph's structure, read back. Its numbers are checked against
    //! onnxruntime by the Python package's tests (python/tests).
    use super::*;
    use crate::policy::{flat_parameters, Actor, NetworkSpec};
    use burn::prelude::*;

    fn checkpoint(config: &RunConfig) -> Checkpoint {
        let spec = NetworkSpec::of(config);
        let actor = Actor::new(&spec, &Device::flex());
        let d = spec.obs_dim;
        Checkpoint {
            obs_dim: d,
            act_dim: spec.act_dim,
            hidden: spec.hidden.clone(),
            actor: flat_parameters(&actor),
            critic: Vec::new(),
            obs_mean: vec![0.5; d],
            obs_var: vec![2.0; d],
            obs_count: 10.0,
            obs_clip: 10.0,
            updates: 3,
            env_steps: 24_576,
            train: None,
        }
    }

    #[test]
    fn the_model_reads_back_with_its_layout() {
        let config = RunConfig::paper();
        let c = checkpoint(&config);
        let bytes = prost::Message::encode_to_vec(&policy_model(&c, &config, "paper").unwrap());
        let m = <ModelProto as prost::Message>::decode(bytes.as_slice()).unwrap();
        assert_eq!(m.opset_import[0].version, OPSET);
        let g = m.graph.as_ref().unwrap();
        assert_eq!(g.input[0].name, "obs");
        assert_eq!(g.output[0].name, "action");
        let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(
            ops,
            [
                "Sub", "Sub", "Div", "Clip", "Gemm", "Tanh", "Gemm", "Tanh", "Gemm", "Tanh",
                "Gemm", "Clip"
            ]
        );
        // Every parameter of the actor but the log-std is in the graph.
        let params: usize = g
            .initializer
            .iter()
            .filter(|t| t.name.starts_with("actor_"))
            .map(|t| t.float_data.len())
            .sum();
        assert_eq!(params + c.act_dim, c.actor.len());
        let meta = |k: &str| {
            m.metadata_props
                .iter()
                .find(|e| e.key == k)
                .map(|e| e.value.clone())
                .unwrap()
        };
        let names: Vec<String> = serde_json::from_str(&meta("rfsr.observation")).unwrap();
        assert_eq!(names.len(), 20);
        assert_eq!(names[0], "base_qx");
        assert_eq!(names[4], "angle/shoulder_pan_joint");
        let actions: Vec<String> = serde_json::from_str(&meta("rfsr.action")).unwrap();
        assert_eq!(actions[0], "wheel/rw_x_joint");
        assert_eq!(actions.len(), 9);
    }

    #[test]
    fn a_config_that_does_not_describe_the_policy_is_refused() {
        let config = RunConfig::paper();
        let c = checkpoint(&config);
        let mut other = config.clone();
        other.observation.kind = crate::config::ObservationKind::Extended;
        let err = policy_model(&c, &other, "configs/x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("takes 20 observation entries")
                && err.contains("configs/x.toml describes 27"),
            "{err}"
        );
    }

    #[test]
    fn an_unwritable_path_is_named() {
        let config = RunConfig::paper();
        let c = checkpoint(&config);
        let path = Path::new("/nonexistent-folder/policy.onnx");
        let err = format!(
            "{:#}",
            write_policy(&c, &config, "paper", path).unwrap_err()
        );
        assert!(err.contains("/nonexistent-folder/policy.onnx"), "{err}");
    }
}
