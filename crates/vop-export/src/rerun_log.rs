//! The graph growth as a rerun recording, designed to answer "why did vop pick (or drop) this
//! pair?". One step of the `step` timeline per processed candidate edge; a blueprint lays the
//! viewer out (the graph large, beside it the current edge, below the time series). Entities
//! (documented in `docs/viewer.md`):
//! - `graph/nodes` Points2D: one point per image (a map of the photo positions when the run has
//!   them, else a ring with each final component on its own arc), coloured by its component and
//!   sized by its verified degree; `graph/edges/{candidates,tree,densify,init,failed}` LineStrips2D,
//!   one entity and colour per edge state (grey candidates, green spanning-forest edges, blue
//!   densification, violet initial pairs, red failed). rerun's GraphEdges can neither colour edges
//!   nor join nodes of another entity, so the graph is drawn in a 2-D view;
//! - `edge/outcome` TextDocument: the step's pair, rank, predicted score and what happened;
//! - `edge/a/image`, `edge/b/image` the two photos side by side, `edge/a/heat` the query's 16 × 16
//!   patch votes for the other image, `edge/b/heat` the other image's voting partner patches (RGBA
//!   heat maps scaled onto the photos), `edge/matches` LineStrips2D: the verified inlier matches;
//! - `candidates/scores` BarChart: the query's ranked candidate scores, the ranking the builder walked;
//! - `stats/{components,max_component,ransacs,skipped,failed}` Scalars.
//!
//! [`RerunLevel`] bounds the size: `summary` logs the counters, the outcome texts and the final
//! graph; `edges` (default) adds graph snapshots within a budget, the candidate bars and the pair
//! view of every edge that ran RANSAC; `full` logs the graph and the pair view at every step.

use crate::error::{ExportError, Result};
use std::sync::Arc;
use vop_features::Features;
use vop_graph::builder::{BuildResult, Outcome};
use vop_score::candidates::CandidateList;
use vop_score::retrieve::PatchVotes;

pub use crate::viewer::{RerunLevel, Thumbnail, NODE_BUDGET};

/// Everything a recording is made from.
pub struct RecordingInputs<'a> {
    /// Image names, in builder order.
    pub names: &'a [String],
    /// The build.
    pub build: &'a BuildResult,
    /// The candidates the builder walked (for the bars and the candidate edges).
    pub candidates: &'a CandidateList,
    /// Thumbnail of image `i`.
    pub thumbnail: &'a dyn Fn(usize) -> Option<Thumbnail>,
    /// Keypoints of image `i` (for the inlier matches).
    pub keypoints: &'a dyn Fn(usize) -> Option<Arc<Features>>,
    /// Patch votes of query `a` for image `b` (from the index, when the run has it).
    pub patch_votes: &'a dyn Fn(usize, usize) -> Option<PatchVotes>,
    /// Photo positions, for a map layout of the graph.
    pub positions: Option<&'a [Option<[f64; 3]>]>,
    /// How much to log.
    pub level: RerunLevel,
    /// End the recording at this step (the viewer then opens on it), instead of after the last
    /// processed edge and densification.
    pub stop_at: Option<usize>,
}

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

/// Heat colour of a vote in [0, 1]: black without a vote (the overlay darkens those patches),
/// then yellow → red. The viewer draws the map over the photo with partial opacity.
fn heat(v: f32) -> [u8; 4] {
    if v <= 0.0 {
        return [0, 0, 0, 255];
    }
    let v = v.clamp(0.0, 1.0);
    [255, (230.0 * (1.0 - v)) as u8, 0, 255]
}

/// A 16 × 16 RGBA heat map of `votes` (normalised by their maximum), half opaque over the photo.
fn heat_image(votes: &[f32]) -> rerun::Image {
    let max = votes.iter().copied().fold(0f32, f32::max);
    let bytes: Vec<u8> = votes
        .iter()
        .flat_map(|&v| heat(if max > 0.0 { v / max } else { 0.0 }))
        .collect();
    rerun::Image::from_rgba32(bytes, [16, 16])
        .with_draw_order(10.0)
        .with_opacity(0.5)
}

fn outcome_text(
    k: usize,
    e: &vop_graph::builder::ProcessedEdge,
    names: &[String],
    build: &BuildResult,
) -> String {
    let (a, b) = (&names[e.a], &names[e.b]);
    let v = build.verifications.head(&(e.a.min(e.b), e.a.max(e.b)));
    let v = v.as_deref().and_then(|r| r.as_ref().ok());
    let angle = v
        .and_then(vop_graph::Verification::tri_angle_deg)
        .map_or(String::new(), |t| format!(", triangulation angle {t:.1}°"));
    let inl = e.inliers.unwrap_or(0);
    let what = match e.outcome {
        Outcome::Skipped => {
            "**skipped**: both images are already in one component (no RANSAC)".to_string()
        }
        Outcome::Accepted => {
            format!("**verified**: {inl} inliers{angle}; joins two components (tree edge)")
        }
        Outcome::Failed => format!("**failed**: {inl} inliers{angle}, too few to keep"),
        Outcome::BridgeRejected => format!(
            "**failed** (bridge rule): {inl} inliers{angle}, too few to join two large components"
        ),
        Outcome::Repeated => "**repeated**: this pair was verified at an earlier step".to_string(),
        Outcome::GaveUp => "**gave up**: the query failed too often in a row".to_string(),
        Outcome::Error => {
            "**failed**: the pair could not be verified (unreadable image)".to_string()
        }
    };
    format!(
        "step {k}: **{a}** → **{b}** (rank {}, predicted overlap {:.3})\n\n{what}\n\ncomponents after: {}",
        e.rank, e.score, e.components
    )
}

/// Whether step `k` of the processed edges ran RANSAC.
fn ran_ransac(o: Outcome) -> bool {
    matches!(
        o,
        Outcome::Accepted | Outcome::Failed | Outcome::BridgeRejected | Outcome::Error
    )
}

/// Edge colours by state.
const CANDIDATE: [u8; 4] = [150, 150, 150, 60];
const TREE: [u8; 4] = [70, 200, 90, 255];
const DENSIFY: [u8; 4] = [80, 140, 255, 220];
const INIT: [u8; 4] = [190, 90, 255, 255];
const FAILED: [u8; 4] = [235, 60, 50, 200];

/// The edges `pairs` (image positions) as line segments between the nodes' layout positions.
fn strips(pairs: &[(usize, usize)], at: &[[f32; 2]], rgba: [u8; 4]) -> rerun::LineStrips2D {
    rerun::LineStrips2D::new(pairs.iter().map(|&(a, b)| [at[a], at[b]]))
        .with_colors([rerun::Color::from_unmultiplied_rgba(
            rgba[0], rgba[1], rgba[2], rgba[3],
        )])
        .with_radii([rerun::Radius::new_ui_points(if rgba == CANDIDATE {
            0.5
        } else {
            1.5
        })])
}

/// Node positions without photo positions: a ring of radius 500 with each final component on its
/// own arc (largest first), one empty slot between components.
pub fn ring_layout(n: usize, components: &[Vec<usize>]) -> Vec<[f32; 2]> {
    let mut order: Vec<&Vec<usize>> = components.iter().collect();
    order.sort_by_key(|c| std::cmp::Reverse(c.len()));
    let slots = n + order.len();
    let place = |slot: usize| {
        let t = std::f32::consts::TAU * slot as f32 / slots.max(1) as f32;
        [500.0 * t.cos(), 500.0 * t.sin()]
    };
    let mut at = vec![[0.0f32; 2]; n];
    let mut placed = vec![false; n];
    let mut slot = 0usize;
    for c in order {
        for &i in c {
            if i < n && !placed[i] {
                at[i] = place(slot);
                placed[i] = true;
                slot += 1;
            }
        }
        slot += 1;
    }
    for i in 0..n {
        if !placed[i] {
            at[i] = place(slot);
            slot += 1;
        }
    }
    at
}

/// The viewer layout: the current edge (photos, heat maps, matches) with its outcome and the
/// query's candidate bars on the left, the graph on the right, the counters below.
fn blueprint() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        BarChartView, Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial2DView,
        TextDocumentView, TimePanel, TimeSeriesView, Vertical,
    };
    let side = Vertical::new([
        Spatial2DView::new("current edge: votes and inlier matches")
            .with_origin("edge")
            .into(),
        Horizontal::new([
            TextDocumentView::new("outcome")
                .with_origin("edge/outcome")
                .into(),
            BarChartView::new("the query's candidates (score by rank)")
                .with_origin("candidates")
                .into(),
        ])
        .with_column_shares([3.0, 2.0])
        .into(),
    ])
    .with_row_shares([1.0, 1.0]);
    let top = Horizontal::new([
        side.into(),
        Spatial2DView::new("pose graph").with_origin("graph").into(),
    ])
    .with_column_shares([1.0, 1.0]);
    let root = Vertical::new([
        top.into(),
        TimeSeriesView::new("growth").with_origin("stats").into(),
    ])
    .with_row_shares([3.0, 1.0]);
    Blueprint::new(root)
        .with_auto_views(false)
        .with_time_panel(TimePanel::new().with_timeline("step"))
        .with_selection_panel(
            SelectionPanel::new().with_state(rerun::blueprint::components::PanelState::Collapsed),
        )
        .with_blueprint_panel(
            BlueprintPanel::new().with_state(rerun::blueprint::components::PanelState::Collapsed),
        )
}

/// Logs the pair view of edge (a, b) at the current step.
fn log_pair(
    rec: &rerun::RecordingStream,
    inp: &RecordingInputs,
    a: usize,
    b: usize,
    thumbs: &mut std::collections::HashMap<usize, Option<Thumbnail>>,
) -> Result<()> {
    let mut get = |i: usize| {
        thumbs
            .entry(i)
            .or_insert_with(|| (inp.thumbnail)(i))
            .clone()
    };
    let (ta, tb) = (get(a), get(b));
    let gap = 12.0f32;
    let off = ta.as_ref().map_or(0.0, |t| t.size[0] as f32 + gap);
    rec.log(
        "edge/b",
        &rerun::Transform3D::from_translation([off, 0.0, 0.0]),
    )
    .map_err(err)?;
    for (path, t) in [("edge/a", &ta), ("edge/b", &tb)] {
        match t {
            Some(t) => rec
                .log(
                    format!("{path}/image"),
                    &rerun::EncodedImage::from_file_contents(t.jpeg.clone()),
                )
                .map_err(err)?,
            None => rec
                .log(format!("{path}/image"), &rerun::Clear::flat())
                .map_err(err)?,
        }
    }
    match (inp.patch_votes)(a, b) {
        Some(v) => {
            for (path, t, votes) in [("edge/a", &ta, &v.query), ("edge/b", &tb, &v.partner)] {
                let cell = t.as_ref().map_or([1.0, 1.0], |t| t.cell);
                rec.log(
                    format!("{path}/heat"),
                    &rerun::Transform3D::from_scale([cell[0], cell[1], 1.0]),
                )
                .map_err(err)?;
                rec.log(format!("{path}/heat"), &heat_image(votes))
                    .map_err(err)?;
            }
        }
        None => {
            for path in ["edge/a/heat", "edge/b/heat"] {
                rec.log(path, &rerun::Clear::flat()).map_err(err)?;
            }
        }
    }
    // Inlier matches, keypoints scaled from photo to thumbnail pixels.
    let key = (a.min(b), a.max(b));
    let v = inp.build.verifications.verified(&key)?;
    let v = v.as_deref();
    let (fa, fb) = ((inp.keypoints)(a), (inp.keypoints)(b));
    let mut strips: Vec<[[f32; 2]; 2]> = Vec::new();
    if let (Some(v), Some(fa), Some(fb), Some(ta), Some(tb)) = (v, fa, fb, &ta, &tb) {
        // The verification stores matches (keypoint of the lower, of the higher image).
        let (lo, hi) = if a < b { (&fa, &fb) } else { (&fb, &fa) };
        let scale = |t: &Thumbnail| {
            [
                t.size[0] as f32 / t.original[0].max(1) as f32,
                t.size[1] as f32 / t.original[1].max(1) as f32,
            ]
        };
        let (sa, sb) = (scale(ta), scale(tb));
        for m in &v.inlier_matches {
            let (ka, kb) = (
                lo.keypoints.get(m[0] as usize),
                hi.keypoints.get(m[1] as usize),
            );
            let (Some(ka), Some(kb)) = (ka, kb) else {
                continue;
            };
            let (pa, pb) = if a < b { (ka, kb) } else { (kb, ka) };
            strips.push([
                [pa.x * sa[0], pa.y * sa[1]],
                [off + pb.x * sb[0], pb.y * sb[1]],
            ]);
        }
    }
    rec.log(
        "edge/matches",
        &rerun::LineStrips2D::new(strips)
            .with_colors([rerun::Color::from_unmultiplied_rgba(60, 220, 90, 160)])
            .with_draw_order(20.0),
    )
    .map_err(err)?;
    Ok(())
}

/// Records the growth of `inp.build` into `sink`.
pub fn record(sink: &Sink, inp: &RecordingInputs) -> Result<()> {
    let names = inp.names;
    let build = inp.build;
    let at = inp
        .positions
        .and_then(map_layout)
        .unwrap_or_else(|| ring_layout(names.len(), &build.components));
    let builder = rerun::RecordingStreamBuilder::new("vop");
    let rec = match sink {
        Sink::File(p) => builder.save(p).map_err(err)?,
        Sink::Spawn => builder.spawn().map_err(err)?,
        Sink::Connect(url) => builder.connect_grpc_opts(url.clone()).map_err(err)?,
    };
    blueprint()
        .send(&rec, rerun::blueprint::BlueprintActivation::default())
        .map_err(err)?;
    let level = inp.level;
    // Candidates per query in rank order, and all candidate pairs once.
    let mut by_query: std::collections::HashMap<usize, Vec<(usize, f32)>> =
        std::collections::HashMap::new();
    let mut cand_pairs = std::collections::BTreeSet::new();
    for c in &inp.candidates.pairs {
        by_query.entry(c.query).or_default().push((c.rank, c.score));
        cand_pairs.insert((c.query.min(c.db), c.query.max(c.db)));
    }
    for v in by_query.values_mut() {
        v.sort_by_key(|x| x.0);
    }
    // Fixed per image: position and label (static); colour and size change with the growth.
    rec.log_static(
        "graph/nodes",
        &rerun::Points2D::new(at.iter().copied())
            .with_labels(names.iter().map(String::as_str))
            .with_show_labels(names.len() <= 60),
    )
    .map_err(err)?;
    if level != RerunLevel::Summary {
        let pairs: Vec<(usize, usize)> = cand_pairs.iter().copied().collect();
        rec.log_static("graph/edges/candidates", &strips(&pairs, &at, CANDIDATE))
            .map_err(err)?;
    }
    let mut uf: Vec<usize> = (0..names.len()).collect();
    let mut degree = vec![0usize; names.len()];
    let mut tree: Vec<(usize, usize)> = Vec::new();
    let mut failed: Vec<(usize, usize)> = Vec::new();
    let (mut ransacs, mut skipped, mut n_failed) = (0i64, 0i64, 0i64);
    let n_steps = inp
        .stop_at
        .map_or(build.processed.len(), |k| k.min(build.processed.len()));
    // Graph snapshots: every step (full), the final one (summary), or the accepted steps within
    // the node budget (edges).
    let accepted: Vec<usize> = build
        .processed
        .iter()
        .enumerate()
        .filter(|(_, e)| e.outcome == Outcome::Accepted)
        .map(|(k, _)| k + 1)
        .collect();
    let budget = (NODE_BUDGET / names.len().max(1)).max(2);
    let stride = accepted.len().div_ceil(budget).max(1);
    let snap: std::collections::HashSet<usize> = match level {
        RerunLevel::Full => (0..=n_steps).collect(),
        RerunLevel::Summary => [n_steps].into_iter().collect(),
        RerunLevel::Edges => accepted
            .iter()
            .copied()
            .step_by(stride)
            .chain([0, n_steps])
            .collect(),
    };
    let log_graph = |rec: &rerun::RecordingStream,
                     uf: &mut Vec<usize>,
                     degree: &[usize],
                     tree: &[(usize, usize)],
                     failed: &[(usize, usize)]|
     -> Result<()> {
        let labels: Vec<usize> = (0..names.len()).map(|i| find(uf, i)).collect();
        let nodes = rerun::Points2D::update_fields()
            .with_colors(labels.iter().map(|&l| colour(l)))
            .with_radii(
                degree
                    .iter()
                    .map(|&d| rerun::Radius::new_ui_points(4.0 + 2.0 * (d as f32).sqrt())),
            );
        rec.log("graph/nodes", &nodes).map_err(err)?;
        rec.log("graph/edges/tree", &strips(tree, &at, TREE))
            .map_err(err)?;
        rec.log("graph/edges/failed", &strips(failed, &at, FAILED))
            .map_err(err)?;
        Ok(())
    };
    let log_stats = |rec: &rerun::RecordingStream, uf: &mut Vec<usize>, r: i64, s: i64, f: i64| {
        let mut sizes = std::collections::HashMap::new();
        for i in 0..names.len() {
            *sizes.entry(find(uf, i)).or_insert(0usize) += 1;
        }
        let max = sizes.values().max().copied().unwrap_or(0);
        for (path, v) in [
            ("stats/components", sizes.len() as f64),
            ("stats/max_component", max as f64),
            ("stats/ransacs", r as f64),
            ("stats/skipped", s as f64),
            ("stats/failed", f as f64),
        ] {
            rec.log(path, &rerun::Scalars::single(v)).map_err(err)?;
        }
        Ok::<(), ExportError>(())
    };
    let mut thumbs = std::collections::HashMap::new();
    rec.set_time_sequence("step", 0);
    log_stats(&rec, &mut uf, 0, 0, 0)?;
    if snap.contains(&0) {
        log_graph(&rec, &mut uf, &degree, &tree, &failed)?;
    }
    for (k, e) in build.processed.iter().enumerate().take(n_steps) {
        let step = k + 1;
        rec.set_time_sequence("step", step as i64);
        let pair = (e.a, e.b);
        if ran_ransac(e.outcome) {
            ransacs += 1;
        }
        match e.outcome {
            Outcome::Accepted => {
                let (ra, rb) = (find(&mut uf, e.a), find(&mut uf, e.b));
                uf[ra.max(rb)] = ra.min(rb);
                degree[e.a] += 1;
                degree[e.b] += 1;
                tree.push(pair);
            }
            Outcome::Failed | Outcome::BridgeRejected | Outcome::Error => {
                n_failed += 1;
                failed.push(pair);
            }
            Outcome::Skipped => skipped += 1,
            Outcome::Repeated | Outcome::GaveUp => {}
        }
        log_stats(&rec, &mut uf, ransacs, skipped, n_failed)?;
        rec.log(
            "edge/outcome",
            &rerun::TextDocument::new(outcome_text(step, e, names, build))
                .with_media_type(rerun::MediaType::markdown()),
        )
        .map_err(err)?;
        if level != RerunLevel::Summary {
            let scores: Vec<f64> = by_query
                .get(&e.a)
                .map(|v| v.iter().map(|x| f64::from(x.1)).collect())
                .unwrap_or_default();
            rec.log("candidates/scores", &rerun::BarChart::new(scores))
                .map_err(err)?;
        }
        let pair_view = match level {
            RerunLevel::Summary => false,
            RerunLevel::Edges => ran_ransac(e.outcome),
            RerunLevel::Full => true,
        };
        if pair_view {
            log_pair(&rec, inp, e.a, e.b, &mut thumbs)?;
        }
        if snap.contains(&step) && step != n_steps {
            log_graph(&rec, &mut uf, &degree, &tree, &failed)?;
        }
    }
    if n_steps < build.processed.len() {
        // Stopped early: the graph as it was at that step.
        log_graph(&rec, &mut uf, &degree, &tree, &failed)?;
        rec.flush_blocking().map_err(err)?;
        return Ok(());
    }
    // The final graph, with the densification and initial-pair edges.
    for g in build.extra_edges.iter().chain(&build.init_edges) {
        degree[g.a] += 1;
        degree[g.b] += 1;
    }
    log_graph(&rec, &mut uf, &degree, &tree, &failed)?;
    let pairs = |v: &[vop_graph::builder::GraphEdge]| -> Vec<(usize, usize)> {
        v.iter().map(|g| (g.a, g.b)).collect()
    };
    rec.log(
        "graph/edges/densify",
        &strips(&pairs(&build.extra_edges), &at, DENSIFY),
    )
    .map_err(err)?;
    rec.log(
        "graph/edges/init",
        &strips(&pairs(&build.init_edges), &at, INIT),
    )
    .map_err(err)?;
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
