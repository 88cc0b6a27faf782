//! A policy file as an ONNX model: input `obs` float32 `[N, obs_dim]`, output `action`
//! float32 `[N, act_dim]`, the deterministic policy with its normaliser in the graph —
//! what a robot's runtime (onnxruntime, TensorRT, …) loads with no project code.
//!
//! The graph is the formula of [`super::policy`]: the normaliser in float64, as the trainer
//! computes it (`Cast`, `Sub`, `Mul`, `Clip`, `Cast`), then one `Gemm` (weights in the file's
//! `[out, in]` layout, `transB = 1`) per layer with `Tanh` after every hidden one, then
//! `Clip` to [−1, 1]. ONNX IR 8, opset 17. The messages below are the subset of `onnx.proto`
//! the graph needs, with its field numbers, written through prost.

use super::policy::PolicyFile;

/// ONNX IR version written (onnx 1.10+, every current runtime).
const IR_VERSION: i64 = 8;
/// Default-domain operator set written.
const OPSET: i64 = 17;
/// `TensorProto.DataType.FLOAT`.
const FLOAT: i32 = 1;
/// `TensorProto.DataType.DOUBLE`.
const DOUBLE: i32 = 11;
/// `AttributeProto.AttributeType.INT`.
const ATTR_INT: i32 = 2;

#[derive(Clone, PartialEq, prost::Message)]
struct ModelProto {
    #[prost(int64, tag = "1")]
    ir_version: i64,
    #[prost(string, tag = "2")]
    producer_name: String,
    #[prost(string, tag = "3")]
    producer_version: String,
    #[prost(string, tag = "6")]
    doc_string: String,
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    opset_import: Vec<OperatorSetIdProto>,
    #[prost(message, repeated, tag = "14")]
    metadata_props: Vec<StringStringEntryProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    domain: String,
    #[prost(int64, tag = "2")]
    version: i64,
}

#[derive(Clone, PartialEq, prost::Message)]
struct StringStringEntryProto {
    #[prost(string, tag = "1")]
    key: String,
    #[prost(string, tag = "2")]
    value: String,
}

#[derive(Clone, PartialEq, prost::Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    name: String,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    output: Vec<ValueInfoProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    output: Vec<String>,
    #[prost(string, tag = "3")]
    name: String,
    #[prost(string, tag = "4")]
    op_type: String,
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<AttributeProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct AttributeProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(int64, tag = "3")]
    i: i64,
    #[prost(int32, tag = "20")]
    r#type: i32,
}

#[derive(Clone, PartialEq, prost::Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    data_type: i32,
    #[prost(string, tag = "8")]
    name: String,
    /// Little-endian element bytes.
    #[prost(bytes = "vec", tag = "9")]
    raw_data: Vec<u8>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct ValueInfoProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(message, optional, tag = "2")]
    r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct TypeProto {
    #[prost(message, optional, tag = "1")]
    tensor_type: Option<TensorTypeProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct TensorTypeProto {
    #[prost(int32, tag = "1")]
    elem_type: i32,
    #[prost(message, optional, tag = "2")]
    shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    dim: Vec<Dimension>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct Dimension {
    #[prost(int64, optional, tag = "1")]
    dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    dim_param: Option<String>,
}

/// A float32 or float64 initializer.
fn tensor(name: &str, dims: &[usize], data: Data) -> TensorProto {
    let (data_type, raw_data) = match data {
        Data::F32(v) => (FLOAT, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        Data::F64(v) => (DOUBLE, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
    };
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type,
        name: name.into(),
        raw_data,
    }
}

/// Element values of an initializer.
enum Data {
    F32(Vec<f32>),
    F64(Vec<f64>),
}

fn node(op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) -> NodeProto {
    NodeProto {
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        name: output.into(),
        op_type: op.into(),
        attribute,
    }
}

fn int_attr(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i,
        r#type: ATTR_INT,
    }
}

/// A float32 `[N, width]` graph input or output.
fn batch_value(name: &str, width: usize) -> ValueInfoProto {
    let dim = |v: Option<i64>, p: Option<&str>| Dimension {
        dim_value: v,
        dim_param: p.map(str::to_string),
    };
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto {
                    dim: vec![dim(None, Some("N")), dim(Some(width as i64), None)],
                }),
            }),
        }),
    }
}

/// The ONNX model of `file` (serialised `ModelProto`); the file's metadata strings
/// (`env_config`, `algorithm`, `env_steps`, …) become the model's `metadata_props`.
pub fn policy_to_onnx(file: &PolicyFile) -> candle_core::Result<Vec<u8>> {
    let net = &file.policy.net;
    let (obs_dim, act_dim) = (net.in_dim(), net.out_dim());
    let (mean, var) = file.obs_norm.effective();
    let scale: Vec<f64> = var
        .iter()
        .map(|v| 1.0 / (v + super::normalizer::NORM_EPS).sqrt())
        .collect();
    let clip = file.obs_norm.clip;
    let mut init = vec![
        tensor("obs_norm.mean", &[obs_dim], Data::F64(mean)),
        tensor("obs_norm.scale", &[obs_dim], Data::F64(scale)),
        tensor("obs_clip.min", &[], Data::F64(vec![-clip])),
        tensor("obs_clip.max", &[], Data::F64(vec![clip])),
        tensor("action.min", &[], Data::F32(vec![-1.0])),
        tensor("action.max", &[], Data::F32(vec![1.0])),
    ];
    let mut nodes = vec![
        node(
            "Cast",
            &["obs"],
            "obs_f64",
            vec![int_attr("to", DOUBLE as i64)],
        ),
        node("Sub", &["obs_f64", "obs_norm.mean"], "centred", vec![]),
        node("Mul", &["centred", "obs_norm.scale"], "scaled", vec![]),
        node(
            "Clip",
            &["scaled", "obs_clip.min", "obs_clip.max"],
            "clipped",
            vec![],
        ),
        node(
            "Cast",
            &["clipped"],
            "x0",
            vec![int_attr("to", FLOAT as i64)],
        ),
    ];
    let layers = net.layers();
    let last = layers.len() - 1;
    let mut h = "x0".to_string();
    for (i, l) in layers.iter().enumerate() {
        // The trainer keeps `[in, out]`; ONNX gets the file's `[out, in]` with transB.
        let w = l.w.as_tensor().t()?.contiguous()?;
        let (out, inp) = w.dims2()?;
        let (wn, bn) = (format!("policy.{i}.weight"), format!("policy.{i}.bias"));
        init.push(tensor(
            &wn,
            &[out, inp],
            Data::F32(w.flatten_all()?.to_vec1()?),
        ));
        init.push(tensor(&bn, &[out], Data::F32(l.b.as_tensor().to_vec1()?)));
        let z = if i == last {
            "mean".to_string()
        } else {
            format!("z{i}")
        };
        nodes.push(node(
            "Gemm",
            &[&h, &wn, &bn],
            &z,
            vec![int_attr("transB", 1)],
        ));
        h = if i == last {
            z
        } else {
            let a = format!("h{i}");
            nodes.push(node("Tanh", &[&z], &a, vec![]));
            a
        };
    }
    nodes.push(node(
        "Clip",
        &[&h, "action.min", "action.max"],
        "action",
        vec![],
    ));
    let mut metadata_props: Vec<StringStringEntryProto> = file
        .metadata
        .iter()
        .map(|(k, v)| StringStringEntryProto {
            key: k.clone(),
            value: v.clone(),
        })
        .collect();
    // Sorted, so that the same policy always gives the same bytes.
    metadata_props.sort_by(|a, b| a.key.cmp(&b.key));
    let model = ModelProto {
        ir_version: IR_VERSION,
        producer_name: "coalition".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "Coalition deterministic policy: obs [N, obs_dim] -> action [N, act_dim] in [-1, 1]; the observation normaliser is in the graph".into(),
        graph: Some(GraphProto {
            node: nodes,
            name: "coalition_policy".into(),
            initializer: init,
            input: vec![batch_value("obs", obs_dim)],
            output: vec![batch_value("action", act_dim)],
        }),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        metadata_props,
    };
    Ok(prost::Message::encode_to_vec(&model))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::normalizer::ObsNormalizer;
    use crate::rl::policy::Policy;
    use crate::rl::rng::Rng;
    use crate::sim::SimConfig;
    use prost::Message;

    fn file() -> PolicyFile {
        let policy = Policy::new(6, &[4, 3], 5, 0.0, &mut Rng::new(1)).unwrap();
        PolicyFile {
            policy,
            obs_norm: ObsNormalizer::new(6, 10.0),
            env: SimConfig::default(),
            metadata: [
                ("b".to_string(), "2".to_string()),
                ("a".to_string(), "1".to_string()),
            ]
            .into_iter()
            .collect(),
        }
    }

    #[test]
    fn the_model_decodes_to_the_policys_graph() {
        let bytes = policy_to_onnx(&file()).unwrap();
        let m = ModelProto::decode(bytes.as_slice()).unwrap();
        let g = m.graph.unwrap();
        let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(
            ops,
            [
                "Cast", "Sub", "Mul", "Clip", "Cast", "Gemm", "Tanh", "Gemm", "Tanh", "Gemm",
                "Clip"
            ]
        );
        let w0 = g
            .initializer
            .iter()
            .find(|t| t.name == "policy.0.weight")
            .unwrap();
        assert_eq!(
            (w0.dims.as_slice(), w0.raw_data.len()),
            (&[4i64, 6][..], 4 * 6 * 4)
        );
        assert_eq!(g.input[0].name, "obs");
        assert_eq!(g.output[0].name, "action");
        let keys: Vec<&str> = m.metadata_props.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(keys, ["a", "b"]);
    }

    #[test]
    fn the_same_policy_gives_the_same_bytes() {
        assert_eq!(
            policy_to_onnx(&file()).unwrap(),
            policy_to_onnx(&file()).unwrap()
        );
    }
}
