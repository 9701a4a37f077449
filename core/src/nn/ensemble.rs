//! An ensemble of MLPs that share their input and hidden widths and differ in
//! their output width: `x -> h_0 -> ... -> h_{L-1} -> n_k`, tanh hidden layers,
//! linear heads.
//!
//! Parameters live in one flat vector, member-major: member 0's layers (each a
//! PyTorch-layout `[out, in]` weight, then its bias), then member 1's, and so on.
//! So each member owns one contiguous slice of parameters and of gradients, and
//! a training step runs one task per member, in parallel, with single-threaded
//! matmuls. Measured on the 2-core reference machine: two single-threaded
//! 4000x256x256 matmuls side by side reach ~340 GFLOP/s together, while one
//! two-threaded matmul at a time reached 230-340 and paid a thread hand-off per
//! call; a layer-0 matmul batched over all members gains nothing once members
//! run in parallel (`benchmarks/README.md`). A lone member (the default GDRC, DRC,
//! RE) trains the same way on the two halves of its rows side by side and sums
//! their gradients: on the 2-core AMD EPYC VM a two-threaded matmul ran at 1.1-1.2x
//! one thread, two halves side by side at 1.7x.

use std::ops::Range;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::kernels::{add_bias, add_row, bias_tanh, col_sums, matmul, tanh_grad_sums, Mat, Threads};

/// A lone member's batch splits in two halves once each half has this many rows:
/// below it the halves' matmuls are too small to gain from a core each. The split
/// depends on the batch and the ensemble alone, never on the cores, so a round's
/// numbers do not depend on how many threads train it (gemm's kernels, picked per
/// CPU, may still differ between machines).
const SPLIT_ROWS: usize = 1024;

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

impl EnsembleSpec {
    /// `(fan_in, fan_out)` of every layer of member `k`, the head last.
    fn layers(&self, k: usize) -> Vec<(usize, usize)> {
        let widths: Vec<usize> =
            std::iter::once(self.input).chain(self.hidden.iter().copied()).chain([self.outputs[k]]).collect();
        widths.windows(2).map(|w| (w[0], w[1])).collect()
    }

    /// Parameters of member `k`.
    fn member_len(&self, k: usize) -> usize {
        self.layers(k).iter().map(|(i, o)| i * o + o).sum()
    }
}

/// The parameters of an ensemble.
#[derive(Clone, Debug)]
pub struct Ensemble {
    spec: EnsembleSpec,
    /// Start of each member's slice in `params`, plus the total length at the end.
    member_offsets: Vec<usize>,
    params: Vec<f32>,
}

/// Buffers of one member's forward/backward pass, reused across steps.
#[derive(Default, Clone)]
struct MemberBuffers {
    /// Hidden activations, `[rows, h_l]` per layer.
    acts: Vec<Vec<f32>>,
    /// Gradients of the hidden activations, same shapes.
    grads: Vec<Vec<f32>>,
    /// Outputs `[rows, n_k]`.
    out: Vec<f32>,
    /// Loss gradient with respect to `out`.
    d_out: Vec<f32>,
}

impl MemberBuffers {
    /// The buffers as one pass over all their rows.
    fn pass(&mut self) -> Pass<'_> {
        Pass {
            acts: self.acts.iter_mut().map(Vec::as_mut_slice).collect(),
            grads: self.grads.iter_mut().map(Vec::as_mut_slice).collect(),
            out: &mut self.out,
            d_out: &mut self.d_out,
        }
    }

    /// Two passes: the first `rows` rows and the rest (the buffers are row-major, so
    /// each is a contiguous block of every buffer).
    fn split(&mut self, rows: usize, hidden: &[usize], outputs: usize) -> (Pass<'_>, Pass<'_>) {
        fn halves<'b>(bufs: &'b mut [Vec<f32>], hidden: &[usize], rows: usize) -> (Vec<&'b mut [f32]>, Vec<&'b mut [f32]>) {
            bufs.iter_mut().zip(hidden).map(|(b, &h)| b.split_at_mut(rows * h)).unzip()
        }
        let (acts0, acts1) = halves(&mut self.acts, hidden, rows);
        let (grads0, grads1) = halves(&mut self.grads, hidden, rows);
        let (out0, out1) = self.out.split_at_mut(rows * outputs);
        let (d_out0, d_out1) = self.d_out.split_at_mut(rows * outputs);
        (
            Pass { acts: acts0, grads: grads0, out: out0, d_out: d_out0 },
            Pass { acts: acts1, grads: grads1, out: out1, d_out: d_out1 },
        )
    }
}

/// One member's buffers for a block of rows (all of them, or half of them).
struct Pass<'a> {
    acts: Vec<&'a mut [f32]>,
    grads: Vec<&'a mut [f32]>,
    out: &'a mut [f32],
    d_out: &'a mut [f32],
}

/// Buffers of a pass over a range of members.
#[derive(Default)]
pub struct Workspace {
    members: Range<usize>,
    buffers: Vec<MemberBuffers>,
    /// Gradients of a split member's second half.
    second_half_grads: Vec<f32>,
}

impl Workspace {
    /// Outputs `[rows, n_k]` of member `k` from the last pass (which must have included it).
    pub fn output(&self, k: usize) -> &[f32] {
        assert!(self.members.contains(&k), "member {k} was not in the last pass");
        &self.buffers[k - self.members.start].out
    }
}

/// Saved parameters of another length than the ensemble's.
#[derive(Debug, thiserror::Error)]
#[error("expected {expected} parameters, got {got}")]
pub struct ParamCountMismatch {
    pub expected: usize,
    pub got: usize,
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
        let mut member_offsets = vec![0];
        for k in 0..spec.outputs.len() {
            member_offsets.push(member_offsets[k] + spec.member_len(k));
        }
        let mut params = vec![0.0f32; member_offsets[spec.outputs.len()]];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut at = 0;
        for k in 0..spec.outputs.len() {
            for (fan_in, fan_out) in spec.layers(k) {
                let bound = 1.0 / (fan_in as f32).sqrt();
                for p in &mut params[at..at + fan_in * fan_out + fan_out] {
                    *p = rng.random_range(-bound..bound);
                }
                at += fan_in * fan_out + fan_out;
            }
        }
        Ensemble { spec, member_offsets, params }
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

    /// Range of member `k`'s parameters in the flat vector.
    pub fn member_params(&self, k: usize) -> Range<usize> {
        self.member_offsets[k]..self.member_offsets[k + 1]
    }

    /// Replaces the parameters (from a saved state).
    ///
    /// # Errors
    /// When `params` does not have this ensemble's length.
    pub fn set_params(&mut self, params: Vec<f32>) -> Result<(), ParamCountMismatch> {
        if params.len() != self.params.len() {
            return Err(ParamCountMismatch { expected: self.params.len(), got: params.len() });
        }
        self.params = params;
        Ok(())
    }

    /// This ensemble with member `k`'s head regrown to `source.len()` units: new unit
    /// `j` takes old unit `source[j]` (its weights and bias), or is fresh where
    /// `None` (initialised as in [`Ensemble::new`] from `seed`, its bias at the
    /// lowest kept bias so it starts as the least likely unit). Every other
    /// parameter is carried over. [`Ensemble::carry`] moves per-parameter state
    /// (Adam's moments) the same way.
    ///
    /// # Panics
    /// If `source` is empty or names a unit the head does not have.
    pub fn regrow_head(&self, k: usize, source: &[Option<usize>], seed: u64) -> Ensemble {
        let mut spec = self.spec.clone();
        spec.outputs[k] = source.len();
        let mut grown = Ensemble::new(spec, seed);
        let fresh = grown.params.clone();
        grown.params = self.carry(&grown, k, source, &self.params, &fresh);
        // A head's biases end its member's slice.
        let old_bias = &self.params[self.member_params(k).end - self.spec.outputs[k]..self.member_params(k).end];
        let new_bias = grown.member_params(k).end - source.len();
        if let Some(low) = source.iter().flatten().map(|&j| old_bias[j]).reduce(f32::min) {
            for j in (0..source.len()).filter(|&j| source[j].is_none()) {
                grown.params[new_bias + j] = low;
            }
        }
        grown
    }

    /// `old` (laid out as this ensemble's parameters) in `into`'s layout, where
    /// `into` is this ensemble with member `k`'s head regrown by `source`
    /// ([`Ensemble::regrow_head`]): what `source` names comes from `old`, the rest
    /// from `fill` (in `into`'s layout).
    pub fn carry(&self, into: &Ensemble, k: usize, source: &[Option<usize>], old: &[f32], fill: &[f32]) -> Vec<f32> {
        assert_eq!(old.len(), self.params.len());
        assert_eq!(fill.len(), into.params.len());
        assert_eq!(into.spec.outputs[k], source.len());
        let mut out = fill.to_vec();
        for m in 0..self.spec.outputs.len() {
            let (from, to) = (self.member_params(m), into.member_params(m));
            if m != k {
                out[to].copy_from_slice(&old[from]);
                continue;
            }
            let (fan_in, old_units) = *self.spec.layers(m).last().expect("a head");
            // The hidden layers are the same shape: copy them as they are.
            let body = from.len() - old_units * (fan_in + 1);
            out[to.start..to.start + body].copy_from_slice(&old[from.start..from.start + body]);
            let (old_w, new_w) = (from.start + body, to.start + body);
            let (old_b, new_b) = (old_w + old_units * fan_in, new_w + source.len() * fan_in);
            for (j, &s) in source.iter().enumerate() {
                let Some(s) = s else { continue };
                assert!(s < old_units, "unit {s} of a {old_units}-unit head");
                out[new_w + j * fan_in..new_w + (j + 1) * fan_in]
                    .copy_from_slice(&old[old_w + s * fan_in..old_w + (s + 1) * fan_in]);
                out[new_b + j] = old[old_b + s];
            }
        }
        out
    }

    fn prepare(&self, rows: usize, members: Range<usize>, ws: &mut Workspace) {
        assert!(members.start < members.end && members.end <= self.spec.outputs.len(), "bad member range");
        ws.buffers.resize_with(members.len(), MemberBuffers::default);
        for (b, k) in ws.buffers.iter_mut().zip(members.clone()) {
            b.acts.resize_with(self.spec.hidden.len(), Vec::new);
            b.grads.resize_with(self.spec.hidden.len(), Vec::new);
            for ((a, g), &h) in b.acts.iter_mut().zip(&mut b.grads).zip(&self.spec.hidden) {
                a.resize(rows * h, 0.0);
                g.resize(rows * h, 0.0);
            }
            b.out.resize(rows * self.spec.outputs[k], 0.0);
            b.d_out.resize(rows * self.spec.outputs[k], 0.0);
        }
        ws.members = members;
    }

    /// Forward pass of `members` on `x` (`[rows, input]`, row-major); read the
    /// results with `ws.output(k)`. One member alone uses every core in its
    /// matmuls (latency of inference); several run one task each. Inside
    /// [`super::on_calling_thread`], all of it runs on the calling thread.
    pub fn forward(&self, x: &[f32], rows: usize, members: Range<usize>, ws: &mut Workspace) {
        assert_eq!(x.len(), rows * self.spec.input, "x must be [rows, input]");
        self.prepare(rows, members.clone(), ws);
        let threads = if members.len() == 1 { Threads::All } else { Threads::One };
        let params = &self.params;
        let run = |(b, k): (&mut MemberBuffers, usize)| {
            let p = &params[self.member_params(k)];
            member_forward(&self.spec, k, p, x, rows, &mut b.pass(), threads);
        };
        if super::calling_thread_only() {
            ws.buffers.iter_mut().zip(members).for_each(run);
        } else {
            ws.buffers.par_iter_mut().zip(members).for_each(run);
        }
    }

    /// One training pass over every member: forward, `loss_grad(k, block, out,
    /// d_out)` (which writes dL/d`out` of member `k` on the rows `block` of the batch
    /// into `d_out`; a lone member's batch may come in two blocks), backward. Writes
    /// every parameter's gradient into `grads` (same layout as the parameters).
    pub fn forward_backward<F>(&self, x: &[f32], rows: usize, ws: &mut Workspace, grads: &mut [f32], loss_grad: F)
    where
        F: Fn(usize, Range<usize>, &[f32], &mut [f32]) + Sync,
    {
        assert_eq!(x.len(), rows * self.spec.input, "x must be [rows, input]");
        assert_eq!(grads.len(), self.params.len());
        let members = 0..self.spec.outputs.len();
        self.prepare(rows, members.clone(), ws);
        let step = |k: usize, block: Range<usize>, pass: &mut Pass, g: &mut [f32], threads: Threads| {
            let p = &self.params[self.member_params(k)];
            let x = &x[block.start * self.spec.input..block.end * self.spec.input];
            member_forward(&self.spec, k, p, x, block.len(), pass, threads);
            loss_grad(k, block.clone(), pass.out, pass.d_out);
            member_backward(&self.spec, k, p, x, block.len(), pass, g, threads);
        };
        let Workspace { buffers, second_half_grads, .. } = ws;
        if members.len() == 1 && rows >= 2 * SPLIT_ROWS {
            let half = rows / 2;
            let (mut first, mut second) = buffers[0].split(half, &self.spec.hidden, self.spec.outputs[0]);
            second_half_grads.resize(grads.len(), 0.0);
            let (first_grads, second_grads) = (&mut *grads, &mut second_half_grads[..]);
            let mut first_half = move || step(0, 0..half, &mut first, first_grads, Threads::One);
            let mut second_half = move || step(0, half..rows, &mut second, second_grads, Threads::One);
            if super::calling_thread_only() {
                first_half();
                second_half();
            } else {
                rayon::join(first_half, second_half);
            }
            add_row(grads, second_half_grads);
            return;
        }
        let mut grad_slices = Vec::with_capacity(members.len());
        let mut rest = grads;
        for k in members.clone() {
            let (mine, tail) = rest.split_at_mut(self.member_params(k).len());
            grad_slices.push(mine);
            rest = tail;
        }
        // Whole rounds of one member per thread, then the leftover members one at
        // a time on every thread (9 critics on 2 cores: 4 + 4 in parallel, then 1),
        // so no core idles while another works through an extra member.
        let threads = rayon::current_num_threads().max(1);
        let paired = members.len() - members.len() % threads;
        let mut work: Vec<_> = buffers.iter_mut().zip(grad_slices).enumerate().collect();
        let leftover = work.split_off(paired);
        work.into_par_iter().for_each(|(k, (b, g))| step(k, 0..rows, &mut b.pass(), g, Threads::One));
        for (k, (b, g)) in leftover {
            step(k, 0..rows, &mut b.pass(), g, Threads::All);
        }
    }
}

/// Offsets of `(weight, bias)` of each layer within a member's slice.
fn layer_offsets(layers: &[(usize, usize)]) -> Vec<(usize, usize)> {
    let mut at = 0;
    layers
        .iter()
        .map(|&(i, o)| {
            let w = at;
            at += i * o + o;
            (w, w + i * o)
        })
        .collect()
}

fn member_forward(spec: &EnsembleSpec, k: usize, p: &[f32], x: &[f32], rows: usize, b: &mut Pass, threads: Threads) {
    let layers = spec.layers(k);
    let offsets = layer_offsets(&layers);
    let last = layers.len() - 1;
    for (l, (&(fan_in, fan_out), &(w, bias))) in layers.iter().zip(&offsets).enumerate() {
        let (below, here) = b.acts.split_at_mut(l.min(last));
        let input = if l == 0 { x } else { &*below[l - 1] };
        let dst = if l == last { &mut *b.out } else { &mut *here[0] };
        let weight_t = Mat::rows(&p[w..], 0, fan_in).t();
        matmul(dst, 0, fan_out, rows, fan_out, fan_in, Mat::rows(input, 0, fan_in), weight_t, threads);
        let bias = &p[bias..bias + fan_out];
        if l == last {
            add_bias(dst, 0, fan_out, bias);
        } else {
            bias_tanh(dst, bias);
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn member_backward(
    spec: &EnsembleSpec,
    k: usize,
    p: &[f32],
    x: &[f32],
    rows: usize,
    b: &mut Pass,
    g: &mut [f32],
    threads: Threads,
) {
    let layers = spec.layers(k);
    let offsets = layer_offsets(&layers);
    let last = layers.len() - 1;
    for l in (0..=last).rev() {
        let ((fan_in, fan_out), (w, bias)) = (layers[l], offsets[l]);
        // dZ of this layer: the head's is d_out; a hidden layer's is dH * (1 - H^2).
        // db = column sums of dZ.
        if l < last {
            tanh_grad_sums(b.grads[l], b.acts[l], &mut g[bias..bias + fan_out]);
        } else {
            col_sums(b.d_out, rows, 0, fan_out, &mut g[bias..bias + fan_out]);
        }
        let (below, here) = b.grads.split_at_mut(l.min(last));
        let d_z: &[f32] = if l == last { b.d_out } else { here[0] };
        let input = if l == 0 { x } else { &*b.acts[l - 1] };
        // dW [out, in] = dZ^T X_in.
        matmul(g, w, fan_in, fan_out, fan_in, rows, Mat::rows(d_z, 0, fan_out).t(), Mat::rows(input, 0, fan_in), threads);
        if l > 0 {
            // dH_{l-1} [rows, in] = dZ W.
            matmul(
                below[l - 1],
                0,
                fan_in,
                rows,
                fan_in,
                fan_out,
                Mat::rows(d_z, 0, fan_out),
                Mat::rows(&p[w..], 0, fan_in),
                threads,
            );
        }
    }
}
