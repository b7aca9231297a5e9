//! Fiducial floor tags: OpenCV's aruco module (contrib, `opencv` crate feature
//! `aruco`) finds ArUco / AprilTag tags in a frame and gives each one's id and four
//! sub-pixel corners; [`tag_cells`] reads a tag's bit pattern from the same
//! dictionary, so the simulator's renderer draws exactly the tags OpenCV decodes.
//!
//! It owns detection only: matching ids to `[vision.floor_tags]` and the floor fit
//! are `vision::calibration`'s, undistortion is `vision::lens`'s. It must not hold
//! state between frames.

use opencv::aruco;
use opencv::core::{Mat, Point2f, Ptr, Vector};
use opencv::prelude::*;

use crate::geometry::Vec2;
use crate::vision::config::TagDictionary;

/// A failure of OpenCV's aruco module (a bad frame, an unknown id).
#[derive(Debug, thiserror::Error)]
pub enum TagError {
    #[error("tag id {id} is not in the {dictionary} dictionary (ids 0..{size})")]
    UnknownId {
        id: u32,
        dictionary: &'static str,
        size: u32,
    },
    #[error("opencv aruco: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// One tag seen in a frame: its id and its corners in the image, in OpenCV's
/// order (the printed tag's top-left, top-right, bottom-right, bottom-left).
#[derive(Debug, Clone, PartialEq)]
pub struct TagDetection {
    pub id: u32,
    pub corners_px: [Vec2; 4],
}

/// OpenCV's predefined dictionary (also the ChArUco boards' of `calibrate-camera`).
pub fn predefined(d: TagDictionary) -> Result<Ptr<aruco::Dictionary>, TagError> {
    let name = match d {
        TagDictionary::Apriltag36h11 => aruco::PREDEFINED_DICTIONARY_NAME::DICT_APRILTAG_36h11,
        TagDictionary::Aruco4x4_50 => aruco::PREDEFINED_DICTIONARY_NAME::DICT_4X4_50,
        TagDictionary::Aruco6x6_250 => aruco::PREDEFINED_DICTIONARY_NAME::DICT_6X6_250,
    };
    Ok(aruco::get_predefined_dictionary(name)?)
}

/// Finds the tags of one dictionary in frames.
pub struct TagDetector {
    dictionary: Ptr<aruco::Dictionary>,
    params: Ptr<aruco::DetectorParameters>,
    grey: Mat,
}

impl TagDetector {
    /// A detector with sub-pixel corner refinement.
    pub fn new(d: TagDictionary) -> Result<Self, TagError> {
        let mut params = aruco::DetectorParameters::create()?;
        params.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
        Ok(Self {
            dictionary: predefined(d)?,
            params,
            grey: Mat::default(),
        })
    }

    /// The tags in a BGR (or grey) frame, sorted by id.
    pub fn detect(&mut self, image: &Mat) -> Result<Vec<TagDetection>, TagError> {
        let grey = if image.channels() == 3 {
            opencv::imgproc::cvt_color(image, &mut self.grey, opencv::imgproc::COLOR_BGR2GRAY, 0)?;
            &self.grey
        } else {
            image
        };
        let mut corners = Vector::<Vector<Point2f>>::new();
        let mut ids = Vector::<i32>::new();
        let mut rejected = Vector::<Vector<Point2f>>::new();
        aruco::detect_markers(
            grey,
            &self.dictionary,
            &mut corners,
            &mut ids,
            &self.params,
            &mut rejected,
        )?;
        let mut out = Vec::with_capacity(ids.len());
        for (id, c) in ids.iter().zip(corners.iter()) {
            if c.len() != 4 || id < 0 {
                continue;
            }
            let p = |k: usize| -> Result<Vec2, TagError> {
                let q = c.get(k)?;
                Ok(Vec2::new(q.x as f64, q.y as f64))
            };
            out.push(TagDetection {
                id: id as u32,
                corners_px: [p(0)?, p(1)?, p(2)?, p(3)?],
            });
        }
        out.sort_by_key(|t| t.id);
        Ok(out)
    }
}

/// A tag's cells as printed, row by row from its top-left: `n x n` with
/// `n = bits + 2` (the one-cell black border included); `true` is white.
pub fn tag_cells(d: TagDictionary, id: u32) -> Result<(usize, Vec<bool>), TagError> {
    if id >= d.size() {
        return Err(TagError::UnknownId {
            id,
            dictionary: d.name(),
            size: d.size(),
        });
    }
    let dict = predefined(d)?;
    let n = d.bits() as i32 + 2;
    let mut img = Mat::default();
    aruco::draw_marker(&dict, id as i32, n, &mut img, 1)?;
    let mut cells = Vec::with_capacity((n * n) as usize);
    for r in 0..n {
        for c in 0..n {
            cells.push(*img.at_2d::<u8>(r, c)? > 127);
        }
    }
    Ok((n as usize, cells))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_have_a_black_border_and_differ_by_id() {
        let (n, a) = tag_cells(TagDictionary::Apriltag36h11, 0).unwrap();
        let (_, b) = tag_cells(TagDictionary::Apriltag36h11, 1).unwrap();
        assert_eq!(n, 8);
        for k in 0..n {
            assert!(!a[k] && !a[(n - 1) * n + k] && !a[k * n] && !a[k * n + n - 1]);
        }
        assert_ne!(a, b);
        assert!(a.iter().any(|c| *c), "some white bits");
        assert!(tag_cells(TagDictionary::Aruco4x4_50, 50).is_err());
    }
}
