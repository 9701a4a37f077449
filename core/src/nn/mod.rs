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
pub use kernels::tanh_inplace;
pub(crate) use kernels::{add_squared_differences, cos_turns_sum};
pub use rayon::ThreadPoolBuildError;

use std::cell::Cell;
use std::sync::OnceLock;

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

/// What every training thread runs when it starts (set by [`init_training_threads`]).
static TRAINING_THREAD_START: OnceLock<Box<dyn Fn() + Send + Sync>> = OnceLock::new();

/// Sizes the thread pool that training rounds run on (rayon's global pool):
/// `threads` workers, or rayon's default where `None` (`RAYON_NUM_THREADS`, else
/// one per core). The workers are named `rc-train-N`. Each runs `on_start` before any
/// work, as does each round's own thread ([`on_training_thread`]); the server lowers
/// their scheduling priority there. Call it once, before the first round; a second
/// call fails.
///
/// # Errors
/// When the pool was already built.
pub fn init_training_threads(
    threads: Option<usize>,
    on_start: impl Fn() + Send + Sync + 'static,
) -> Result<(), rayon::ThreadPoolBuildError> {
    // The pool's workers run the hook as they start, inside build_global: set it first.
    let _ = TRAINING_THREAD_START.set(Box::new(on_start));
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .thread_name(|i| format!("rc-train-{i}"))
        .start_handler(|_| training_thread_start())
        .build_global()
}

fn training_thread_start() {
    if let Some(start) = TRAINING_THREAD_START.get() {
        start();
    }
}

/// Runs `f` on a thread of its own (`rc-round`), started as the training pool's
/// workers are, and waits for it: a round's own steps (the lattice search, the
/// self-check) then run at the training threads' priority, and its matmuls and halves
/// on the pool. A thread per round rather than a job on the pool: a worker waiting
/// in one round's join could take up a whole other round, and the first would wait
/// for it. A panic in `f` resumes on the caller.
///
/// # Panics
/// When no thread can be started, or `f` panics.
pub fn on_training_thread<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|scope| {
        let round = std::thread::Builder::new()
            .name("rc-round".into())
            .spawn_scoped(scope, || {
                training_thread_start();
                f()
            })
            // As std::thread::spawn: a process that cannot start a thread fails the round.
            .expect("a thread for the training round");
        round.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))
    })
}

/// Whether this thread is inside [`on_calling_thread`].
pub(crate) fn calling_thread_only() -> bool {
    CALLING_THREAD_ONLY.with(Cell::get)
}
