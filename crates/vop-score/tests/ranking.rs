//! Ranking on real fixture photos: a photo's own horizontally shifted crop ranks first, a photo of
//! another scene ranks last, for the default embedder and both voting conventions.

use image::imageops;
use std::path::Path;
use vop_score::builtin::BuiltinEmbedder;
use vop_score::embed::Embedder;
use vop_score::index::{Index, IndexedImage};
use vop_score::preprocess::preprocess;
use vop_score::retrieve::{rank_query, RetrieveConfig};
use vop_score::search::BruteForce;
use vop_score::vote::VoteMode;

fn load(p: &Path) -> image::RgbImage {
    vop_score::image_io::load_image(p, vop_score::image_io::DEFAULT_MAX_ALLOC_BYTES)
        .unwrap()
        .rgb
}

#[test]
fn shifted_crop_ranks_first_and_other_scene_last() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let sc = root.join("sacre_coeur");
    // Query and three photos that COLMAP's exhaustive matching verifies with it (≥ 200 inliers).
    let query = load(&sc.join("93341989_396310999.jpg"));
    let (w, h) = query.dimensions();
    // 15 % horizontal shift: the crop keeps 85 % of the view.
    let crop = imageops::crop_imm(&query, w * 15 / 100, 0, w * 85 / 100, h).to_image();
    let mut imgs = vec![query, crop];
    imgs.extend(
        [
            "71295362_4051449754.jpg",
            "51091044_3486849416.jpg",
            "17295357_9106075285.jpg",
        ]
        .iter()
        .map(|n| load(&sc.join(n))),
    );
    imgs.push(load(&root.join("fountain/0005.jpg")));
    let e = BuiltinEmbedder;
    let id = e.id();
    let embs: Vec<_> = imgs
        .iter()
        .map(|i| {
            e.embed_batch(&[preprocess(i, id.layout)])
                .unwrap()
                .remove(0)
        })
        .collect();
    let meta = (0..imgs.len())
        .map(|i| IndexedImage {
            name: format!("i{i}"),
            width: imgs[i].width(),
            height: imgs[i].height(),
            focal_px: None,
        })
        .collect();
    let index = Index::from_embeddings(id, meta, &embs).unwrap();
    for mode in VoteMode::ALL {
        let cfg = RetrieveConfig {
            mode,
            prefilter: 0,
            ..Default::default()
        };
        let tau = vop_score::retrieve::estimate_epsilon(
            &index,
            mode,
            if mode.is_reference() { 0.5 } else { 0.9 },
            1,
        );
        let ranked = rank_query(&index, &BruteForce::new(&index), 0, &cfg, tau, &|_| true);
        let order: Vec<usize> = ranked.iter().map(|r| r.0).collect();
        assert_eq!(
            order[0], 1,
            "{mode:?}: the shifted crop ranks first: {ranked:?}"
        );
        assert_eq!(
            *order.last().unwrap(),
            5,
            "{mode:?}: the other scene ranks last: {ranked:?}"
        );
    }
}
