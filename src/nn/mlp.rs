//! A multi-layer perceptron (ReLU between layers) as a burn module, with export to and import
//! from PyTorch-layout named tensors (`PREFIX.i.weight` of shape (out, in)).

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::{Backend, Tensor};
use burn::tensor::activation::relu;

use super::{LayoutError, NamedTensor, to_vec};

/// Sizes of an MLP: input, hidden layers, output.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MlpConfig {
    /// Input size.
    pub input: usize,
    /// Hidden layer sizes.
    pub hidden: Vec<usize>,
    /// Output size.
    pub output: usize,
}

/// An MLP: `Linear -> ReLU -> ... -> Linear`.
#[derive(Module, Debug)]
pub struct Mlp<B: Backend> {
    layers: Vec<Linear<B>>,
}

impl MlpConfig {
    /// Builds the MLP with burn's default initialisation.
    pub fn init<B: Backend>(&self, device: &B::Device) -> Mlp<B> {
        let mut dims = vec![self.input];
        dims.extend(&self.hidden);
        dims.push(self.output);
        let layers = dims
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Mlp { layers }
    }
}

impl<B: Backend> Mlp<B> {
    /// Forward pass on a batch (rows are samples).
    pub fn forward(&self, x: Tensor<B, 2>) -> Tensor<B, 2> {
        let last = self.layers.len() - 1;
        let mut h = x;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(h);
            if i < last {
                h = relu(h);
            }
        }
        h
    }

    /// The layers, first to last.
    pub fn layers(&self) -> &[Linear<B>] {
        &self.layers
    }

    /// Polyak averaging of every parameter: `self <- (1 - tau) self + tau source`.
    pub fn polyak(self, source: &Mlp<B>, tau: f64) -> Self {
        let layers = self
            .layers
            .into_iter()
            .zip(&source.layers)
            .map(|(t, s)| {
                let w = t.weight.val().mul_scalar(1.0 - tau) + s.weight.val().mul_scalar(tau);
                let bias = match (t.bias, &s.bias) {
                    (Some(tb), Some(sb)) => Some(Param::from_tensor(
                        tb.val().mul_scalar(1.0 - tau) + sb.val().mul_scalar(tau),
                    )),
                    _ => None,
                };
                Linear {
                    weight: Param::from_tensor(w),
                    bias,
                }
            })
            .collect();
        Self { layers }
    }

    /// The weights as named tensors `PREFIX.i.weight` (out, in) and `PREFIX.i.bias`.
    pub fn export(&self, prefix: &str) -> Vec<NamedTensor> {
        self.layers
            .iter()
            .enumerate()
            .flat_map(|(i, l)| linear_export(l, &format!("{prefix}.{i}")))
            .collect()
    }

    /// Replaces the weights by `PREFIX.i.weight` / `PREFIX.i.bias` from `tensors`.
    pub fn import(
        self,
        prefix: &str,
        tensors: &[NamedTensor],
        device: &B::Device,
    ) -> Result<Self, LayoutError> {
        let layers = self
            .layers
            .into_iter()
            .enumerate()
            .map(|(i, l)| linear_import(l, &format!("{prefix}.{i}"), tensors, device))
            .collect::<Result<_, _>>()?;
        Ok(Self { layers })
    }
}

/// `NAME.weight` (out, in) and `NAME.bias` of a linear layer (burn stores (in, out)).
pub fn linear_export<B: Backend>(l: &Linear<B>, name: &str) -> Vec<NamedTensor> {
    let w = l.weight.val();
    let [d_in, d_out] = w.dims();
    let mut out = vec![NamedTensor {
        name: format!("{name}.weight"),
        shape: vec![d_out, d_in],
        data: to_vec(w.transpose()),
    }];
    if let Some(b) = &l.bias {
        out.push(NamedTensor {
            name: format!("{name}.bias"),
            shape: vec![d_out],
            data: to_vec(b.val()),
        });
    }
    out
}

/// A linear layer with `NAME.weight` (out, in) and `NAME.bias` from `tensors`.
pub fn linear_import<B: Backend>(
    l: Linear<B>,
    name: &str,
    tensors: &[NamedTensor],
    device: &B::Device,
) -> Result<Linear<B>, LayoutError> {
    let [d_in, d_out] = l.weight.val().dims();
    let find = |n: &str, shape: &[usize]| -> Result<&NamedTensor, LayoutError> {
        let t = tensors
            .iter()
            .find(|t| t.name == n)
            .ok_or_else(|| LayoutError::Missing { tensor: n.into() })?;
        if t.shape != shape {
            return Err(LayoutError::Shape {
                tensor: n.into(),
                got: t.shape.clone(),
                expected: format!("{shape:?}"),
            });
        }
        Ok(t)
    };
    let w = find(&format!("{name}.weight"), &[d_out, d_in])?;
    let weight: Tensor<B, 2> = super::tensor2::<B>(w.data.clone(), d_out, d_in, device).transpose();
    let bias = match l.bias {
        Some(_) => {
            let b = find(&format!("{name}.bias"), &[d_out])?;
            Some(Param::from_tensor(Tensor::<B, 1>::from_data(
                burn::prelude::TensorData::new(b.data.clone(), [d_out]),
                device,
            )))
        }
        None => None,
    };
    Ok(Linear {
        weight: Param::from_tensor(weight),
        bias,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{CpuBackend, tensor2};

    #[test]
    fn export_import_round_trip_gives_the_same_outputs() {
        let dev = Default::default();
        let cfg = MlpConfig {
            input: 3,
            hidden: vec![8, 8],
            output: 2,
        };
        // Initial weights come from burn's process-wide generator: hold it, so that a seeded
        // fit on another test thread does not see these draws among its own.
        let draws = crate::nn::seeded_fit::<CpuBackend>(&dev, 0);
        let a: Mlp<CpuBackend> = cfg.init(&dev);
        let b: Mlp<CpuBackend> = cfg.init(&dev);
        drop(draws);
        let exported = a.export("q");
        let b = b.import("q", &exported, &dev).expect("import");
        let x = tensor2::<CpuBackend>(vec![0.1, -0.2, 0.3, 1.0, 0.5, -1.5], 2, 3, &dev);
        // Same weights; the transposed storage may change the summation order in the last bit.
        for (u, v) in to_vec(a.forward(x.clone()))
            .iter()
            .zip(to_vec(b.forward(x)))
        {
            assert!((u - v).abs() < 1e-6, "{u} vs {v}");
        }
        assert_eq!(exported[0].shape, vec![8, 3], "PyTorch layout (out, in)");
    }
}
