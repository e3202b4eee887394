//! The neural-network layer: burn modules for training (backend-generic; the default CPU
//! backend is burn's `Flex` with autodiff), plain f32 weights for inference, and safetensors
//! files carrying weights, config and library version.

pub mod infer;
pub(crate) mod mlp;
mod tensors;

pub use infer::{DenseLayer, DenseMlp};
pub use mlp::{Mlp, MlpConfig};
pub use tensors::{NamedTensor, TensorFile, TensorFileError};

/// The inference backend of the default CPU build.
pub type CpuBackend = burn::backend::Flex;
/// The training backend of the default CPU build.
pub type TrainBackend = burn::backend::Autodiff<CpuBackend>;

use burn::prelude::{Backend, Tensor, TensorData};

/// A rows x cols tensor from row-major values.
pub fn tensor2<B: Backend>(
    values: Vec<f32>,
    rows: usize,
    cols: usize,
    device: &B::Device,
) -> Tensor<B, 2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// The values of a tensor, row-major.
pub fn to_vec<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    // A float tensor of our backends always converts to f32.
    t.into_data()
        .convert::<f32>()
        .into_vec::<f32>()
        .unwrap_or_default()
}
