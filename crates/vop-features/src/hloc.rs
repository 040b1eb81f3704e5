//! Local features another tool extracted, in hloc's layout: keypoints N × 2 with the centre of the
//! top-left pixel at (0, 0), descriptors D × N, optional scores N. vop's convention is COLMAP's
//! (that pixel's centre is (0.5, 0.5)) with row-major N × D unit descriptors, so a verifier fed
//! hloc's features matches what COLMAP would match from the same keypoints.

use crate::{Features, Keypoint, DESC_DIM};

/// Why one image's given features cannot be used; `image` is its position in the given list.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum HlocError {
    /// Keypoints not N × 2.
    #[error("image {image}: keypoints must be N × 2, got {shape:?}")]
    Keypoints {
        /// The image's position.
        image: usize,
        /// The array's shape.
        shape: [usize; 2],
    },
    /// Descriptors not D × N, or not vop's D.
    #[error(
        "image {image}: descriptors must be {DESC_DIM} × {n} (D × N, as hloc stores them), got \
         {shape:?}: vop's matcher takes {DESC_DIM}-d descriptors (SIFT, RootSIFT, HardNet, SOSNet)"
    )]
    Descriptors {
        /// The image's position.
        image: usize,
        /// Its number of keypoints.
        n: usize,
        /// The array's shape.
        shape: [usize; 2],
    },
    /// Scores not one per keypoint.
    #[error("image {image}: {got} scores for {n} keypoints")]
    Scores {
        /// The image's position.
        image: usize,
        /// Its number of keypoints.
        n: usize,
        /// The number of scores.
        got: usize,
    },
}

/// One image's features in hloc's layout, row-major: `keypoints` (N × 2 values, shape
/// `kp_shape`), `descriptors` (D × N values, shape `desc_shape`), `scores` (N values or none).
pub struct HlocFeatures<'a> {
    /// Keypoint coordinates, row-major.
    pub keypoints: &'a [f32],
    /// Shape of `keypoints`: [N, 2].
    pub kp_shape: [usize; 2],
    /// Descriptor values, row-major D × N.
    pub descriptors: &'a [f32],
    /// Shape of `descriptors`: [D, N].
    pub desc_shape: [usize; 2],
    /// Detector scores, one per keypoint; none: every keypoint ranks alike.
    pub scores: Option<&'a [f32]>,
    /// Image width and height in pixels.
    pub size: (u32, u32),
}

impl HlocFeatures<'_> {
    /// vop's features of image `image` (its position, for errors): keypoints shifted by half a
    /// pixel, descriptors transposed and L2-normalised, the score standing in for the scale that
    /// ranks keypoints when a cap keeps the strongest.
    pub fn to_features(&self, image: usize) -> Result<Features, HlocError> {
        let [n, two] = self.kp_shape;
        if two != 2 || self.keypoints.len() != n * 2 {
            return Err(HlocError::Keypoints {
                image,
                shape: self.kp_shape,
            });
        }
        if self.desc_shape != [DESC_DIM, n] || self.descriptors.len() != DESC_DIM * n {
            return Err(HlocError::Descriptors {
                image,
                n,
                shape: self.desc_shape,
            });
        }
        if let Some(s) = self.scores.filter(|s| s.len() != n) {
            return Err(HlocError::Scores {
                image,
                n,
                got: s.len(),
            });
        }
        let score = |k: usize| self.scores.map_or(1.0, |s| s[k]);
        let mut descriptors = Vec::with_capacity(n * DESC_DIM);
        let mut keypoints = Vec::with_capacity(n);
        for k in 0..n {
            let col = (0..DESC_DIM).map(|d| self.descriptors[d * n + k]);
            let norm = col.clone().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
            descriptors.extend(col.map(|v| v / norm));
            keypoints.push(Keypoint {
                x: self.keypoints[2 * k] + 0.5,
                y: self.keypoints[2 * k + 1] + 0.5,
                scale: score(k),
                orientation: 0.0,
                response: score(k),
            });
        }
        Ok(Features {
            keypoints,
            descriptors,
            width: self.size.0,
            height: self.size.1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn given<'a>(kp: &'a [f32], desc: &'a [f32], scores: Option<&'a [f32]>) -> HlocFeatures<'a> {
        let n = kp.len() / 2;
        HlocFeatures {
            keypoints: kp,
            kp_shape: [n, 2],
            descriptors: desc,
            desc_shape: [DESC_DIM, n],
            scores,
            size: (640, 480),
        }
    }

    #[test]
    fn hloc_features_become_colmap_convention_unit_rows() {
        // Two keypoints; descriptor column 0 is 3·e0 + 4·e1, column 1 is 2·e5.
        let mut desc = vec![0.0; DESC_DIM * 2];
        desc[0] = 3.0;
        desc[2] = 4.0;
        desc[5 * 2 + 1] = 2.0;
        let f = given(&[0.0, 0.0, 10.0, 20.0], &desc, Some(&[0.9, 0.1]))
            .to_features(3)
            .unwrap();
        assert_eq!((f.keypoints[0].x, f.keypoints[0].y), (0.5, 0.5));
        assert_eq!((f.keypoints[1].x, f.keypoints[1].y), (10.5, 20.5));
        assert_eq!(f.keypoints[1].scale, 0.1);
        assert_eq!(&f.descriptors[..2], &[0.6, 0.8]);
        assert_eq!(f.descriptors[DESC_DIM + 5], 1.0);
        assert_eq!((f.width, f.height), (640, 480));
    }

    #[test]
    fn wrong_shapes_and_short_scores_are_refused_by_image() {
        let desc = vec![1.0; DESC_DIM];
        assert!(matches!(
            given(&[0.0, 0.0], &desc, Some(&[])).to_features(7),
            Err(HlocError::Scores {
                image: 7,
                n: 1,
                got: 0
            })
        ));
        let mut bad = given(&[0.0, 0.0], &desc, None);
        bad.desc_shape = [1, DESC_DIM];
        assert!(bad
            .to_features(2)
            .unwrap_err()
            .to_string()
            .starts_with("image 2: descriptors must be 128 × 1"));
        let mut bad = given(&[0.0, 0.0, 0.0], &desc, None);
        bad.kp_shape = [1, 3];
        assert!(matches!(
            bad.to_features(0),
            Err(HlocError::Keypoints { .. })
        ));
    }
}
