//! An ensemble of MLPs that share their input and hidden widths and differ in
//! their output width: `x -> h_0 -> ... -> h_{L-1} -> n_k`, tanh hidden layers,
//! linear heads. GDRC's critics see the same features, so layer 0 of all members
//! is one matmul against a `[K * h_0, d]` weight block; deeper layers are one
//! matmul per member over strided column blocks of a shared activation buffer.
//!
//! Parameters live in one flat vector (so Adam and persistence are single loops)
//! ordered layer by layer; within a layer, every member's weight matrix
//! (PyTorch's `[out, in]` layout) in member order, then every member's bias.

use std::ops::Range;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::kernels::{add_bias, bias_tanh, col_sums, matmul, tanh_grad, Mat};

/// Shapes of an ensemble.
#[derive(Clone, Debug, PartialEq)]
pub struct EnsembleSpec {
    /// Input features `d`.
    pub input: usize,
    /// Hidden widths, at least one layer.
    pub hidden: Vec<usize>,
    /// Output width of each member.
    pub outputs: Vec<usize>,
}

/// Offsets of one layer's tensors in the flat parameter vector.
#[derive(Clone, Debug)]
struct LayerOffsets {
    /// Start of member k's weight matrix.
    weight: Vec<usize>,
    /// Start of member k's bias.
    bias: Vec<usize>,
}

/// The parameters of an ensemble and the maps into them.
#[derive(Clone, Debug)]
pub struct Ensemble {
    spec: EnsembleSpec,
    layers: Vec<LayerOffsets>,
    /// Column offset of member k in the concatenated output `[B, sum n_k]`.
    out_offsets: Vec<usize>,
    params: Vec<f32>,
}

/// Buffers of one forward/backward pass, reused across training steps.
#[derive(Default)]
pub struct Workspace {
    rows: usize,
    members: Range<usize>,
    /// Hidden activations per layer, `[rows, members * h_l]`.
    acts: Vec<Vec<f32>>,
    /// Gradients of the hidden activations, same shapes as `acts`.
    grads: Vec<Vec<f32>>,
    /// Concatenated outputs of the members, `[rows, sum n_k]`.
    out: Vec<f32>,
}

impl Workspace {
    /// The outputs of the last forward pass, `[rows, width]` with `width` the
    /// summed output width of the members it ran.
    pub fn outputs(&self) -> &[f32] {
        &self.out
    }
}

impl EnsembleSpec {
    /// Input width and per-member output widths of layer `l` (the last is the head).
    fn layer_shape(&self, l: usize) -> (usize, Vec<usize>) {
        let fan_in = if l == 0 { self.input } else { self.hidden[l - 1] };
        let outs = if l < self.hidden.len() { vec![self.hidden[l]; self.outputs.len()] } else { self.outputs.clone() };
        (fan_in, outs)
    }

    fn n_layers(&self) -> usize {
        self.hidden.len() + 1
    }
}

impl Ensemble {
    /// A new ensemble, initialised like PyTorch's `nn.Linear` (weights and biases
    /// uniform in `+-1/sqrt(fan_in)`) from a seeded ChaCha8 stream.
    ///
    /// # Panics
    /// If the spec has no hidden layer, no member, or a zero width; configs are
    /// validated before they get here.
    pub fn new(spec: EnsembleSpec, seed: u64) -> Self {
        assert!(!spec.hidden.is_empty() && !spec.outputs.is_empty(), "ensemble needs a hidden layer and a member");
        assert!(spec.input > 0 && spec.hidden.iter().chain(&spec.outputs).all(|&w| w > 0), "zero width");
        let mut layers = Vec::with_capacity(spec.n_layers());
        let mut len = 0;
        for l in 0..spec.n_layers() {
            let (fan_in, outs) = spec.layer_shape(l);
            let mut weight = Vec::with_capacity(outs.len());
            for &o in &outs {
                weight.push(len);
                len += o * fan_in;
            }
            let mut bias = Vec::with_capacity(outs.len());
            for &o in &outs {
                bias.push(len);
                len += o;
            }
            layers.push(LayerOffsets { weight, bias });
        }
        let mut params = vec![0.0f32; len];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (l, offsets) in layers.iter().enumerate() {
            let (fan_in, outs) = spec.layer_shape(l);
            let bound = 1.0 / (fan_in as f32).sqrt();
            for (k, &o) in outs.iter().enumerate() {
                for p in &mut params[offsets.weight[k]..offsets.weight[k] + o * fan_in] {
                    *p = rng.random_range(-bound..bound);
                }
                for p in &mut params[offsets.bias[k]..offsets.bias[k] + o] {
                    *p = rng.random_range(-bound..bound);
                }
            }
        }
        let out_offsets = spec.outputs.iter().scan(0, |acc, &n| { let o = *acc; *acc += n; Some(o) }).collect();
        Ensemble { spec, layers, out_offsets, params }
    }

    pub fn spec(&self) -> &EnsembleSpec {
        &self.spec
    }

    pub fn params(&self) -> &[f32] {
        &self.params
    }

    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Replaces the parameters (from a saved state).
    ///
    /// # Errors
    /// When `params` does not have this ensemble's length.
    pub fn set_params(&mut self, params: Vec<f32>) -> Result<(), String> {
        if params.len() != self.params.len() {
            return Err(format!("expected {} parameters, got {}", self.params.len(), params.len()));
        }
        self.params = params;
        Ok(())
    }

    /// Column offset and width of member `k` within outputs of a pass over `members`.
    pub fn output_columns(&self, members: &Range<usize>, k: usize) -> Range<usize> {
        let start = self.out_offsets[k] - self.out_offsets[members.start];
        start..start + self.spec.outputs[k]
    }

    fn output_width(&self, members: &Range<usize>) -> usize {
        self.spec.outputs[members.clone()].iter().sum()
    }

    /// Forward pass of `members` on `x` (`[rows, input]`, row-major); the outputs
    /// are in `ws.outputs()`.
    pub fn forward(&self, x: &[f32], rows: usize, members: Range<usize>, ws: &mut Workspace) {
        let d = self.spec.input;
        assert_eq!(x.len(), rows * d, "x must be [rows, input]");
        assert!(members.start < members.end && members.end <= self.spec.outputs.len());
        let count = members.len();
        ws.rows = rows;
        ws.members = members.clone();
        ws.acts.resize_with(self.spec.hidden.len(), Vec::new);
        for (buf, &h) in ws.acts.iter_mut().zip(&self.spec.hidden) {
            buf.resize(rows * count * h, 0.0);
        }

        // Layer 0: one matmul for all members: [rows, d] x [d, count * h0].
        let h0 = self.spec.hidden[0];
        let first = &self.layers[0];
        let w0 = &self.params[first.weight[members.start]..];
        let b0 = &self.params[first.bias[members.start]..first.bias[members.start] + count * h0];
        matmul(&mut ws.acts[0], 0, count * h0, rows, count * h0, d, Mat::rows(x, 0, d), Mat::rows(w0, 0, d).t());
        bias_tanh(&mut ws.acts[0], b0);

        // Deeper hidden layers, one matmul per member on its column block.
        for l in 1..self.spec.hidden.len() {
            let (h_in, h_out) = (self.spec.hidden[l - 1], self.spec.hidden[l]);
            let (prev, rest) = ws.acts.split_at_mut(l);
            let (input, dst) = (&prev[l - 1], &mut rest[0]);
            for (j, k) in members.clone().enumerate() {
                let w = &self.params[self.layers[l].weight[k]..];
                matmul(dst, j * h_out, count * h_out, rows, h_out, h_in, Mat::rows(input, j * h_in, count * h_in), Mat::rows(w, 0, h_in).t());
            }
            let b = &self.params[self.layers[l].bias[members.start]..self.layers[l].bias[members.start] + count * h_out];
            bias_tanh(dst, b);
        }

        // Heads.
        let last = self.spec.hidden.len();
        let h = self.spec.hidden[last - 1];
        let width = self.output_width(&members);
        ws.out.resize(rows * width, 0.0);
        let input = &ws.acts[last - 1];
        for (j, k) in members.clone().enumerate() {
            let n = self.spec.outputs[k];
            let col = self.output_columns(&members, k).start;
            let w = &self.params[self.layers[last].weight[k]..];
            matmul(&mut ws.out, col, width, rows, n, h, Mat::rows(input, j * h, count * h), Mat::rows(w, 0, h).t());
            add_bias(&mut ws.out, col, width, &self.params[self.layers[last].bias[k]..self.layers[last].bias[k] + n]);
        }
    }

    /// Backward pass after `forward(x, rows, 0..K, ws)`: given `d_out`, the loss
    /// gradient with respect to `ws.outputs()`, writes the gradient of every
    /// parameter into `grads` (same layout as the parameters).
    pub fn backward(&self, x: &[f32], d_out: &[f32], ws: &mut Workspace, grads: &mut [f32]) {
        let members = 0..self.spec.outputs.len();
        assert_eq!(ws.members, members, "backward needs a forward pass over every member");
        assert_eq!(grads.len(), self.params.len());
        let (rows, count, d) = (ws.rows, members.len(), self.spec.input);
        let width = self.output_width(&members);
        assert_eq!(d_out.len(), rows * width);
        ws.grads.resize_with(self.spec.hidden.len(), Vec::new);
        for (g, a) in ws.grads.iter_mut().zip(&ws.acts) {
            g.resize(a.len(), 0.0);
        }

        // Heads: dW = dOut^T H, db = colsum dOut, dH = dOut W.
        let last = self.spec.hidden.len();
        let h = self.spec.hidden[last - 1];
        for k in members.clone() {
            let n = self.spec.outputs[k];
            let col = self.out_offsets[k];
            let d_head = Mat::rows(d_out, col, width);
            let (w_off, b_off) = (self.layers[last].weight[k], self.layers[last].bias[k]);
            matmul(grads, w_off, h, n, h, rows, d_head.t(), Mat::rows(&ws.acts[last - 1], k * h, count * h));
            col_sums(d_out, rows, col, width, &mut grads[b_off..b_off + n]);
            matmul(&mut ws.grads[last - 1], k * h, count * h, rows, h, n, d_head, Mat::rows(&self.params[w_off..], 0, h));
        }

        // Hidden layers, top down: turn dH_l into dZ_l, then weights, biases, dH_{l-1}.
        for l in (0..last).rev() {
            tanh_grad(&mut ws.grads[l], &ws.acts[l]);
            let h_out = self.spec.hidden[l];
            let d_z = &ws.grads[l];
            let b_off = self.layers[l].bias[0];
            col_sums(d_z, rows, 0, count * h_out, &mut grads[b_off..b_off + count * h_out]);
            if l == 0 {
                // All members at once: dW0 [count * h0, d] = dZ0^T X.
                let w_off = self.layers[0].weight[0];
                matmul(grads, w_off, d, count * h_out, d, rows, Mat::rows(d_z, 0, count * h_out).t(), Mat::rows(x, 0, d));
                continue;
            }
            let h_in = self.spec.hidden[l - 1];
            let (below, here) = ws.grads.split_at_mut(l);
            let (d_z, d_prev) = (&here[0], &mut below[l - 1]);
            for k in members.clone() {
                let w_off = self.layers[l].weight[k];
                let d_zk = Mat::rows(d_z, k * h_out, count * h_out);
                matmul(grads, w_off, h_in, h_out, h_in, rows, d_zk.t(), Mat::rows(&ws.acts[l - 1], k * h_in, count * h_in));
                matmul(d_prev, k * h_in, count * h_in, rows, h_in, h_out, d_zk, Mat::rows(&self.params[w_off..], 0, h_in));
            }
        }
    }
}
