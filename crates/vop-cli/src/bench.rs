//! `vop bench`: timings of the hot paths (placeholder filled in below).
use crate::cli::{BenchCmd, GlobalArgs};
use anyhow::Result;

/// Runs the benchmarks.
pub fn run(_c: &BenchCmd, _g: &GlobalArgs) -> Result<()> {
    anyhow::bail!("bench: not yet implemented")
}
