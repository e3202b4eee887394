//! Hand-written backward passes of SAC's networks, on the backend without autodiff.
//!
//! burn's autodiff keeps its graphs behind locks that two threads contend for: an MLP's forward
//! and backward ran 30% slower on each of two threads than alone here, which took most of the
//! gain of a two-thread update. SAC's networks are small and fixed (ReLU stacks, the
//! tanh-Gaussian head), so their gradients are written out here once; burn's Adam then applies
//! them by parameter id, and a test checks them against burn's autodiff.

use burn::module::ParamId;
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::prelude::{Backend, Tensor};
use burn::tensor::activation::relu;

use super::networks::{ActorNet, squashed_gaussian};

/// The inputs of each layer of a ReLU stack (what the weight gradients need); the input of a
/// hidden layer is the previous layer's ReLU output, whose sign also masks the gradient.
pub(super) struct StackTape<B: Backend> {
    inputs: Vec<Tensor<B, 2>>,
}

impl<B: Backend> StackTape<B> {
    /// The tape of rows `lo..hi` of the batch.
    fn rows(&self, lo: usize, hi: usize) -> Self {
        Self {
            inputs: self.inputs.iter().map(|x| rows(x, lo, hi)).collect(),
        }
    }
}

fn rows<B: Backend>(x: &Tensor<B, 2>, lo: usize, hi: usize) -> Tensor<B, 2> {
    let cols = x.dims()[1];
    x.clone().slice([lo..hi, 0..cols])
}

/// `x -> L_1 -> ReLU -> ... -> L_k`, ReLU after every layer but the last unless `relu_last`.
pub(super) fn stack_forward<B: Backend>(
    layers: &[Linear<B>],
    x: Tensor<B, 2>,
    relu_last: bool,
) -> (Tensor<B, 2>, StackTape<B>) {
    let mut inputs = Vec::with_capacity(layers.len());
    let mut h = x;
    for (i, l) in layers.iter().enumerate() {
        inputs.push(h.clone());
        h = l.forward(h);
        if relu_last || i + 1 < layers.len() {
            h = relu(h);
        }
    }
    (h, StackTape { inputs })
}

/// Gradient wrt the stack's pre-activation outputs `g` (rows x out of the last layer) back
/// through the stack. Registers dW, db of every layer in `grads` when given; returns the
/// gradient wrt the stack's input when `want_input`.
pub(super) fn stack_backward<B: Backend>(
    layers: &[Linear<B>],
    tape: &StackTape<B>,
    mut g: Tensor<B, 2>,
    mut grads: Option<&mut GradientsParams>,
    want_input: bool,
) -> Option<Tensor<B, 2>> {
    for i in (0..layers.len()).rev() {
        let x = &tape.inputs[i];
        if let Some(gp) = grads.as_deref_mut() {
            register_linear(gp, &layers[i], x.clone(), g.clone());
        }
        if i == 0 && !want_input {
            return None;
        }
        let dx = g.matmul(layers[i].weight.val().transpose());
        if i == 0 {
            return Some(dx);
        }
        // x = ReLU(z) of the layer below: the gradient passes where x > 0.
        g = dx.mask_fill(x.clone().lower_equal_elem(0.0), 0.0);
    }
    None
}

/// dW = x^T g (burn stores W as in x out) and db = column sums of g.
fn register_linear<B: Backend>(
    grads: &mut GradientsParams,
    l: &Linear<B>,
    x: Tensor<B, 2>,
    g: Tensor<B, 2>,
) {
    let out = g.dims()[1];
    if let Some(b) = &l.bias {
        grads.register::<B, 1>(b.id, g.clone().sum_dim(0).reshape([out]));
    }
    grads.register::<B, 2>(l.weight.id, x.transpose().matmul(g));
}

/// What the actor's backward needs from a sampling forward pass.
pub(super) struct ActorTape<B: Backend> {
    trunk: StackTape<B>,
    /// The trunk's output (input of both heads).
    h: Tensor<B, 2>,
    /// log-std before clipping.
    ls_raw: Tensor<B, 2>,
    /// std = exp(clipped log-std).
    std: Tensor<B, 2>,
    eps: Tensor<B, 2>,
    /// tanh(u).
    pi: Tensor<B, 2>,
}

impl<B: Backend> ActorTape<B> {
    /// The tape of rows `lo..hi` of the batch.
    pub(super) fn rows(&self, lo: usize, hi: usize) -> Self {
        Self {
            trunk: self.trunk.rows(lo, hi),
            h: rows(&self.h, lo, hi),
            ls_raw: rows(&self.ls_raw, lo, hi),
            std: rows(&self.std, lo, hi),
            eps: rows(&self.eps, lo, hi),
            pi: rows(&self.pi, lo, hi),
        }
    }
}

impl<B: Backend> ActorNet<B> {
    /// Adds the gradients of `other` into `total`, for every weight and bias of the actor.
    pub(super) fn sum_gradients(&self, total: &mut GradientsParams, mut other: GradientsParams) {
        for l in self.hidden.iter().chain([&self.mean, &self.log_std]) {
            sum_into::<B, 2>(total, &mut other, l.weight.id);
            if let Some(b) = &l.bias {
                sum_into::<B, 1>(total, &mut other, b.id);
            }
        }
    }

    /// [`ActorNet::sample`] keeping what [`ActorNet::backward`] needs.
    pub(super) fn sample_taped(
        &self,
        obs: Tensor<B, 2>,
        eps: Tensor<B, 2>,
        log_std_range: (f64, f64),
    ) -> (Tensor<B, 2>, Tensor<B, 2>, ActorTape<B>) {
        let (h, trunk) = stack_forward(&self.hidden, obs, true);
        let mu = self.mean.forward(h.clone());
        let ls_raw = self.log_std.forward(h.clone());
        let ls = ls_raw.clone().clamp(log_std_range.0, log_std_range.1);
        let (pi, logp, std) = squashed_gaussian(mu, ls, eps.clone());
        let tape = ActorTape {
            trunk,
            h,
            ls_raw,
            std,
            eps,
            pi: pi.clone(),
        };
        (pi, logp, tape)
    }

    /// Registers in `grads` the gradient of `sum(d_pi * pi) + logp_weight * sum(logp)` in the
    /// actor's weights, for the sample of `tape` (reparameterised: the noise is fixed).
    pub(super) fn backward(
        &self,
        tape: ActorTape<B>,
        d_pi: Tensor<B, 2>,
        logp_weight: f64,
        log_std_range: (f64, f64),
        grads: &mut GradientsParams,
    ) {
        let ActorTape {
            trunk,
            h,
            ls_raw,
            std,
            eps,
            pi,
        } = tape;
        // d pi/du = 1 - pi^2; d logp/du = -d log(1 - tanh(u)^2)/du = 2 tanh(u).
        let one_minus_sq = pi.clone().powf_scalar(2.0).neg().add_scalar(1.0);
        let du = d_pi * one_minus_sq + pi.mul_scalar(2.0 * logp_weight);
        // u = mu + std eps; logp has -log std; the clip passes gradient inside its range.
        let dls = (du.clone() * std * eps).sub_scalar(logp_weight);
        let (lo, hi) = log_std_range;
        let outside = ls_raw
            .clone()
            .lower_elem(lo)
            .bool_or(ls_raw.greater_elem(hi));
        let dls = dls.mask_fill(outside, 0.0);
        register_linear(grads, &self.mean, h.clone(), du.clone());
        register_linear(grads, &self.log_std, h.clone(), dls.clone());
        let dh = du.matmul(self.mean.weight.val().transpose())
            + dls.matmul(self.log_std.weight.val().transpose());
        // h = ReLU of the trunk's last layer.
        let g = dh.mask_fill(h.lower_equal_elem(0.0), 0.0);
        stack_backward(&self.hidden, &trunk, g, Some(grads), false);
    }
}

fn sum_into<B: Backend, const D: usize>(
    total: &mut GradientsParams,
    other: &mut GradientsParams,
    id: ParamId,
) {
    if let Some(o) = other.remove::<B, D>(id) {
        let sum = match total.remove::<B, D>(id) {
            Some(t) => t + o,
            None => o,
        };
        total.register::<B, D>(id, sum);
    }
}

/// Registers a one-element gradient (the temperature's).
pub(super) fn register_scalar<B: Backend>(
    grads: &mut GradientsParams,
    id: ParamId,
    value: f64,
    device: &B::Device,
) {
    grads.register::<B, 1>(id, Tensor::from_floats([value as f32], device));
}
