//! `vop-bench discovery`: listing a photo folder in content order (each file keyed by BLAKE3 of
//! its length and ends) against name order (no file read), alternated on the same folder.

use crate::{ms, OutArgs};
use anyhow::Result;
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;
use vop_io::image_io::{discover_images, DiscoverOptions};

/// Arguments of `vop-bench discovery`.
#[derive(Debug, Args)]
pub struct DiscoveryArgs {
    #[command(flatten)]
    pub out: OutArgs,
    /// The photo folder (searched recursively).
    #[arg(long)]
    pub images: PathBuf,
    /// Alternated repeats of each order.
    #[arg(long, default_value_t = 7)]
    pub repeats: usize,
}

/// Median milliseconds of each order over the repeats, one after the other in every repeat.
pub fn run(a: &DiscoveryArgs) -> Result<String> {
    let time = |name_order: bool| -> Result<(f64, usize)> {
        let t = Instant::now();
        let found = discover_images(
            &a.images,
            DiscoverOptions {
                name_order,
                ..Default::default()
            },
        )?;
        Ok((ms(t), found.images.len()))
    };
    let (mut by_name, mut by_content, mut n) = (Vec::new(), Vec::new(), 0);
    time(false)?; // the files' first reads, into the page cache
    for _ in 0..a.repeats.max(1) {
        by_name.push(time(true)?.0);
        let (t, k) = time(false)?;
        by_content.push(t);
        n = k;
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (nm, cm) = (median(&mut by_name), median(&mut by_content));
    let mut md = String::new();
    writeln!(
        md,
        "| {} photos | name order | content order | ratio |\n|---|---|---|---|\n| median of {} alternated runs (page cache warm) | {nm:.2} ms | {cm:.2} ms ({:.3} ms per photo) | {:.1}× |",
        n,
        a.repeats.max(1),
        cm / n.max(1) as f64,
        cm / nm.max(1e-9)
    )?;
    Ok(md)
}
