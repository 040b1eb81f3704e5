//! What every request runs with ([`Run`]: the seed and where progress goes) and the thread pool
//! it runs on ([`with_threads`]).

use crate::error::{PipelineError, Result};
use vop_io::Progress;

/// What every request runs with: the seed of every random choice and where progress goes.
#[derive(Clone, Copy)]
pub struct Run<'a> {
    /// Seed of every random choice (ε sampling, visiting order, RANSAC).
    pub seed: u64,
    /// Stages, steps, notes and skipped files.
    pub progress: &'a dyn Progress,
}

/// Runs `f` on a pool of `threads` workers (0: rayon's global pool, all cores). Results do not
/// depend on the thread count; a pool of its own lets calls in one process differ in it.
pub fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> Result<T> + Send) -> Result<T> {
    if threads == 0 {
        return f();
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| PipelineError::Threads {
            threads,
            reason: e.to_string(),
        })?
        .install(f)
}
