//! What a viewer recording is made of, independent of the rerun SDK (so a binary built without
//! the `rerun` feature still parses `--rerun-level`): the level of detail and the photo thumbnails.

use std::path::Path;

/// How much of the growth a recording holds.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RerunLevel {
    /// Counters, outcome texts and the final graph: a few hundred bytes per image.
    Summary,
    /// Also graph snapshots (at most [`NODE_BUDGET`] node entries in all), the candidate bars and
    /// the pair view (photos, heat maps, inlier matches) of every edge that ran RANSAC.
    #[default]
    Edges,
    /// The graph and the pair view at every step, skipped edges included.
    Full,
}

/// Graph node entries the `edges` level spends on snapshots: snapshots are spread over the
/// accepted steps so that snapshots × images stays below this (a 20 000-image run gets 100).
pub const NODE_BUDGET: usize = 2_000_000;

/// A photo as the viewer shows it: a JPEG thumbnail, its size, the size of the photo it was made
/// from, and the size of one 16 × 16 grid cell in thumbnail pixels (the embedder's layout decides
/// where the patch grid lies on the photo).
#[derive(Debug, Clone)]
pub struct Thumbnail {
    /// JPEG bytes.
    pub jpeg: Vec<u8>,
    /// Thumbnail width and height, pixels.
    pub size: [u32; 2],
    /// The photo's width and height (keypoints are in these pixels).
    pub original: [u32; 2],
    /// Width and height of one patch cell in thumbnail pixels.
    pub cell: [f32; 2],
}

/// A 160-px JPEG thumbnail of the photo at `p` for the viewer, with the patch cell size for an
/// embedder of `layout`; `None` when the photo cannot be read.
pub fn thumbnail(p: &Path, layout: vop_score::preprocess::Layout) -> Option<Thumbnail> {
    let img = vop_io::image_io::load_image(p, vop_io::image_io::DEFAULT_MAX_ALLOC_BYTES).ok()?;
    let original = [img.rgb.width(), img.rgb.height()];
    let t = image::DynamicImage::ImageRgb8(img.rgb).thumbnail(160, 160);
    let size = [t.width(), t.height()];
    let mut jpeg = Vec::new();
    t.write_to(
        &mut std::io::Cursor::new(&mut jpeg),
        image::ImageFormat::Jpeg,
    )
    .ok()?;
    // One cell is 14 input pixels; the photo's content spans (cw, ch) input pixels.
    let (cw, ch) = vop_score::preprocess::content_size(original[0], original[1], layout);
    let cell = [
        14.0 * size[0] as f32 / cw as f32,
        14.0 * size[1] as f32 / ch as f32,
    ];
    Some(Thumbnail {
        jpeg,
        size,
        original,
        cell,
    })
}
