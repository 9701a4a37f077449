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
pub use ensemble::{Ensemble, EnsembleSpec, ParamCountMismatch, Workspace};
pub(crate) use kernels::add_squared_differences;
pub use kernels::tanh_inplace;
pub use rayon::ThreadPoolBuildError;

use std::cell::Cell;

thread_local! {
    static CALLING_THREAD_ONLY: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with every forward pass and matmul on the calling thread, none on
/// rayon's pool. For inference on an async worker: a call into the pool waits
/// until a worker is free, and training rounds keep every worker busy.
pub fn on_calling_thread<T>(f: impl FnOnce() -> T) -> T {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            CALLING_THREAD_ONLY.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(CALLING_THREAD_ONLY.with(|c| c.replace(true)));
    f()
}

/// Sizes the thread pool that training rounds run on (rayon's global pool):
/// `threads` workers, or rayon's default where `None` (`RAYON_NUM_THREADS`, else
/// one per core). The workers are named `rc-train-N`. Call it once, before the
/// first round; a second call fails.
///
/// # Errors
/// When the pool was already built.
pub fn init_training_threads(threads: Option<usize>) -> Result<(), rayon::ThreadPoolBuildError> {
    rayon::ThreadPoolBuilder::new().num_threads(threads.unwrap_or(0)).thread_name(|i| format!("rc-train-{i}")).build_global()
}

/// Whether this thread is inside [`on_calling_thread`].
pub(crate) fn calling_thread_only() -> bool {
    CALLING_THREAD_ONLY.with(Cell::get)
}
