//! Deterministic MLP policies from ONNX files (as `../shared/data` ships them: `obs` (batch,
//! obs_dim) -> `action` (batch, act_dim) = `tanh(mu)`), read without an ONNX runtime: the
//! protobuf is decoded by `prost` into the subset of the ONNX schema below, and the graph must
//! be a chain `Linear (Relu Linear)* [Tanh]`, where Linear is `Gemm` (transA = 0) or `MatMul`
//! followed by `Add`. Any other operator is refused with its name: such files need a full
//! runtime (tract-onnx 0.21 was tried: it took over 10 minutes to build on the 2-core machine).

use std::path::Path;

use super::Policy;
use crate::nn::{DenseMlp, NamedTensor, TensorFileError};

/// The ONNX messages read (field numbers of onnx.proto3; other fields are skipped).
mod schema {
    /// `ModelProto`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Model {
        /// `graph`.
        #[prost(message, optional, tag = "7")]
        pub graph: Option<Graph>,
    }

    /// `GraphProto`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Graph {
        /// `node`.
        #[prost(message, repeated, tag = "1")]
        pub node: Vec<Node>,
        /// `initializer`.
        #[prost(message, repeated, tag = "5")]
        pub initializer: Vec<TensorProto>,
        /// `input`.
        #[prost(message, repeated, tag = "11")]
        pub input: Vec<ValueInfo>,
        /// `output`.
        #[prost(message, repeated, tag = "12")]
        pub output: Vec<ValueInfo>,
    }

    /// `NodeProto`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Node {
        /// `input`.
        #[prost(string, repeated, tag = "1")]
        pub input: Vec<String>,
        /// `output`.
        #[prost(string, repeated, tag = "2")]
        pub output: Vec<String>,
        /// `op_type`.
        #[prost(string, tag = "4")]
        pub op_type: String,
        /// `attribute`.
        #[prost(message, repeated, tag = "5")]
        pub attribute: Vec<Attribute>,
    }

    /// `AttributeProto` (scalars only).
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Attribute {
        /// `name`.
        #[prost(string, tag = "1")]
        pub name: String,
        /// `f`.
        #[prost(float, tag = "2")]
        pub f: f32,
        /// `i`.
        #[prost(int64, tag = "3")]
        pub i: i64,
    }

    /// `TensorProto`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TensorProto {
        /// `dims`.
        #[prost(int64, repeated, tag = "1")]
        pub dims: Vec<i64>,
        /// `data_type` (1 = float).
        #[prost(int32, tag = "2")]
        pub data_type: i32,
        /// `float_data`.
        #[prost(float, repeated, tag = "4")]
        pub float_data: Vec<f32>,
        /// `name`.
        #[prost(string, tag = "8")]
        pub name: String,
        /// `raw_data` (little-endian).
        #[prost(bytes = "vec", tag = "9")]
        pub raw_data: Vec<u8>,
        /// `data_location` (1 = external file, not supported).
        #[prost(int32, tag = "14")]
        pub data_location: i32,
    }

    /// `ValueInfoProto` (name only).
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ValueInfo {
        /// `name`.
        #[prost(string, tag = "1")]
        pub name: String,
    }
}

/// A deterministic MLP policy: `a = [tanh](net(obs))`.
#[derive(Debug, Clone, PartialEq)]
pub struct MlpPolicy {
    /// The layers (ReLU between them).
    pub net: DenseMlp,
    /// Whether the output goes through tanh.
    pub tanh_output: bool,
}

impl MlpPolicy {
    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.net.input()
    }

    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.net.output()
    }

    /// One action a row of observations.
    pub fn actions(&self, obs: &crate::nn::Rows) -> Result<crate::nn::Rows, crate::nn::ShapeError> {
        let mut a = self.net.forward(obs)?;
        if self.tanh_output {
            a.as_mut_slice().iter_mut().for_each(|v| *v = v.tanh());
        }
        Ok(a)
    }

    /// Reads an ONNX file (see the module docs for what it may hold).
    pub fn from_onnx(path: &Path) -> Result<Self, TensorFileError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| TensorFileError::Io {
            file: file.clone(),
            detail: e.to_string(),
        })?;
        Self::from_onnx_bytes(&bytes).map_err(|detail| TensorFileError::Layout { file, detail })
    }

    /// [`Self::from_onnx`] of a file's bytes; the error says what is wrong in it.
    fn from_onnx_bytes(bytes: &[u8]) -> Result<Self, String> {
        use prost::Message;
        let model = schema::Model::decode(bytes)
            .map_err(|e| format!("not an ONNX model (protobuf: {e})"))?;
        let g = model
            .graph
            .ok_or_else(|| "the ONNX model has no graph".to_string())?;
        let inputs: Vec<&schema::ValueInfo> = g
            .input
            .iter()
            .filter(|i| initializer(&g, &i.name).is_none())
            .collect();
        let [input] = inputs[..] else {
            return Err(format!(
                "expected one graph input (the observation), found {}",
                inputs.len()
            ));
        };
        // Walk the chain from the input, collecting (weight (out, in), bias) layers.
        let mut chain = Chain::default();
        let mut current = input.name.clone();
        for n in &g.node {
            if n.input.first() != Some(&current) {
                return Err(format!(
                    "node {} does not continue the chain from '{current}' (only MLP chains \
                     are supported)",
                    n.op_type
                ));
            }
            chain.push(&g, n)?;
            current = n.output.first().cloned().unwrap_or_default();
        }
        let (named, tanh_output) = chain.finish()?;
        let net = DenseMlp::from_named("p", &named).map_err(|e| e.to_string())?;
        for w in net.layers.windows(2) {
            if w[0].out != w[1].inp {
                return Err(format!(
                    "layer sizes do not chain ({} -> {})",
                    w[0].out, w[1].inp
                ));
            }
        }
        Ok(Self { net, tanh_output })
    }
}

/// The graph's initializer of this name.
fn initializer<'a>(g: &'a schema::Graph, name: &str) -> Option<&'a schema::TensorProto> {
    g.initializer.iter().find(|t| t.name == name)
}

/// An embedded float32 initializer's dims and values.
fn tensor_values(t: &schema::TensorProto) -> Result<(Vec<usize>, Vec<f32>), String> {
    if t.data_type != 1 || t.data_location == 1 {
        return Err(format!(
            "initializer '{}' is not an embedded float32 tensor (data_type {})",
            t.name, t.data_type
        ));
    }
    let dims: Vec<usize> = t.dims.iter().map(|&d| d.max(0) as usize).collect();
    let data: Vec<f32> = if t.raw_data.is_empty() {
        t.float_data.clone()
    } else {
        t.raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    if data.len() != dims.iter().product::<usize>() {
        return Err(format!(
            "initializer '{}' has {} values for dims {dims:?}",
            t.name,
            data.len()
        ));
    }
    Ok((dims, data))
}

/// A node's numeric attribute (`trans*` are integers, the others floats), or `default`.
fn attr(n: &schema::Node, name: &str, default: f64) -> f64 {
    n.attribute
        .iter()
        .find(|a| a.name == name)
        .map_or(default, |a| {
            if a.name.starts_with("trans") {
                a.i as f64
            } else {
                a.f as f64
            }
        })
}

/// An MLP chain as its nodes are read: linear layers (out, in, weight (out, in), bias), whether
/// a Relu follows each, a MatMul waiting for its Add, and a final Tanh.
#[derive(Default)]
struct Chain {
    layers: Vec<(usize, usize, Vec<f32>, Vec<f32>)>,
    relu_after: Vec<bool>,
    pending_matmul: Option<(usize, usize, Vec<f32>)>,
    tanh_output: bool,
}

impl Chain {
    /// Adds node `n` of graph `g` to the chain.
    fn push(&mut self, g: &schema::Graph, n: &schema::Node) -> Result<(), String> {
        if self.tanh_output {
            return Err(format!(
                "{} after the final Tanh is not supported",
                n.op_type
            ));
        }
        let weight = |name: &str| -> Result<(Vec<usize>, Vec<f32>), String> {
            tensor_values(
                initializer(g, name)
                    .ok_or_else(|| format!("{} input '{name}' is not an initializer", n.op_type))?,
            )
        };
        match n.op_type.as_str() {
            "Gemm" => {
                if attr(n, "transA", 0.0) != 0.0 {
                    return Err("Gemm with transA = 1 is not supported".into());
                }
                let (alpha, beta) = (attr(n, "alpha", 1.0) as f32, attr(n, "beta", 1.0) as f32);
                let (dims, w) = weight(&n.input[1])?;
                let [r, c] = dims[..] else {
                    return Err(format!("Gemm weight of dims {dims:?}"));
                };
                // (out, in) layout, as the named tensors use.
                let (out, inp, w) = if attr(n, "transB", 0.0) != 0.0 {
                    (r, c, w)
                } else {
                    (c, r, transpose(&w, r, c))
                };
                let mut b = match n.input.get(2) {
                    Some(name) => weight(name)?.1,
                    None => vec![0.0; out],
                };
                if b.len() != out {
                    return Err(format!("Gemm bias of {} values for {out} outputs", b.len()));
                }
                b.iter_mut().for_each(|v| *v *= beta);
                self.layers
                    .push((out, inp, w.iter().map(|v| v * alpha).collect(), b));
                self.relu_after.push(false);
            }
            "MatMul" => {
                let (dims, w) = weight(&n.input[1])?;
                let [inp, out] = dims[..] else {
                    return Err(format!("MatMul weight of dims {dims:?}"));
                };
                self.pending_matmul = Some((out, inp, transpose(&w, inp, out)));
            }
            "Add" => {
                let (out, inp, w) = self
                    .pending_matmul
                    .take()
                    .ok_or_else(|| "Add not after a MatMul".to_string())?;
                let b = weight(&n.input[1])?.1;
                if b.len() != out {
                    return Err(format!("Add of {} values after {out} outputs", b.len()));
                }
                self.layers.push((out, inp, w, b));
                self.relu_after.push(false);
            }
            "Relu" => match self.relu_after.last_mut() {
                Some(r) if !*r && self.pending_matmul.is_none() => *r = true,
                _ => return Err("Relu not after a linear layer".into()),
            },
            "Tanh" => self.tanh_output = true,
            op => {
                return Err(format!(
                    "ONNX operator '{op}' is not supported (MLP chains of Gemm, \
                     MatMul + Add, Relu and a final Tanh are)"
                ));
            }
        }
        Ok(())
    }

    /// The chain's layers as named tensors (`p.<i>.weight`, `p.<i>.bias`), and whether it ends
    /// in a Tanh; refused unless it is Linear (Relu Linear)* [Tanh].
    fn finish(mut self) -> Result<(Vec<NamedTensor>, bool), String> {
        if let Some((out, inp, w)) = self.pending_matmul.take() {
            self.layers.push((out, inp, w, vec![0.0; out]));
            self.relu_after.push(false);
        }
        let last = self.layers.len().saturating_sub(1);
        if self.layers.is_empty()
            || self.relu_after[last]
            || self.relu_after[..last].iter().any(|r| !r)
        {
            return Err(
                "expected Linear (Relu Linear)* [Tanh]; the graph's activations do not \
                 follow that pattern"
                    .into(),
            );
        }
        let named = self
            .layers
            .into_iter()
            .enumerate()
            .flat_map(|(i, (out, inp, w, b))| {
                [
                    NamedTensor {
                        name: format!("p.{i}.weight"),
                        shape: vec![out, inp],
                        data: w,
                    },
                    NamedTensor {
                        name: format!("p.{i}.bias"),
                        shape: vec![out],
                        data: b,
                    },
                ]
            })
            .collect();
        Ok((named, self.tanh_output))
    }
}

fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; w.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

impl Policy for MlpPolicy {
    fn act(&mut self, obs: &[f64]) -> Result<Vec<f64>, crate::nn::ShapeError> {
        let o: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let a = self.actions(&crate::nn::Rows::one(o))?;
        Ok(a.into_vec().into_iter().map(f64::from).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::schema::*;
    use super::*;
    use prost::Message;

    fn tensor(name: &str, dims: &[i64], data: &[f32]) -> TensorProto {
        TensorProto {
            dims: dims.to_vec(),
            data_type: 1,
            float_data: vec![],
            name: name.into(),
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            data_location: 0,
        }
    }

    fn node(op: &str, input: &[&str], output: &str, attrs: &[(&str, i64)]) -> Node {
        Node {
            input: input.iter().map(|s| s.to_string()).collect(),
            output: vec![output.into()],
            op_type: op.into(),
            attribute: attrs
                .iter()
                .map(|(n, i)| Attribute {
                    name: n.to_string(),
                    f: 0.0,
                    i: *i,
                })
                .collect(),
        }
    }

    fn write(dir: &Path, nodes: Vec<Node>) -> std::path::PathBuf {
        // 2 -> 3 (Gemm, transB) -> Relu -> 1 (MatMul + Add) -> Tanh
        let g = Graph {
            node: nodes,
            initializer: vec![
                tensor("w0", &[3, 2], &[1.0, 0.0, 0.0, 1.0, 1.0, -1.0]),
                tensor("b0", &[3], &[0.0, 0.5, -0.5]),
                tensor("w1", &[3, 1], &[1.0, 2.0, 3.0]),
                tensor("b1", &[1], &[0.1]),
            ],
            input: vec![ValueInfo { name: "obs".into() }],
            output: vec![ValueInfo {
                name: "action".into(),
            }],
        };
        let p = dir.join("m.onnx");
        std::fs::write(&p, Model { graph: Some(g) }.encode_to_vec()).expect("write");
        p
    }

    #[test]
    fn onnx_mlp_chains_compute_what_the_graph_says() {
        let d = tempfile::tempdir().expect("tmp");
        let p = write(
            d.path(),
            vec![
                node("Gemm", &["obs", "w0", "b0"], "h", &[("transB", 1)]),
                node("Relu", &["h"], "r", &[]),
                node("MatMul", &["r", "w1"], "m", &[]),
                node("Add", &["m", "b1"], "y", &[]),
                node("Tanh", &["y"], "action", &[]),
            ],
        );
        let m = MlpPolicy::from_onnx(&p).expect("reads");
        let x = [0.3f32, -0.2];
        let h = [0.3f32, -0.2 + 0.5, (0.3f32 + 0.2 - 0.5).max(0.0)];
        let want = (h[0].max(0.0) + 2.0 * h[1].max(0.0) + 3.0 * h[2] + 0.1).tanh();
        assert!(
            (m.actions(&crate::nn::Rows::one(x.to_vec()))
                .expect("shape")
                .as_slice()[0]
                - want)
                .abs()
                < 1e-6
        );
        let p = write(
            d.path(),
            vec![
                node("Gemm", &["obs", "w0", "b0"], "h", &[("transB", 1)]),
                node("Sigmoid", &["h"], "action", &[]),
            ],
        );
        let e = MlpPolicy::from_onnx(&p)
            .expect_err("unsupported")
            .to_string();
        assert!(e.contains("m.onnx") && e.contains("Sigmoid"), "{e}");
        std::fs::write(&p, b"\xff\xff\xff junk").expect("write");
        assert!(
            MlpPolicy::from_onnx(&p)
                .expect_err("junk")
                .to_string()
                .contains("m.onnx")
        );
    }
}
