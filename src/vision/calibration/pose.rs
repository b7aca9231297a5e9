//! The camera's pose over the floor from an accepted fit: decomposed from the
//! homography with the intrinsics, or solved by PnP, so that points above the floor
//! (the robot's dots, the goal ball) can be corrected for their height. It must not
//! fit the homography or choose the markers.

use super::*;

/// Camera pose from the floor homography: `(K, t, [r1 r2 r3])`.
pub(super) type CameraPose = (Matrix3<f64>, Vector3<f64>, Matrix3<f64>);

/// Recovers `(K, t, [r1 r2 r3])` from `image_from_world` at Z = 0 given K.
pub(super) fn decompose(
    image_from_world: &Matrix3<f64>,
    k: &IntrinsicsConfig,
) -> Option<CameraPose> {
    #[rustfmt::skip]
    let km = Matrix3::new(
        k.fx_px, 0.0, k.cx_px,
        0.0, k.fy_px, k.cy_px,
        0.0, 0.0, 1.0,
    );
    let m = geometry::try_inverse3(&km)? * image_from_world;
    let (m1, m2, m3) = (m.column(0), m.column(1), m.column(2));
    let s = 2.0 / (m1.norm() + m2.norm());
    // Points in front of the camera: t_z > 0.
    let s = if m3[2] * s < 0.0 { -s } else { s };
    let r1: Vector3<f64> = m1 * s;
    let r2: Vector3<f64> = m2 * s;
    let t: Vector3<f64> = m3 * s;
    // Orthonormalise r1, r2 symmetrically, then r3 = r1 x r2.
    let r1n = r1.normalize();
    let r2n = r1n.cross(&r2).cross(&r1n).normalize();
    let r3 = r1n.cross(&r2n);
    let r = Matrix3::from_columns(&[r1n, r2n, r3]);
    if r.iter().chain(t.iter()).any(|v| !v.is_finite()) {
        return None;
    }
    Some((km, t, r))
}

/// Camera pose from floor points with known intrinsics by OpenCV's `solvePnP`, on
/// ideal (undistorted) pixels: Levenberg-Marquardt on the reprojection error,
/// started from the homography's decomposition. (IPPE alone was tried: on a
/// near-nadir view its two planar solutions score alike and it picked the mirrored
/// tilt, which put the height correction on the wrong side.)
pub(super) fn pose_by_pnp(
    img: &[Vec2],
    world: &[Vec2],
    k: &IntrinsicsConfig,
    guess: &CameraPose,
) -> Option<CameraPose> {
    use opencv::core::{Mat, Point2d, Point3d, Vector};
    use opencv::prelude::*;
    if img.len() < 4 {
        return None;
    }
    let obj: Vector<Point3d> = world.iter().map(|p| Point3d::new(p.x, p.y, 0.0)).collect();
    let ip: Vector<Point2d> = img.iter().map(|p| Point2d::new(p.x, p.y)).collect();
    let km = Mat::from_slice_2d(&[
        [k.fx_px, 0.0, k.cx_px],
        [0.0, k.fy_px, k.cy_px],
        [0.0, 0.0, 1.0],
    ])
    .ok()?;
    let r0 = &guess.2;
    let rows: Vec<[f64; 3]> = (0..3)
        .map(|i| [r0[(i, 0)], r0[(i, 1)], r0[(i, 2)]])
        .collect();
    let r0m = Mat::from_slice_2d(&rows).ok()?;
    let mut rvec = Mat::default();
    opencv::calib3d::rodrigues_def(&r0m, &mut rvec).ok()?;
    let mut tvec = Mat::from_slice(&[guess.1[0], guess.1[1], guess.1[2]])
        .ok()?
        .reshape(1, 3)
        .ok()?
        .try_clone()
        .ok()?;
    let ok = opencv::calib3d::solve_pnp(
        &obj,
        &ip,
        &km,
        &Mat::default(),
        &mut rvec,
        &mut tvec,
        true,
        opencv::calib3d::SOLVEPNP_ITERATIVE,
    )
    .ok()?;
    if !ok {
        return None;
    }
    let mut rot = Mat::default();
    opencv::calib3d::rodrigues_def(&rvec, &mut rot).ok()?;
    let r = Matrix3::from_fn(|i, j| {
        rot.at_2d::<f64>(i as i32, j as i32)
            .copied()
            .unwrap_or(f64::NAN)
    });
    let t = Vector3::from_fn(|i, _| tvec.at::<f64>(i as i32).copied().unwrap_or(f64::NAN));
    #[rustfmt::skip]
    let kk = Matrix3::new(
        k.fx_px, 0.0, k.cx_px,
        0.0, k.fy_px, k.cy_px,
        0.0, 0.0, 1.0,
    );
    if r.iter().chain(t.iter()).any(|v| !v.is_finite()) || t[2] <= 0.0 {
        return None;
    }
    Some((kk, t, r))
}
