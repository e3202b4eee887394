//! Batched MLP inference in plain f32 on the `gemm` crate (the GEMM kernels burn-flex uses),
//! for the planner's hot loop: one `x W + b` GEMM and an in-place ReLU per layer, no autodiff
//! graph, no allocation per layer beyond two reused buffers. Weights come from trained burn
//! modules through named tensors (`PREFIX.i.weight` (out, in), `PREFIX.i.bias`).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use super::{LayoutError, NamedTensor, Rows};

/// A batch whose buffer does not hold `rows x cols` values for the network it was given to:
/// returned instead of reading past the end of a buffer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what}: {got} values, expected {rows} rows x {cols} columns = {}", rows * cols)]
pub struct ShapeError {
    /// What was being computed.
    pub what: String,
    /// Values in the buffer.
    pub got: usize,
    /// Rows expected.
    pub rows: usize,
    /// Columns expected.
    pub cols: usize,
}

impl ShapeError {
    /// `Ok` when `buf` holds exactly `rows x cols` values.
    pub fn check(what: &str, buf: &[f32], rows: usize, cols: usize) -> Result<(), ShapeError> {
        if rows.checked_mul(cols) == Some(buf.len()) {
            Ok(())
        } else {
            Err(ShapeError {
                what: what.to_string(),
                got: buf.len(),
                rows,
                cols,
            })
        }
    }
}

/// One dense layer, weight stored (in, out) row-major for `x W`.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseLayer {
    /// Input size.
    pub inp: usize,
    /// Output size.
    pub out: usize,
    /// (in, out), row-major.
    pub weight: Vec<f32>,
    /// (out).
    pub bias: Vec<f32>,
}

/// An MLP with ReLU between layers and a linear output (its first `tanh_outputs` outputs
/// squashed by tanh).
#[derive(Debug, Clone, Default)]
pub struct DenseMlp {
    /// The layers in order.
    pub layers: Vec<DenseLayer>,
    /// The first this many outputs pass through tanh: a BC mean squashed into [-1, 1], as
    /// d3rlpy's deterministic policy has. 0: every output is linear.
    pub tanh_outputs: usize,
    /// When set, every forward pass adds its multiply-adds here (for FLOP counts).
    pub counter: Option<Arc<AtomicU64>>,
}

impl PartialEq for DenseMlp {
    fn eq(&self, other: &Self) -> bool {
        self.layers == other.layers && self.tanh_outputs == other.tanh_outputs
    }
}

/// Rows per parallel block: below this a second thread costs more than it saves.
const MIN_ROWS_PER_THREAD: usize = 64;

impl DenseMlp {
    /// Random weights (uniform in +-1/sqrt(in), as PyTorch's default), for benchmarks and tests.
    pub fn random(dims: &[usize], seed: u64) -> Self {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let layers = dims
            .windows(2)
            .map(|w| {
                let k = 1.0 / (w[0] as f32).sqrt();
                DenseLayer {
                    inp: w[0],
                    out: w[1],
                    weight: (0..w[0] * w[1]).map(|_| rng.random_range(-k..k)).collect(),
                    bias: (0..w[1]).map(|_| rng.random_range(-k..k)).collect(),
                }
            })
            .collect();
        Self {
            layers,
            tanh_outputs: 0,
            counter: None,
        }
    }

    /// From named tensors `PREFIX.i.weight` (out, in) / `PREFIX.i.bias`, i = 0.. while present.
    pub fn from_named(prefix: &str, tensors: &[NamedTensor]) -> Result<Self, LayoutError> {
        let mut layers = Vec::new();
        for i in 0.. {
            let Some(w) = tensors
                .iter()
                .find(|t| t.name == format!("{prefix}.{i}.weight"))
            else {
                break;
            };
            let b = tensors
                .iter()
                .find(|t| t.name == format!("{prefix}.{i}.bias"))
                .ok_or_else(|| LayoutError::Missing {
                    tensor: format!("{prefix}.{i}.bias"),
                })?;
            let [out, inp] = w.shape[..] else {
                return Err(LayoutError::Shape {
                    tensor: w.name.clone(),
                    got: w.shape.clone(),
                    expected: "2 dims".into(),
                });
            };
            if b.shape != [out] {
                return Err(LayoutError::Shape {
                    tensor: b.name.clone(),
                    got: b.shape.clone(),
                    expected: format!("[{out}]"),
                });
            }
            let mut weight = vec![0.0; inp * out];
            for o in 0..out {
                for j in 0..inp {
                    weight[j * out + o] = w.data[o * inp + j];
                }
            }
            layers.push(DenseLayer {
                inp,
                out,
                weight,
                bias: b.data.clone(),
            });
        }
        if layers.is_empty() {
            return Err(LayoutError::Missing {
                tensor: format!("{prefix}.0.weight"),
            });
        }
        let out = layers.last().map_or(0, |l| l.out);
        let tanh_outputs = match tensors
            .iter()
            .find(|t| t.name == format!("{prefix}.tanh_outputs"))
        {
            None => 0,
            Some(t) => match t.data[..] {
                [k] if k >= 0.0 && k.fract() == 0.0 && (k as usize) <= out => k as usize,
                _ => {
                    return Err(LayoutError::Shape {
                        tensor: t.name.clone(),
                        got: t.shape.clone(),
                        expected: format!("one whole number in [0, {out}] (it holds {:?})", t.data),
                    });
                }
            },
        };
        Ok(Self {
            layers,
            tanh_outputs,
            counter: None,
        })
    }

    /// The weights as named tensors `PREFIX.i.weight` (out, in) and `PREFIX.i.bias` (and
    /// `PREFIX.tanh_outputs` when outputs are squashed): the layout [`Self::from_named`] reads.
    pub fn to_named(&self, prefix: &str) -> Vec<NamedTensor> {
        let squash = (self.tanh_outputs > 0).then(|| NamedTensor {
            name: format!("{prefix}.tanh_outputs"),
            shape: vec![1],
            data: vec![self.tanh_outputs as f32],
        });
        self.layers
            .iter()
            .enumerate()
            .flat_map(|(i, l)| {
                let mut w = vec![0.0; l.inp * l.out];
                for j in 0..l.inp {
                    for o in 0..l.out {
                        w[o * l.inp + j] = l.weight[j * l.out + o];
                    }
                }
                [
                    NamedTensor {
                        name: format!("{prefix}.{i}.weight"),
                        shape: vec![l.out, l.inp],
                        data: w,
                    },
                    NamedTensor {
                        name: format!("{prefix}.{i}.bias"),
                        shape: vec![l.out],
                        data: l.bias.clone(),
                    },
                ]
            })
            .chain(squash)
            .collect()
    }

    /// Folds the standardisation `x_j <- (x_j - mean_k) / std_k` of the input columns
    /// `first..first + mean.len()` into the first layer, so that the network reads raw values.
    pub fn fold_input_standardization(&mut self, first: usize, mean: &[f64], std: &[f64]) {
        let l = &mut self.layers[0];
        for (k, (&m, &s)) in mean.iter().zip(std).enumerate() {
            let j = first + k;
            for o in 0..l.out {
                let w = l.weight[j * l.out + o] as f64 / s;
                l.weight[j * l.out + o] = w as f32;
                l.bias[o] = (l.bias[o] as f64 - w * m) as f32;
            }
        }
    }

    /// Multiplies the outputs by `scale` (folded into the last layer).
    pub fn scale_output(&mut self, scale: f32) {
        if let Some(l) = self.layers.last_mut() {
            l.weight.iter_mut().for_each(|w| *w *= scale);
            l.bias.iter_mut().for_each(|b| *b *= scale);
        }
    }

    /// Appends outputs that are constants, whatever the input: the last layer gets columns
    /// of zero weights with these biases (a fixed log sigma beside a fitted mean).
    pub fn append_constant_outputs(&mut self, values: &[f32]) {
        let Some(l) = self.layers.last_mut() else {
            return;
        };
        let out = l.out + values.len();
        let mut weight = Vec::with_capacity(l.inp * out);
        for row in l.weight.chunks(l.out.max(1)).take(l.inp) {
            weight.extend_from_slice(row);
            weight.extend(std::iter::repeat_n(0.0, values.len()));
        }
        l.weight = weight;
        l.bias.extend_from_slice(values);
        l.out = out;
    }

    /// Input size (0 without layers).
    pub fn input(&self) -> usize {
        self.layers.first().map_or(0, |l| l.inp)
    }

    /// Output size.
    pub fn output(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out)
    }

    /// Multiply-adds of one row's forward pass.
    pub fn macs_per_row(&self) -> usize {
        self.layers.iter().map(|l| l.inp * l.out).sum()
    }

    /// Forward pass of a batch on the calling thread. Its rows must have `input()` values and
    /// every layer must read what the one before it writes; anything else is a [`ShapeError`],
    /// checked before the (unsafe) GEMM runs.
    pub fn forward(&self, x: &Rows) -> Result<Rows, ShapeError> {
        x.expect_cols("MLP input", self.input())?;
        let out = self.forward_slice(x.as_slice(), x.rows())?;
        Rows::new("MLP output", out, x.rows(), self.output())
    }

    /// [`Self::forward`] on `n` rows of a bare buffer, its length checked here too.
    fn forward_slice(&self, x: &[f32], n: usize) -> Result<Vec<f32>, ShapeError> {
        let Some(first) = self.layers.first() else {
            return Err(ShapeError {
                what: "MLP without layers".into(),
                got: x.len(),
                rows: n,
                cols: 0,
            });
        };
        ShapeError::check("MLP input", x, n, first.inp)?;
        for (i, l) in self.layers.iter().enumerate() {
            let chained = i == 0 || self.layers[i - 1].out == l.inp;
            if !chained || l.weight.len() != l.inp * l.out || l.bias.len() != l.out {
                return Err(ShapeError {
                    what: format!("MLP layer {i} weights"),
                    got: l.weight.len(),
                    rows: if i == 0 {
                        l.inp
                    } else {
                        self.layers[i - 1].out
                    },
                    cols: l.out,
                });
            }
        }
        let out = self.output();
        if self.tanh_outputs > out {
            return Err(ShapeError {
                what: "MLP squashed outputs".into(),
                got: self.tanh_outputs,
                rows: 1,
                cols: out,
            });
        }
        if let Some(c) = &self.counter {
            c.fetch_add((n * self.macs_per_row()) as u64, Ordering::Relaxed);
        }
        let mut cur = x.to_vec();
        let mut next = Vec::new();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            next.clear();
            for _ in 0..n {
                next.extend_from_slice(&l.bias);
            }
            debug_assert!(cur.len() == n * l.inp && next.len() == n * l.out);
            // SAFETY: checked above: `cur` holds n x inp values (the input, then each layer's
            // output), `l.weight` inp x out and `next` n x out, all row-major with the strides
            // given; the three buffers do not overlap.
            unsafe {
                gemm::gemm(
                    n,
                    l.out,
                    l.inp,
                    next.as_mut_ptr(),
                    1,
                    l.out as isize,
                    true,
                    cur.as_ptr(),
                    1,
                    l.inp as isize,
                    l.weight.as_ptr(),
                    1,
                    l.out as isize,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                );
            }
            if i < last {
                next.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            std::mem::swap(&mut cur, &mut next);
        }
        if self.tanh_outputs > 0 {
            for row in cur.chunks_mut(out) {
                row[..self.tanh_outputs]
                    .iter_mut()
                    .for_each(|v| *v = v.tanh());
            }
        }
        Ok(cur)
    }

    /// Forward pass with the rows split over the current rayon pool when `parallel` and there
    /// are enough rows.
    pub fn forward_par(&self, x: &Rows, parallel: bool) -> Result<Rows, ShapeError> {
        let (threads, n) = (rayon::current_num_threads(), x.rows());
        if !parallel || threads < 2 || n < 2 * MIN_ROWS_PER_THREAD {
            return self.forward(x);
        }
        let inp = self.input();
        x.expect_cols("MLP input", inp)?;
        let rows = n.div_ceil(threads);
        let parts: Vec<Vec<f32>> = x
            .as_slice()
            .par_chunks(rows * inp.max(1))
            .map(|c| self.forward_slice(c, c.len() / inp.max(1)))
            .collect::<Result<_, _>>()?;
        Rows::new("MLP output", parts.concat(), n, self.output())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` rows of `x` (its length a multiple of n).
    fn b(x: &[f32], n: usize) -> Rows {
        Rows::new("test input", x.to_vec(), n, x.len() / n.max(1)).expect("test rows")
    }

    #[test]
    fn squashed_outputs_pass_through_tanh_and_round_trip() {
        let mut m = DenseMlp::random(&[2, 8, 3], 5);
        let x = [4.0f32, -3.0, 0.1, 0.2];
        let raw = m.forward(&b(&x, 2)).expect("forward").into_vec();
        m.tanh_outputs = 2;
        let sq = m.forward(&b(&x, 2)).expect("forward").into_vec();
        for r in 0..2 {
            for j in 0..3 {
                let want = if j < 2 {
                    raw[r * 3 + j].tanh()
                } else {
                    raw[r * 3 + j]
                };
                assert_eq!(sq[r * 3 + j], want);
            }
        }
        let back = DenseMlp::from_named("p", &m.to_named("p")).expect("reads back");
        assert_eq!(back, m);
        // More squashed outputs than outputs is an error, in the file and in the net.
        let mut named = m.to_named("p");
        named.last_mut().expect("tensor").data = vec![4.0];
        assert!(DenseMlp::from_named("p", &named).is_err());
        m.tanh_outputs = 4;
        assert!(m.forward(&b(&x, 2)).is_err());
    }

    #[test]
    fn constant_outputs_ignore_the_input_and_keep_the_rest() {
        let mut m = DenseMlp::random(&[3, 5, 2], 4);
        let x = [0.3f32, -1.2, 2.0, 1.0, 0.5, -0.7];
        let before = m.forward(&b(&x, 2)).expect("forward").into_vec();
        m.append_constant_outputs(&[-1.5, 0.25]);
        assert_eq!((m.output(), m.layers[1].weight.len()), (4, 5 * 4));
        let after = m.forward(&b(&x, 2)).expect("forward").into_vec();
        for r in 0..2 {
            assert_eq!(after[r * 4..r * 4 + 2], before[r * 2..r * 2 + 2]);
            assert_eq!(after[r * 4 + 2..r * 4 + 4], [-1.5, 0.25]);
        }
    }
    use crate::nn::{CpuBackend, MlpConfig, tensor2, to_vec};

    #[test]
    fn named_round_trip_and_folded_standardisation() {
        let m = DenseMlp::random(&[3, 8, 2], 7);
        assert_eq!(
            DenseMlp::from_named("p", &m.to_named("p")).expect("named"),
            m
        );
        let (mean, std) = ([0.5, -2.0], [2.0, 0.25]);
        let mut folded = m.clone();
        folded.fold_input_standardization(1, &mean, &std);
        folded.scale_output(3.0);
        let raw = [0.3f32, 1.5, -1.0];
        let standardized = [
            0.3,
            ((1.5 - 0.5) / 2.0) as f32,
            ((-1.0 + 2.0) / 0.25) as f32,
        ];
        let (a, b) = (
            folded.forward(&b(&raw, 1)).expect("shape").into_vec(),
            m.forward(&b(&standardized, 1)).expect("shape").into_vec(),
        );
        for (u, v) in a.iter().zip(&b) {
            assert!((u - 3.0 * v).abs() < 1e-4, "{u} vs 3 x {v}");
        }
    }

    #[test]
    fn gemm_forward_matches_burns_forward() {
        let dev = Default::default();
        // Hold burn's process-wide generator while the weights are drawn (at their first use,
        // the export), so that a seeded fit on another test thread is not disturbed.
        let draws = crate::nn::seeded_fit::<CpuBackend>(&dev, 0);
        let mlp = MlpConfig {
            input: 11,
            hidden: vec![256, 256],
            output: 7,
        }
        .init::<CpuBackend>(&dev);
        let infer = DenseMlp::from_named("net", &mlp.export("net")).expect("weights");
        drop(draws);
        let n = 37;
        let x: Vec<f32> = (0..n * 11)
            .map(|i| ((i * 7919) % 113) as f32 / 50.0 - 1.0)
            .collect();
        let want = to_vec(mlp.forward(tensor2::<CpuBackend>(x.clone(), n, 11, &dev)));
        let got = infer.forward(&b(&x, n)).expect("shape").into_vec();
        assert_eq!(got.len(), want.len());
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        let x2: Vec<f32> = x.iter().cycle().take(300 * 11).copied().collect();
        let par = pool.install(|| infer.forward_par(&b(&x2, 300), true));
        assert_eq!(par, infer.forward(&b(&x2, 300)));
    }

    /// Regression: a buffer shorter than n x input (MBOP with `stop_at_termination = false`
    /// handed the BC an empty observation block) went straight into an unchecked GEMM. Such a
    /// batch cannot be built now; rows of the wrong width are refused.
    #[test]
    fn forward_refuses_rows_of_the_wrong_width() {
        let m = DenseMlp::random(&[4, 8, 2], 1);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        for (cols, n) in [(0, 3), (3, 3), (5, 300)] {
            let x = Rows::zeros(n, cols);
            let e = m.forward(&x).expect_err("wrong width");
            assert_eq!((e.rows, e.cols), (n, 4), "{e}");
            assert!(pool.install(|| m.forward_par(&x, true)).is_err());
        }
        assert!(Rows::new("x", vec![0.5; 4 * 300 + 1], 300, 4).is_err());
        let out = m.forward(&Rows::zeros(2, 4)).expect("ok");
        assert_eq!((out.rows(), out.cols()), (2, 2));
        let empty = m.forward(&Rows::zeros(0, 4)).expect("no rows");
        assert!(empty.is_empty());
        let mut broken = m.clone();
        broken.layers[1].inp = 7;
        assert!(
            broken.forward(&Rows::zeros(1, 4)).is_err(),
            "layers that do not chain"
        );
        assert!(DenseMlp::default().forward(&Rows::zeros(0, 0)).is_err());
    }
}
