//! A small, fast MLP engine for ensembles of critics.
//!
//! Why not candle's autograd: measured on the 2-core reference machine, a candle
//! autograd GDRC round took 4-5x the time of PyTorch, and nearly all of it went to
//! elementwise and layout ops (scalar `tanh`, `t().contiguous()` copies), not to
//! matmuls (`benchmarks/README.md`, "One GDRC round against PyTorch"). The network
//! shape here is fixed (dense layers, tanh, a linear head), so this module owns the
//! hot loop instead: the forward and backward passes are written out by hand on top
//! of the `gemm` crate (the same matmul kernels candle's CPU backend calls), reading
//! transposed operands through strides, fusing bias and activation, and reusing
//! buffers across steps. The hand-written gradients are checked against candle's
//! autograd in the tests (`tests/nn_gradients.rs`).

mod adam;
mod ensemble;
mod kernels;

pub use adam::Adam;
pub use ensemble::{Ensemble, EnsembleSpec, Workspace};
pub use kernels::tanh_inplace;
