//! Ranking on real fixture photos: a photo's own horizontally shifted crop ranks first, a photo of
//! another scene ranks last, for both built-in embedders and every voting mode.

// Test helpers may unwrap, as the tests themselves do (clippy.toml): a panic fails the test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use image::imageops;
use std::path::Path;
use std::sync::Arc;
use vop_features::{extract, FeatureMemo};
use vop_score::bow::{BowEmbedder, Vocabulary, DEFAULT_WORDS};
use vop_score::builtin::BuiltinEmbedder;
use vop_score::embed::Embedder;
use vop_score::index::{Index, IndexedImage};
use vop_score::preprocess::preprocess;
use vop_score::retrieve::{rank_query, RetrieveConfig};
use vop_score::search::BruteForce;
use vop_score::vote::VoteMode;

fn load(p: &Path) -> image::RgbImage {
    vop_io::image_io::load_image(p, vop_io::image_io::DEFAULT_MAX_ALLOC_BYTES)
        .unwrap()
        .rgb
}

/// Query, its 15 % shifted crop, three photos COLMAP verifies with it (≥ 200 inliers), and a photo
/// of another scene (last).
fn photos() -> Vec<image::RgbImage> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let sc = root.join("sacre_coeur");
    let query = load(&sc.join("93341989_396310999.jpg"));
    let (w, h) = query.dimensions();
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
    imgs
}

fn check_ranking(e: &dyn Embedder, imgs: &[image::RgbImage], quantile: f32, tfidf: bool) {
    let id = e.id();
    let embs: Vec<_> = imgs
        .iter()
        .enumerate()
        .map(|(i, img)| {
            e.embed_named(&format!("i{i}"), img, &preprocess(img, id.layout))
                .unwrap()
        })
        .collect();
    let meta = (0..imgs.len())
        .map(|i| IndexedImage {
            name: format!("i{i}"),
            width: imgs[i].width(),
            height: imgs[i].height(),
            focal_px: None,
            content: None,
        })
        .collect();
    let index = Index::from_embeddings(id.clone(), meta, &embs).unwrap();
    for mode in VoteMode::ALL {
        let cfg = RetrieveConfig {
            mode,
            prefilter: 0,
            tfidf,
            ..Default::default()
        };
        let q = if mode.is_reference() && id.name == "builtin-grad" {
            0.5
        } else {
            quantile
        };
        let tau = vop_score::retrieve::estimate_epsilon(&index, mode, q, 1);
        let ranked = rank_query(&index, &BruteForce::new(&index), 0, &cfg, tau, &|_| true);
        let order: Vec<usize> = ranked.iter().map(|r| r.0).collect();
        assert_eq!(
            order[0], 1,
            "{} {mode:?}: the shifted crop ranks first: {ranked:?}",
            id.name
        );
        assert_eq!(
            *order.last().unwrap(),
            5,
            "{} {mode:?}: the other scene ranks last: {ranked:?}",
            id.name
        );
    }
}

#[test]
fn shifted_crop_ranks_first_and_other_scene_last() {
    check_ranking(&BuiltinEmbedder, &photos(), 0.9, true);
}

#[test]
fn bag_of_words_ranks_the_shifted_crop_first_and_the_other_scene_last() {
    let imgs = photos();
    // The vocabulary is learned from these photos' own features, as `vop index` does.
    let cfg = BowEmbedder::feature_config();
    let feats: Vec<_> = imgs.iter().map(|i| Arc::new(extract(i, &cfg))).collect();
    // Handed to the embedding pass by name, as `vop index` does, instead of extracting twice.
    let memo = Arc::new(FeatureMemo::new());
    for (i, f) in feats.iter().enumerate() {
        memo.put(&format!("i{i}"), &cfg, f.clone());
    }
    let e = BowEmbedder::new(Vocabulary::learn(&feats, DEFAULT_WORDS, 0))
        .unwrap()
        .with_memo(memo.clone());
    // The CLI's defaults for this embedder: ε at the 0.99 quantile, TF-IDF off.
    check_ranking(&e, &imgs, 0.99, false);
    assert!(memo.is_empty(), "every memoised extraction was used");
}
