//! Pinhole camera maths for the simulated camera: intrinsics and the camera's
//! mount over the floor (world Z up), projection of world points, the homography
//! of a horizontal plane, and the exact image conics of horizontal discs and of
//! spheres, whose centres are the sub-pixel ground truth of marker centroids.
//!
//! It is geometry only (nalgebra): it must not draw, read configs or know what is
//! in the scene.

use nalgebra::{Matrix3, Vector3};

use crate::geometry::{self, Vec2};

/// Where the camera sits: its centre `height_m` above the floor, its optical axis
/// `tilt_deg` from the vertical, pointing along `azimuth_deg` (from +Y
/// counter-clockwise; 0: it sits on the -Y side and looks towards +Y) at the floor
/// point `look_at_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    pub height_m: f64,
    pub tilt_deg: f64,
    pub azimuth_deg: f64,
    pub look_at_m: [f64; 2],
}

/// The camera's geometry: intrinsics and its pose over the floor (world Z up).
#[derive(Debug, Clone, PartialEq)]
pub struct PinholeCamera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Rows: the camera's x (right), y (down) and z (forward) axes in the world.
    pub cam_from_world: Matrix3<f64>,
    /// Camera centre in the world.
    pub center_in_world: Vector3<f64>,
}

impl PinholeCamera {
    /// A camera with focal lengths `fx`, `fy` and principal point `(cx, cy)` (pixels)
    /// on `mount`.
    pub fn mounted(fx: f64, fy: f64, cx: f64, cy: f64, mount: &Mount) -> Self {
        let tilt = mount.tilt_deg.to_radians();
        let az = mount.azimuth_deg.to_radians();
        // Horizontal viewing direction: +Y rotated by the azimuth.
        let dir = Vector3::new(-az.sin(), az.cos(), 0.0);
        let look = Vector3::new(mount.look_at_m[0], mount.look_at_m[1], 0.0);
        let back = mount.height_m * tilt.tan();
        let center = Vector3::new(look.x - dir.x * back, look.y - dir.y * back, mount.height_m);
        let z = (look - center).normalize();
        let x = dir.cross(&Vector3::z()).normalize();
        let y = z.cross(&x);
        Self {
            fx,
            fy,
            cx,
            cy,
            cam_from_world: Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]),
            center_in_world: center,
        }
    }

    pub fn k(&self) -> Matrix3<f64> {
        #[rustfmt::skip]
        let k = Matrix3::new(
            self.fx, 0.0, self.cx,
            0.0, self.fy, self.cy,
            0.0, 0.0, 1.0,
        );
        k
    }

    pub fn k_inv(&self) -> Matrix3<f64> {
        #[rustfmt::skip]
        let k_inv = Matrix3::new(
            1.0 / self.fx, 0.0, -self.cx / self.fx,
            0.0, 1.0 / self.fy, -self.cy / self.fy,
            0.0, 0.0, 1.0,
        );
        k_inv
    }

    /// A world point `[x_m, y_m, z_m]` in camera coordinates.
    pub fn to_camera(&self, p: [f64; 3]) -> Vector3<f64> {
        self.cam_from_world * (Vector3::from(p) - self.center_in_world)
    }

    /// Pixel of a world point (x right, y down; integer values are pixel centres),
    /// or `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        let c = self.to_camera(p);
        if c.z <= 1e-9 {
            return None;
        }
        Some((self.fx * c.x / c.z + self.cx, self.fy * c.y / c.z + self.cy))
    }

    /// Whether the ray through pixel `(u, v)` goes down (only those meet the floor).
    pub fn ray_goes_down(&self, u: f64, v: f64) -> bool {
        let d = self.k_inv() * Vector3::new(u, v, 1.0);
        // World z component of the ray: (R^T d).z.
        self.cam_from_world.column(2).dot(&d) < -1e-9
    }

    /// The homography from points `(X, Y)` of the plane `Z = height_m` to pixels.
    pub fn image_from_plane(&self, height_m: f64) -> Matrix3<f64> {
        let r = &self.cam_from_world;
        let t = r.column(2) * height_m - r * self.center_in_world;
        self.k() * Matrix3::from_columns(&[r.column(0).clone_owned(), r.column(1).clone_owned(), t])
    }

    /// The image conic (inside negative) of a horizontal disc.
    pub fn disc_conic(&self, center: Vec2, radius_m: f64, height_m: f64) -> Option<Matrix3<f64>> {
        let g_inv = geometry::try_inverse3(&self.image_from_plane(height_m))?;
        let (a, b) = (center.x, center.y);
        #[rustfmt::skip]
        let c0 = Matrix3::new(
            1.0, 0.0, -a,
            0.0, 1.0, -b,
            -a, -b, a * a + b * b - radius_m * radius_m,
        );
        Some(g_inv.transpose() * c0 * g_inv)
    }

    /// The image conic (inside negative) of a sphere's silhouette.
    pub fn sphere_conic(&self, center: [f64; 3], radius_m: f64) -> Option<Matrix3<f64>> {
        let s = self.to_camera(center);
        let s2 = s.norm_squared();
        if s.z <= radius_m || s2 <= radius_m * radius_m {
            return None;
        }
        let k = s2 - radius_m * radius_m;
        let q = Matrix3::identity() * k - s * s.transpose();
        let ki = self.k_inv();
        Some(ki.transpose() * q * ki)
    }
}

/// Centre of an image conic (the centroid of the ellipse it bounds).
pub fn conic_center(q: &Matrix3<f64>) -> Option<(f64, f64)> {
    let d = q[(0, 0)] * q[(1, 1)] - q[(0, 1)] * q[(0, 1)];
    if d.abs() < 1e-300 {
        return None;
    }
    let x = (-q[(0, 2)] * q[(1, 1)] + q[(1, 2)] * q[(0, 1)]) / d;
    let y = (-q[(1, 2)] * q[(0, 0)] + q[(0, 2)] * q[(0, 1)]) / d;
    Some((x, y))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nadir() -> PinholeCamera {
        PinholeCamera::mounted(
            1000.0,
            1000.0,
            639.5,
            359.5,
            &Mount {
                height_m: 1.0,
                tilt_deg: 0.0,
                azimuth_deg: 0.0,
                look_at_m: [0.0, 0.0],
            },
        )
    }

    #[test]
    fn the_plane_homography_agrees_with_projection() {
        let cam = PinholeCamera::mounted(
            900.0,
            910.0,
            600.0,
            350.0,
            &Mount {
                height_m: 1.1,
                tilt_deg: 30.0,
                azimuth_deg: 20.0,
                look_at_m: [0.05, -0.02],
            },
        );
        for h in [0.0, 0.04] {
            let g = cam.image_from_plane(h);
            for p in [Vec2::new(0.1, 0.2), Vec2::new(-0.3, 0.05)] {
                let (u, v) = cam.project([p.x, p.y, h]).unwrap();
                let q = geometry::apply_homography(&g, p).unwrap();
                assert!(
                    (q.x - u).abs() < 1e-9 && (q.y - v).abs() < 1e-9,
                    "{q:?} {u} {v}"
                );
            }
        }
        // The look-at point is on the optical axis.
        let (u, v) = cam.project([0.05, -0.02, 0.0]).unwrap();
        assert!((u - 600.0).abs() < 1e-9 && (v - 350.0).abs() < 1e-9);
    }

    #[test]
    fn sphere_silhouette_centre_is_off_the_projection_away_from_nadir() {
        let cam = nadir();
        let c = [0.0, 0.0, 0.1];
        let (u, v) = conic_center(&cam.sphere_conic(c, 0.02).unwrap()).unwrap();
        let p = cam.project(c).unwrap();
        assert!((u - p.0).abs() < 1e-9 && (v - p.1).abs() < 1e-9);
        // Off-axis the silhouette's centre lies further out than the centre's image.
        let c = [0.3, 0.0, 0.1];
        let (u, _) = conic_center(&cam.sphere_conic(c, 0.02).unwrap()).unwrap();
        let p = cam.project(c).unwrap();
        assert!(u > p.0 + 0.01, "{u} vs {}", p.0);
        assert!(cam.sphere_conic([0.0, 0.0, 1.0], 0.02).is_none());
        assert!(cam.ray_goes_down(10.0, 10.0));
    }
}
