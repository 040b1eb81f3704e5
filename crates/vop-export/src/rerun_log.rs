//! The graph growth as a rerun recording: one step of the `step` timeline per processed candidate
//! edge. Entities (documented in `docs/formats.md`):
//! - `graph/nodes`    GraphNodes: one node per image, label = name, colour = its component
//! - `graph/accepted` GraphEdges: accepted (tree) edges so far
//! - `graph/failed`   GraphEdges: pairs whose RANSAC failed so far (drawn in red)
//! - `stats/components`, `stats/max_component`, `stats/skipped`, `stats/ransac_failed`: scalars
//! - `images/<name>`  each image's thumbnail (static)
//!
//! The full node and edge lists are re-logged at every step (latest wins), so scrubbing the
//! timeline shows the graph as it was after that edge.

use crate::error::{ExportError, Result};
use std::path::Path;
use vop_graph::builder::{BuildResult, Outcome};

/// Where the recording goes.
#[derive(Debug, Clone)]
pub enum Sink {
    /// Save to an `.rrd` file.
    File(std::path::PathBuf),
    /// Spawn a local viewer and stream to it.
    Spawn,
    /// Stream to a running viewer at this gRPC URL (e.g. `rerun+http://127.0.0.1:9876/proxy`).
    Connect(String),
}

fn colour(component: usize) -> rerun::Color {
    // Golden-angle hues: neighbouring labels get distant colours.
    let h = (component as f32 * 137.508) % 360.0;
    let (s, v) = (0.65f32, 0.95f32);
    let c = v * s;
    let x = c * (1.0 - ((h / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (h / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    rerun::Color::from_rgb(
        ((r + m) * 255.0) as u8,
        ((g + m) * 255.0) as u8,
        ((b + m) * 255.0) as u8,
    )
}

fn err(e: impl std::fmt::Display) -> ExportError {
    ExportError::Rerun(e.to_string())
}

/// Logs the growth of `build` over images `names`; `thumbnail(i)` gives JPEG bytes of image `i`.
pub fn log_growth(
    sink: &Sink,
    names: &[String],
    build: &BuildResult,
    thumbnail: &dyn Fn(usize) -> Option<Vec<u8>>,
) -> Result<()> {
    log_growth_at(sink, names, build, thumbnail, None)
}

/// Graph-view positions from photo positions (east, −north: a map seen from above, north up),
/// scaled to ~1 000 view units; photos without one on a row below the map. `None` when fewer than
/// two photos have a position.
pub fn map_layout(positions: &[Option<[f64; 3]>]) -> Option<Vec<[f32; 2]>> {
    let have: Vec<[f64; 3]> = positions.iter().flatten().copied().collect();
    if have.len() < 2 {
        return None;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &have {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9);
    let scale = 1000.0 / span;
    let mut spare = 0.0f32;
    Some(
        positions
            .iter()
            .map(|p| {
                if let Some(p) = p {
                    [
                        ((p[0] - lo[0]) * scale) as f32,
                        ((hi[1] - p[1]) * scale) as f32,
                    ]
                } else {
                    spare += 60.0;
                    [spare - 60.0, ((hi[1] - lo[1]) * scale) as f32 + 150.0]
                }
            })
            .collect(),
    )
}

/// [`log_growth`] with photo positions: graph nodes are placed on a map of them
/// ([`map_layout`]) instead of the viewer's force layout.
pub fn log_growth_at(
    sink: &Sink,
    names: &[String],
    build: &BuildResult,
    thumbnail: &dyn Fn(usize) -> Option<Vec<u8>>,
    positions: Option<&[Option<[f64; 3]>]>,
) -> Result<()> {
    let layout = positions.and_then(map_layout);
    let builder = rerun::RecordingStreamBuilder::new("vop");
    let rec = match sink {
        Sink::File(p) => builder.save(p).map_err(err)?,
        Sink::Spawn => builder.spawn().map_err(err)?,
        Sink::Connect(url) => builder.connect_grpc_opts(url.clone()).map_err(err)?,
    };
    for (i, n) in names.iter().enumerate() {
        if let Some(jpeg) = thumbnail(i) {
            rec.log_static(
                format!("images/{n}"),
                &rerun::EncodedImage::from_file_contents(jpeg),
            )
            .map_err(err)?;
        }
    }
    let mut uf: Vec<usize> = (0..names.len()).collect();
    let mut accepted: Vec<(String, String)> = Vec::new();
    let mut failed: Vec<(String, String)> = Vec::new();
    let (mut skipped, mut n_failed) = (0i64, 0i64);
    let step_nodes = |rec: &rerun::RecordingStream, uf: &mut Vec<usize>| -> Result<()> {
        let labels: Vec<usize> = (0..names.len()).map(|i| find(uf, i)).collect();
        let mut sizes = std::collections::HashMap::new();
        for &l in &labels {
            *sizes.entry(l).or_insert(0usize) += 1;
        }
        let mut nodes = rerun::GraphNodes::new(names.iter().map(String::as_str))
            .with_labels(names.iter().map(String::as_str))
            .with_colors(labels.iter().map(|&l| colour(l)));
        if let Some(l) = &layout {
            nodes = nodes.with_positions(l.iter().copied());
        }
        rec.log("graph/nodes", &nodes).map_err(err)?;
        rec.log(
            "stats/components",
            &rerun::Scalars::single(sizes.len() as f64),
        )
        .map_err(err)?;
        rec.log(
            "stats/max_component",
            &rerun::Scalars::single(*sizes.values().max().unwrap_or(&0) as f64),
        )
        .map_err(err)?;
        Ok(())
    };
    rec.set_time_sequence("step", 0);
    step_nodes(&rec, &mut uf)?;
    for (k, e) in build.processed.iter().enumerate() {
        rec.set_time_sequence("step", (k + 1) as i64);
        let pair = (names[e.a].clone(), names[e.b].clone());
        match e.outcome {
            Outcome::Accepted => {
                let (ra, rb) = (find(&mut uf, e.a), find(&mut uf, e.b));
                uf[ra.max(rb)] = ra.min(rb);
                accepted.push(pair);
            }
            Outcome::Failed | Outcome::BridgeRejected | Outcome::Error => {
                n_failed += 1;
                failed.push(pair);
            }
            Outcome::Skipped => skipped += 1,
            Outcome::Repeated | Outcome::GaveUp => {}
        }
        step_nodes(&rec, &mut uf)?;
        rec.log(
            "graph/accepted",
            &rerun::GraphEdges::new(accepted.clone()).with_undirected_edges(),
        )
        .map_err(err)?;
        rec.log(
            "graph/failed",
            &rerun::GraphEdges::new(failed.clone()).with_undirected_edges(),
        )
        .map_err(err)?;
        rec.log("stats/skipped", &rerun::Scalars::single(skipped as f64))
            .map_err(err)?;
        rec.log(
            "stats/ransac_failed",
            &rerun::Scalars::single(n_failed as f64),
        )
        .map_err(err)?;
    }
    rec.flush_blocking().map_err(err)?;
    Ok(())
}

/// Root of `i` in the replay union-find (labels = smallest member, stable colours).
fn find(uf: &mut [usize], mut i: usize) -> usize {
    while uf[i] != i {
        uf[i] = uf[uf[i]];
        i = uf[i];
    }
    i
}

/// Convenience: save to `path`.
pub fn save_growth(
    path: &Path,
    names: &[String],
    build: &BuildResult,
    thumbnail: &dyn Fn(usize) -> Option<Vec<u8>>,
) -> Result<()> {
    log_growth(&Sink::File(path.to_path_buf()), names, build, thumbnail)
}

/// A 160-px JPEG thumbnail of the photo at `p` for the viewer; `None` when it cannot be read.
pub fn thumbnail(p: &Path) -> Option<Vec<u8>> {
    let img = vop_io::image_io::load_image(p, vop_io::image_io::DEFAULT_MAX_ALLOC_BYTES).ok()?;
    let t = image::DynamicImage::ImageRgb8(img.rgb).thumbnail(160, 160);
    let mut buf = Vec::new();
    t.write_to(
        &mut std::io::Cursor::new(&mut buf),
        image::ImageFormat::Jpeg,
    )
    .ok()?;
    Some(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_layout_is_north_up_and_puts_photos_without_position_below() {
        let l = map_layout(&[Some([0.0, 0.0, 5.0]), Some([10.0, 20.0, 5.0]), None]).unwrap();
        assert_eq!(l[0], [0.0, 1000.0], "south-west corner at the bottom left");
        assert_eq!(l[1], [500.0, 0.0], "20 m north = top");
        assert!(l[2][1] > 1000.0, "no position: below the map");
        assert!(map_layout(&[Some([0.0; 3]), None]).is_none());
    }
}
