//! The mapper settings a scene needs to start. COLMAP's incremental mapper picks its initial pair
//! itself, with criteria (100 inliers, 16°, forward motion below 0.95) that some scenes meet with
//! no pair — a street walked forward, a few photos with short baselines. For such a scene vop
//! knows a verified pair that can start it; this module words that pair and the criteria it needs
//! as the `colmap mapper` flags and the pycolmap options a user passes by hand. A start pair holds
//! for its scene only (COLMAP starts every model of a run from `init_image_id1/2`), so the scene
//! is mapped alone: its photos are part of the settings.

use serde::Serialize;
use std::fmt::Write;
use vop_graph::init_pair::ComponentInit;
use vop_graph::pose::InitCriteria;
use vop_graph::BuildResult;

/// How to start one scene that COLMAP's default initial-pair rule does not start.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapperStart {
    /// The scene's label (as in `--scenes`), when it has one.
    pub scene: Option<usize>,
    /// Photos in the scene.
    pub scene_size: usize,
    /// The scene's photos, sorted: COLMAP's `--image_list_path` lines, pycolmap's `image_names`.
    pub scene_images: Vec<String>,
    /// The initial pair, by name.
    pub images: [String; 2],
    /// Their image ids in the COLMAP database the run read or wrote, when it had one. Printed
    /// for inspection, not passed: naming them as `init_image_id1/2` started lund from that pair
    /// and registered 2 of 29 where COLMAP's own choice under the same criteria registered 29
    /// (docs/evaluation.md), and it makes every model of a multi-model run start there.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub image_ids: Option<[i64; 2]>,
    /// `Mapper.init_min_num_inliers` that admits the pair.
    pub init_min_num_inliers: usize,
    /// `Mapper.init_min_tri_angle` that admits it, degrees.
    pub init_min_tri_angle: f64,
    /// `Mapper.init_max_forward_motion` that admits it.
    pub init_max_forward_motion: f64,
    /// Registration and triangulation looser than COLMAP's defaults, for a scene no pair starts
    /// even at COLMAP's relaxed criteria (a forward-moving sequence: its next photos see points
    /// under 1.5° and poses under 30 inliers, so the default mapper stalls after the start).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub registration: Option<Registration>,
    /// Keep every camera's focal length and distortion as COLMAP read them from EXIF
    /// (`Mapper.ba_refine_focal_length 0`, `Mapper.ba_refine_extra_params 0`): set for a scene
    /// with the looser registration whose photos all have an EXIF focal length. On the thin graph
    /// of a forward street, bundle adjustment otherwise bends the intrinsics until the street
    /// splits into models (opensfm_lund: 16 + 14 photos on some seeds; 29 of 29 with them kept;
    /// docs/evaluation.md).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub keep_intrinsics: bool,
}

/// `Mapper.abs_pose_min_num_inliers`, `Mapper.abs_pose_min_inlier_ratio`,
/// `Mapper.filter_min_tri_angle` and `Mapper.tri_min_angle` (COLMAP's defaults 30, 0.25, 1.5°,
/// 1.5°).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Registration {
    /// `Mapper.abs_pose_min_num_inliers`.
    pub abs_pose_min_num_inliers: usize,
    /// `Mapper.abs_pose_min_inlier_ratio`.
    pub abs_pose_min_inlier_ratio: f64,
    /// `Mapper.filter_min_tri_angle`, degrees.
    pub filter_min_tri_angle: f64,
    /// `Mapper.tri_min_angle`, degrees.
    pub tri_min_angle: f64,
}

/// What `vop.reconstruct` relaxes for a component whose default mapping stalls, and what a
/// forward-moving scene's printed start carries. Measured on opensfm_lund (the tuning set: see
/// docs/evaluation.md, "Which set tuned what").
pub const FORWARD_REGISTRATION: Registration = Registration {
    abs_pose_min_num_inliers: 15,
    abs_pose_min_inlier_ratio: 0.1,
    filter_min_tri_angle: 0.5,
    tri_min_angle: 0.5,
};

impl MapperStart {
    /// The `colmap mapper` flags.
    pub fn colmap_flags(&self) -> String {
        let mut s = format!(
            "--Mapper.init_min_num_inliers {} --Mapper.init_min_tri_angle {} \
             --Mapper.init_max_forward_motion {}",
            self.init_min_num_inliers, self.init_min_tri_angle, self.init_max_forward_motion
        );
        if let Some(r) = self.registration {
            let _ = write!(
                s,
                " --Mapper.abs_pose_min_num_inliers {} --Mapper.abs_pose_min_inlier_ratio {} \
                 --Mapper.filter_min_tri_angle {} --Mapper.tri_min_angle {}",
                r.abs_pose_min_num_inliers,
                r.abs_pose_min_inlier_ratio,
                r.filter_min_tri_angle,
                r.tri_min_angle
            );
        }
        if self.keep_intrinsics {
            s.push_str(" --Mapper.ba_refine_focal_length 0 --Mapper.ba_refine_extra_params 0");
        }
        s
    }

    /// The same as pycolmap `IncrementalPipelineOptions` assignments on `opts`, the scene's
    /// photos included.
    pub fn pycolmap(&self) -> String {
        let names = serde_json::to_string(&self.scene_images).unwrap_or_default();
        let mut s = format!(
            "opts.image_names = {names}; opts.mapper.init_min_num_inliers = {}; \
             opts.mapper.init_min_tri_angle = {}; opts.mapper.init_max_forward_motion = {}",
            self.init_min_num_inliers, self.init_min_tri_angle, self.init_max_forward_motion
        );
        if let Some(r) = self.registration {
            let _ = write!(
                s,
                "; opts.mapper.abs_pose_min_num_inliers = {}; \
                 opts.mapper.abs_pose_min_inlier_ratio = {}; opts.mapper.filter_min_tri_angle = {}; \
                 opts.triangulation.min_angle = {}",
                r.abs_pose_min_num_inliers,
                r.abs_pose_min_inlier_ratio,
                r.filter_min_tri_angle,
                r.tri_min_angle
            );
        }
        if self.keep_intrinsics {
            s.push_str(
                "; opts.ba_refine_focal_length = False; opts.ba_refine_extra_params = False",
            );
        }
        s
    }
}

/// The start of every scene whose initial pair needs COLMAP's relaxed criteria, or that has
/// none COLMAP would take even relaxed but a verified pair with a pose (`mapper_hint`). `labels`
/// are the photos' scene labels (`scenes::labels`). No image ids yet: [`with_image_ids`].
pub fn mapper_starts(
    names: &[String],
    build: &BuildResult,
    labels: &[Option<usize>],
) -> Vec<MapperStart> {
    let default = InitCriteria::default();
    build
        .inits
        .iter()
        .filter_map(|i| start_of(i, &default))
        .map(
            |Start {
                 size,
                 pair: (a, b),
                 criteria: crit,
                 forward,
             }| {
                let (na, nb) = (names[a].clone(), names[b].clone());
                let mut scene_images: Vec<String> = build
                    .components
                    .iter()
                    .find(|c| c.contains(&a))
                    .map(|c| c.iter().map(|&v| names[v].clone()).collect())
                    .unwrap_or_default();
                scene_images.sort();
                MapperStart {
                    scene: labels.get(a).copied().flatten(),
                    scene_size: size,
                    scene_images,
                    images: [na, nb],
                    image_ids: None,
                    init_min_num_inliers: crit.0,
                    init_min_tri_angle: crit.1,
                    init_max_forward_motion: crit.2,
                    registration: forward.then_some(FORWARD_REGISTRATION),
                    keep_intrinsics: false,
                }
            },
        )
        .collect()
}

/// Sets `keep_intrinsics` on each start with the looser registration whose photos all have an
/// EXIF focal length (`focal_known`, by name).
pub fn with_known_focal(starts: &mut [MapperStart], focal_known: &dyn Fn(&str) -> bool) {
    for s in starts {
        s.keep_intrinsics =
            s.registration.is_some() && s.scene_images.iter().all(|n| focal_known(n));
    }
}

/// Sets each start's `image_ids` from `ids` (a name's image id in the run's COLMAP database);
/// a pair with either id unknown gets none rather than half a pair.
pub fn with_image_ids(starts: &mut [MapperStart], ids: &dyn Fn(&str) -> Option<i64>) {
    for s in starts {
        s.image_ids = ids(&s.images[0])
            .zip(ids(&s.images[1]))
            .map(|(x, y)| [x, y]);
    }
}

/// A scene's size, start pair and (inliers, angle, forward motion) criteria.
struct Start {
    size: usize,
    pair: (usize, usize),
    criteria: (usize, f64, f64),
    /// No pair starts it even at COLMAP's relaxed criteria: it needs the looser registration.
    forward: bool,
}

/// The start of a scene, when it needs one.
fn start_of(i: &ComponentInit, default: &InitCriteria) -> Option<Start> {
    match (i.relaxation, i.pair, &i.mapper_hint) {
        (Some(0), _, _) => None,
        (Some(step), Some(pair), _) => {
            let c = default.relaxed(step);
            Some(Start {
                size: i.size,
                pair,
                criteria: (c.min_inliers, c.min_tri_angle_deg, c.max_forward_motion),
                forward: false,
            })
        }
        (_, _, Some(h)) => Some(Start {
            size: i.size,
            pair: h.pair,
            criteria: (
                h.init_min_num_inliers,
                h.init_min_tri_angle,
                h.init_max_forward_motion,
            ),
            forward: true,
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vop_graph::init_pair::MapperHint;

    fn init(relaxation: Option<usize>, pair: Option<(usize, usize)>) -> ComponentInit {
        ComponentInit {
            first_image: 0,
            size: 3,
            pair,
            inliers: None,
            tri_angle_deg: None,
            forward_motion: None,
            relaxation,
            source: None,
            ransacs: 0,
            mapper_hint: None,
            angle_histogram: Vec::new(),
        }
    }

    #[test]
    fn only_scenes_the_default_rule_cannot_start_get_a_start() {
        let names: Vec<String> = ["a.jpg", "b.jpg", "c.jpg"].map(String::from).to_vec();
        let labels = [Some(0); 3];
        let mut hinted = init(None, None);
        hinted.mapper_hint = Some(MapperHint {
            pair: (0, 2),
            init_min_num_inliers: 54,
            init_min_tri_angle: 3.1,
            init_max_forward_motion: 1.0,
        });
        let mut build = BuildResult {
            components: vec![vec![0, 1, 2]],
            inits: vec![
                init(Some(0), Some((0, 1))),
                init(Some(3), Some((1, 2))),
                hinted,
            ],
            ..Default::default()
        };
        let ids = |n: &str| (n != "c.jpg").then_some(if n == "a.jpg" { 7 } else { 9 });
        let mut starts = mapper_starts(&names, &build, &labels);
        with_image_ids(&mut starts, &ids);
        assert_eq!(
            starts.len(),
            2,
            "the scene that starts by default needs nothing"
        );
        // Step 3 of COLMAP's relaxation: inliers halved twice, the angle once.
        assert_eq!(starts[0].images, ["b.jpg".to_string(), "c.jpg".to_string()]);
        assert_eq!(
            (starts[0].init_min_num_inliers, starts[0].init_min_tri_angle),
            (25, 8.0)
        );
        // c.jpg has no id: no ids printed rather than a wrong one.
        assert_eq!(starts[0].image_ids, None);
        assert!(!starts[0].colmap_flags().contains("init_image_id"));
        assert!(!starts[0].pycolmap().contains("init_image_id"));
        assert_eq!(starts[1].image_ids, None);
        build.inits[1].pair = Some((0, 1));
        let mut with_ids = mapper_starts(&names, &build, &labels);
        with_image_ids(&mut with_ids, &ids);
        assert_eq!(with_ids[0].image_ids, Some([7, 9]));
        // The ids are known now, and still not passed (see `image_ids`).
        assert_eq!(
            with_ids[0].colmap_flags(),
            "--Mapper.init_min_num_inliers 25 --Mapper.init_min_tri_angle 8 \
             --Mapper.init_max_forward_motion 0.95"
        );
        let py = with_ids[0].pycolmap();
        assert!(
            py.starts_with(r#"opts.image_names = ["a.jpg","b.jpg","c.jpg"]; "#),
            "{py}"
        );
        assert!(!py.contains("init_image_id"), "{py}");
        assert_eq!(with_ids[0].scene, Some(0));
        assert_eq!(with_ids[1].init_max_forward_motion, 1.0);
        // Only the scene no relaxed criterion starts gets the looser registration.
        assert_eq!(with_ids[0].registration, None);
        assert_eq!(with_ids[1].registration, Some(FORWARD_REGISTRATION));
        assert!(with_ids[1].colmap_flags().contains(
            "--Mapper.abs_pose_min_num_inliers 15 --Mapper.abs_pose_min_inlier_ratio 0.1"
        ));
        assert!(with_ids[1]
            .pycolmap()
            .contains("opts.triangulation.min_angle = 0.5"));
        // EXIF intrinsics are kept only for the forward scene, and only when every photo has a
        // focal length.
        assert!(!with_ids[1].colmap_flags().contains("ba_refine"));
        with_known_focal(&mut with_ids, &|_| true);
        assert!(!with_ids[0].keep_intrinsics, "not a forward scene");
        assert!(with_ids[1].keep_intrinsics);
        assert!(with_ids[1]
            .colmap_flags()
            .ends_with("--Mapper.ba_refine_focal_length 0 --Mapper.ba_refine_extra_params 0"));
        assert!(with_ids[1]
            .pycolmap()
            .ends_with("opts.ba_refine_focal_length = False; opts.ba_refine_extra_params = False"));
        let first = with_ids[1].scene_images[0].clone();
        with_known_focal(&mut with_ids, &|n| n != first);
        assert!(!with_ids[1].keep_intrinsics, "one photo without EXIF focal");
    }
}
