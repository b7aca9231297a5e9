//! Plane geometry shared by the simulator, vision and planners: points, vectors and
//! rigid 2-D poses, with frames named in identifiers (`robot_in_world`).
//!
//! Units are SI (metres, radians) inside the code; degrees appear only at the edges
//! (config, API, CLI output). The linear algebra is nalgebra's: `Vec2` and `Pose2`
//! convert to its `Vector2` and `Isometry2`, and plane homographies (3x3, used by
//! vision's calibration and the simulated camera) are its `Matrix3`. This module
//! must not know about robots or cameras.

use std::f64::consts::PI;
use std::ops::{Add, Mul, Neg, Sub};

use nalgebra::{Isometry2, Matrix3, Point2, Rotation2, Vector2, Vector3};

/// A point or vector in a plane, in metres unless a name says otherwise.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    pub const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// The unit vector at `angle_rad` from +X, counter-clockwise.
    pub fn from_angle(angle_rad: f64) -> Self {
        Self::new(angle_rad.cos(), angle_rad.sin())
    }

    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }

    pub fn dot(self, other: Vec2) -> f64 {
        self.x * other.x + self.y * other.y
    }

    /// The z component of the 3-D cross product.
    pub fn cross(self, other: Vec2) -> f64 {
        self.x * other.y - self.y * other.x
    }

    /// Angle from +X, counter-clockwise, in (-pi, pi].
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }

    pub fn rotated(self, angle_rad: f64) -> Self {
        (Rotation2::new(angle_rad) * Vector2::from(self)).into()
    }

    pub fn distance(self, other: Vec2) -> f64 {
        (self - other).norm()
    }

    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

impl From<Vec2> for Vector2<f64> {
    fn from(v: Vec2) -> Self {
        Vector2::new(v.x, v.y)
    }
}

impl From<Vector2<f64>> for Vec2 {
    fn from(v: Vector2<f64>) -> Self {
        Vec2::new(v.x, v.y)
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

impl Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}

/// A rigid pose in the plane: the robot's `[x, y, theta]` of the paper. `theta` is
/// the body's heading such that leg 0 points along `theta + 90 deg` (leg 0 along +Y
/// when `theta = 0`, the paper's convention).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Pose2 {
    pub position: Vec2,
    pub theta_rad: f64,
}

impl Pose2 {
    pub const fn new(x_m: f64, y_m: f64, theta_rad: f64) -> Self {
        Self {
            position: Vec2::new(x_m, y_m),
            theta_rad,
        }
    }

    /// `point_in_world = world_from_body.transform(point_in_body)`, where `self` is
    /// the body's pose in the world.
    pub fn transform(&self, point_in_body: Vec2) -> Vec2 {
        (self.isometry() * Point2::from(Vector2::from(point_in_body)))
            .coords
            .into()
    }

    /// The inverse of [`Pose2::transform`].
    pub fn inverse_transform(&self, point_in_world: Vec2) -> Vec2 {
        self.isometry()
            .inverse_transform_point(&Point2::from(Vector2::from(point_in_world)))
            .coords
            .into()
    }

    /// The pose as a rigid transform, `world_from_body`.
    pub fn isometry(&self) -> Isometry2<f64> {
        Isometry2::new(self.position.into(), self.theta_rad)
    }

    pub fn theta_deg(&self) -> f64 {
        self.theta_rad.to_degrees()
    }

    /// `[x_m, y_m, theta_deg]`, as status documents and recordings write a pose.
    pub fn xy_deg(&self) -> [f64; 3] {
        [self.position.x, self.position.y, self.theta_deg()]
    }

    /// Where `later` is from here, in this pose's body frame (x ahead, y left).
    pub fn displacement_in_body(&self, later: Pose2) -> Vec2 {
        (later.position - self.position).rotated(-self.theta_rad)
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let mut a = angle_rad % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    } else if a > PI {
        a -= 2.0 * PI;
    }
    a
}

/// Wraps an angle in degrees to (-180, 180].
pub fn wrap_deg(angle_deg: f64) -> f64 {
    wrap_angle(angle_deg.to_radians()).to_degrees()
}

/// Applies a plane homography to a point; `None` at or behind the line at infinity.
pub fn apply_homography(h: &Matrix3<f64>, p: Vec2) -> Option<Vec2> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    if q.z.abs() < 1e-12 || !q.z.is_finite() {
        return None;
    }
    Some(Vec2::new(q.x / q.z, q.y / q.z))
}

/// The inverse of a 3x3 transform, or `None` when it is numerically singular
/// (its determinant negligible against its largest entry cubed).
pub fn try_inverse3(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let d = m.determinant();
    let scale = m.amax();
    if !d.is_finite() || scale == 0.0 || d.abs() <= 1e-14 * scale * scale * scale {
        return None;
    }
    m.try_inverse()
}

/// An axis-aligned rectangle in the world: the tank floor.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rect {
    pub min: Vec2,
    pub max: Vec2,
}

impl Rect {
    pub fn contains(&self, p: Vec2) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }

    /// `contains` after shrinking every side by `margin_m`.
    pub fn contains_with_margin(&self, p: Vec2, margin_m: f64) -> bool {
        p.x >= self.min.x + margin_m
            && p.x <= self.max.x - margin_m
            && p.y >= self.min.y + margin_m
            && p.y <= self.max.y - margin_m
    }

    pub fn clamp(&self, p: Vec2) -> Vec2 {
        Vec2::new(
            p.x.clamp(self.min.x, self.max.x),
            p.y.clamp(self.min.y, self.max.y),
        )
    }
}

/// The convex hull of points, counter-clockwise (Andrew's monotone chain); fewer
/// than three distinct points give what there is.
pub fn convex_hull(points: &[Vec2]) -> Vec<Vec2> {
    let mut p: Vec<Vec2> = points.iter().copied().filter(|q| q.is_finite()).collect();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let mut hull: Vec<Vec2> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Vec2>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for q in iter {
            while hull.len() >= start + 2 {
                let (a, b) = (hull[hull.len() - 2], hull[hull.len() - 1]);
                if (b - a).cross(*q - a) > 0.0 {
                    break;
                }
                hull.pop();
            }
            hull.push(*q);
        }
        hull.pop();
    }
    hull
}

/// The area of a simple polygon (absolute value of the shoelace sum).
pub fn polygon_area(poly: &[Vec2]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| poly[i].cross(poly[(i + 1) % n]))
        .sum::<f64>()
        .abs()
        / 2.0
}

/// Whether `p` lies inside (or on) a counter-clockwise convex polygon.
pub fn in_convex_polygon(poly: &[Vec2], p: Vec2) -> bool {
    let n = poly.len();
    n >= 3 && (0..n).all(|i| (poly[(i + 1) % n] - poly[i]).cross(p - poly[i]) >= 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transform_round_trips() {
        let robot_in_world = Pose2::new(0.1, -0.2, 0.7);
        let p_body = Vec2::new(0.03, 0.05);
        let p_world = robot_in_world.transform(p_body);
        let back = robot_in_world.inverse_transform(p_world);
        assert!((back - p_body).norm() < 1e-12);
    }

    #[test]
    fn leg_zero_points_along_plus_y_at_theta_zero() {
        // Leg 0 is at body angle 90 deg.
        let leg0_in_body = Vec2::from_angle(90f64.to_radians()) * 0.1;
        let p = Pose2::new(0.0, 0.0, 0.0).transform(leg0_in_body);
        assert!(p.x.abs() < 1e-12 && (p.y - 0.1).abs() < 1e-12);
    }

    #[test]
    fn homographies_invert_and_refuse_singular_ones() {
        #[rustfmt::skip]
        let h = Matrix3::new(
            2.0, 0.3, -1.0,
            0.1, 1.5, 0.2,
            0.0, -0.4, 3.0,
        );
        let inv = try_inverse3(&h).unwrap();
        assert!((h * inv - Matrix3::identity()).amax() < 1e-12);
        let p = Vec2::new(0.3, -0.7);
        let back = apply_homography(&inv, apply_homography(&h, p).unwrap()).unwrap();
        assert!((back - p).norm() < 1e-12);
        #[rustfmt::skip]
        let singular = Matrix3::new(
            1.0, 2.0, 3.0,
            2.0, 4.0, 6.0,
            0.0, 0.0, 1.0,
        );
        assert!(try_inverse3(&singular).is_none());
        // A point that maps to the line at infinity has no image.
        #[rustfmt::skip]
        let to_infinity = Matrix3::new(
            1.0, 0.0, 0.0,
            0.0, 1.0, 0.0,
            1.0, 0.0, 0.0,
        );
        assert!(apply_homography(&to_infinity, Vec2::new(0.0, 5.0)).is_none());
    }

    #[test]
    fn wrap_angle_is_in_range() {
        for k in -20..20 {
            let a = wrap_angle(k as f64 * 0.9);
            assert!(a > -PI - 1e-12 && a <= PI + 1e-12, "{a}");
        }
        assert!((wrap_deg(190.0) + 170.0).abs() < 1e-9);
        assert!((wrap_deg(-190.0) - 170.0).abs() < 1e-9);
    }

    #[test]
    fn convex_hull_area_and_inside() {
        let pts = [
            Vec2::new(0.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(2.0, 2.0),
            Vec2::new(0.0, 2.0),
            Vec2::new(0.5, 0.5),
        ];
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 4, "{h:?}");
        assert!((polygon_area(&h) - 4.0).abs() < 1e-12);
        assert!(in_convex_polygon(&h, Vec2::new(1.0, 1.5)));
        assert!(!in_convex_polygon(&h, Vec2::new(2.5, 1.0)));
        assert!(convex_hull(&pts[..2]).len() == 2);
    }
}
