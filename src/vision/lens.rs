//! The lens model: OpenCV's radial-tangential distortion (`k1, k2, p1, p2, k3`) of
//! `[vision.intrinsics]`, forward (ideal pixel to distorted pixel, in closed form:
//! the simulator's renderer draws with it) and inverse (blob centroids to ideal
//! pinhole pixels with OpenCV's `undistortPointsIter`, before the floor homography).
//!
//! It owns point maths only: it must not touch images, detections or the world.

use opencv::core::{Mat, Point2d, TermCriteria, Vector, CV_64F};
use opencv::prelude::*;

use crate::geometry::Vec2;
use crate::vision::config::IntrinsicsConfig;

/// Intrinsics and distortion, with OpenCV's matrices built once.
#[derive(Debug)]
pub struct Lens {
    k: IntrinsicsConfig,
    camera_matrix: Mat,
    dist_coeffs: Mat,
}

impl Clone for Lens {
    fn clone(&self) -> Self {
        // Building the two small matrices again cannot fail for finite values;
        // `new` has checked them once.
        Self::new(self.k).unwrap_or_else(|_| Self {
            k: self.k,
            camera_matrix: Mat::default(),
            dist_coeffs: Mat::default(),
        })
    }
}

impl Lens {
    pub fn new(k: IntrinsicsConfig) -> Result<Self, opencv::Error> {
        let camera_matrix = Mat::from_slice_2d(&[
            [k.fx_px, 0.0, k.cx_px],
            [0.0, k.fy_px, k.cy_px],
            [0.0, 0.0, 1.0],
        ])?;
        let dist_coeffs = Mat::from_slice(&k.distortion())?.try_clone()?;
        Ok(Self {
            k,
            camera_matrix,
            dist_coeffs,
        })
    }

    pub fn intrinsics(&self) -> &IntrinsicsConfig {
        &self.k
    }

    pub fn camera_matrix(&self) -> &Mat {
        &self.camera_matrix
    }

    /// OpenCV's 1x5 distortion vector.
    pub fn dist_coeffs(&self) -> &Mat {
        &self.dist_coeffs
    }

    /// Distorts normalised image coordinates (OpenCV's model).
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.k.distortion();
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The distorted pixel of an ideal (pinhole) pixel.
    pub fn distort_px(&self, p: Vec2) -> Vec2 {
        let k = &self.k;
        let (x, y) = ((p.x - k.cx_px) / k.fx_px, (p.y - k.cy_px) / k.fy_px);
        let (xd, yd) = self.distort_normalized(x, y);
        Vec2::new(xd * k.fx_px + k.cx_px, yd * k.fy_px + k.cy_px)
    }

    /// The ideal (pinhole) pixels of distorted pixels, by OpenCV's iterative
    /// `undistortPointsIter` run to 1e-12 (its default 5 iterations leave
    /// tenths of a pixel at the corners of a wide-angle lens).
    pub fn undistort_px(&self, pts: &[Vec2]) -> Result<Vec<Vec2>, opencv::Error> {
        if pts.is_empty() || !self.k.has_distortion() {
            return Ok(pts.to_vec());
        }
        let src: Vector<Point2d> = pts.iter().map(|p| Point2d::new(p.x, p.y)).collect();
        let mut dst: Vector<Point2d> = Vector::new();
        let criteria = TermCriteria::new(
            opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS,
            100,
            1e-12,
        )?;
        opencv::calib3d::undistort_points_iter(
            &src,
            &mut dst,
            &self.camera_matrix,
            &self.dist_coeffs,
            &Mat::eye(3, 3, CV_64F)?,
            &self.camera_matrix,
            criteria,
        )?;
        Ok(dst.iter().map(|p| Vec2::new(p.x, p.y)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistort_inverts_distort_and_matches_opencv_projection() {
        let k = IntrinsicsConfig {
            k1: -0.25,
            k2: 0.08,
            p1: 0.001,
            p2: -0.0005,
            k3: 0.0,
            ..IntrinsicsConfig::pinhole(1000.0, 1000.0, 639.5, 359.5)
        };
        let lens = Lens::new(k).unwrap();
        let ideal: Vec<Vec2> = [(0.0, 0.0), (639.5, 359.5), (1250.0, 700.0), (100.0, 650.0)]
            .iter()
            .map(|&(x, y)| Vec2::new(x, y))
            .collect();
        let distorted: Vec<Vec2> = ideal.iter().map(|p| lens.distort_px(*p)).collect();
        // OpenCV's projectPoints agrees with the forward model.
        let obj: Vector<opencv::core::Point3d> = ideal
            .iter()
            .map(|p| {
                opencv::core::Point3d::new((p.x - 639.5) / 1000.0, (p.y - 359.5) / 1000.0, 1.0)
            })
            .collect();
        let mut img: Vector<Point2d> = Vector::new();
        opencv::calib3d::project_points_def(
            &obj,
            &Mat::from_slice(&[0.0f64, 0.0, 0.0]).unwrap(),
            &Mat::from_slice(&[0.0f64, 0.0, 0.0]).unwrap(),
            lens.camera_matrix(),
            lens.dist_coeffs(),
            &mut img,
        )
        .unwrap();
        for (a, b) in distorted.iter().zip(img.iter()) {
            assert!(
                (a.x - b.x).abs() < 1e-6 && (a.y - b.y).abs() < 1e-6,
                "{a:?} {b:?}"
            );
        }
        let back = lens.undistort_px(&distorted).unwrap();
        for (a, b) in ideal.iter().zip(&back) {
            assert!(a.distance(*b) < 1e-6, "{a:?} -> {b:?}");
        }
    }
}
