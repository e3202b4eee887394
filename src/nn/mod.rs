//! The neural-network layer: burn modules for training (backend-generic; the default CPU
//! backend is burn's `Flex` with autodiff), plain f32 weights for inference, and safetensors
//! files carrying weights, config and library version.

pub mod infer;
pub(crate) mod mlp;
mod rows;
mod tensors;

pub use infer::{DenseLayer, DenseMlp, ShapeError};
pub use mlp::{Mlp, MlpConfig};
pub use rows::Rows;
pub use tensors::{LayoutError, NamedTensor, TensorFile, TensorFileError};

/// The inference backend of the default CPU build.
pub type CpuBackend = burn::backend::Flex;
/// The training backend of the default CPU build.
pub type TrainBackend = burn::backend::Autodiff<CpuBackend>;

use burn::prelude::{Backend, Tensor, TensorData};

/// Seeds burn's generator for a fit and holds it until the guard drops. burn draws initial
/// weights from one generator per backend and process, which `Backend::seed` resets, and it
/// draws them lazily, at a parameter's first use: two fits on two threads at once (tests run
/// on threads; a library user may too) would interleave their draws, and a seeded fit would
/// not repeat itself. Each fit holds the guard from its seed until it has trained, so fits in
/// one process draw as they would alone (a single-threaded run is unchanged).
pub fn seeded_fit<B: Backend>(device: &B::Device, seed: u64) -> std::sync::MutexGuard<'static, ()> {
    static DRAWS: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let guard = DRAWS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    B::seed(device, seed);
    guard
}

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

/// Sets flush-to-zero and denormals-are-zero on the calling thread (x86-64 SSE control
/// register). Long training runs leave Adam moments of parameters with zero gradient (dead
/// ReLU units) decaying into subnormal floats, whose arithmetic is many times slower; flushing
/// them to zero changes results only below 1e-38. Other CPUs: no-op.
pub fn flush_denormals_on_this_thread() {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: reads and writes the SSE control/status register of this thread only; the
        // bits set (FTZ 15, DAZ 6) do not unmask any floating-point exception.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= 0x8040;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack));
        }
    }
}
