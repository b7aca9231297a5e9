//! What a floor fit knows about its own error away from its markers: whether it
//! can see its error at all (*verified*), and an upper estimate of the world error
//! anywhere on the tank floor, from leave-one-site-out refits.
//!
//! A *site* is one independent check of the fit: a floor disc, or a floor tag
//! (its four corners sit a few centimetres apart and move together, so they count
//! once). A fit is unverified when it has no points to spare (four points fit any
//! homography exactly: its 0.00 mm residual proves nothing), when fewer than three
//! sites are in it, when some site cannot be left out (the others no longer fix a
//! homography), or when its sites span too little of the floor to say anything
//! about the far corners. Otherwise each site is left out in turn and the fit
//! redone on the others. The bound is the sum of three times the refits'
//! jackknife spread at the floor's points (corners and edges included: it grows
//! with distance from the sites and with any lens error the homography cannot
//! absorb), the refits' worst miss at their left-out site (the leave-one-out
//! residual: how wrong a fit is where it had no marker) and the fit's worst
//! residual (the misfit no refit removes, present all over the floor). With the
//! leave-one-out miss as a lower limit instead of a term, a fit through the
//! right lens model fell 10 % short of the truth at the tank's corners (a disc's centroid is not quite its
//! centre's image, the same way at every disc, which no refit sees).
//!
//! It owns that check and nothing else: it must not accept or refuse a fit (the
//! caller does), and it runs once per fit (one small DLT per site), never per
//! frame without a fit or per pixel.

use crate::geometry::{convex_hull, polygon_area, Rect, Vec2};

use super::{fit_homography_dlt, is_degenerate, minimal_set_degenerate, Homography};

/// The part of the floor the sites' convex hull must cover for the fit to speak
/// for the floor's corners.
pub const MIN_FLOOR_SPAN: f64 = 0.25;

/// The jackknife spread's multiple in the bound (about three standard errors).
pub const SPREAD_FACTOR: f64 = 3.0;

/// Floor points per side at which the refits are compared (corners and edges
/// included).
const FLOOR_GRID: usize = 5;

/// The points of an accepted fit (its inliers), each with its site.
#[derive(Debug, Clone, Copy)]
pub struct FitPoints<'a> {
    /// Ideal pixels.
    pub img: &'a [Vec2],
    /// World metres.
    pub world: &'a [Vec2],
    /// Site index of each point.
    pub site: &'a [usize],
    /// Names of the sites, by site index.
    pub site_names: &'a [String],
}

/// What the fit knows about its error over the floor.
#[derive(Debug, Clone, PartialEq)]
pub struct FloorCheck {
    /// The upper estimate of the world error anywhere on `floor`, millimetres;
    /// `None` when unverified.
    pub floor_error_mm: Option<f64>,
    /// Why the fit cannot see its own error (`None`: verified).
    pub unverified: Option<String>,
    /// The largest leave-one-site-out residual, millimetres (`None`: unverified).
    pub loo_max_mm: Option<f64>,
    /// The largest jackknife spread of the refits over the floor, millimetres.
    pub spread_mm: Option<f64>,
}

impl FloorCheck {
    fn unverified(reason: String) -> Self {
        Self {
            floor_error_mm: None,
            unverified: Some(reason),
            loo_max_mm: None,
            spread_mm: None,
        }
    }
}

/// Checks the fit `world_from_image` (fitted on `pts`) over `floor`.
/// `worst_residual_mm` is the fit's largest inlier residual. Costs one DLT on the
/// other sites' points per site (6 for the default layout) and a few hundred
/// point mappings: run it once per fit.
pub fn check_floor(
    pts: FitPoints<'_>,
    world_from_image: &Homography,
    floor: Rect,
    worst_residual_mm: f64,
) -> FloorCheck {
    let n = pts.img.len();
    let mut sites: Vec<usize> = pts.site.to_vec();
    sites.sort_unstable();
    sites.dedup();
    let names = |ids: &[usize]| {
        ids.iter()
            .filter_map(|&i| pts.site_names.get(i).map(String::as_str))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if n <= 4 {
        return FloorCheck::unverified(format!(
            "the fit has {n} points ({}), as many as a homography's unknowns: it passes through them exactly whatever the lens, so its residual proves nothing; show at least 6 floor discs or 3 floor tags spread over the floor",
            names(&sites)
        ));
    }
    if sites.len() < 3 {
        return FloorCheck::unverified(format!(
            "only {} marker sites in the fit ({}): at least 3 discs or tags are needed, so that each can be checked against a fit of the others",
            sites.len(),
            names(&sites)
        ));
    }
    let floor_area = (floor.max.x - floor.min.x) * (floor.max.y - floor.min.y);
    let span = polygon_area(&convex_hull(pts.world)) / floor_area.max(1e-12);
    if span.is_nan() || span < MIN_FLOOR_SPAN {
        return FloorCheck::unverified(format!(
            "the markers in the fit ({}) span {:.0}% of the floor (at least {:.0}% needed): they cannot tell the error in the floor's far corners",
            names(&sites),
            100.0 * span,
            100.0 * MIN_FLOOR_SPAN
        ));
    }
    let Some(image_from_world) = world_from_image.inverse() else {
        return FloorCheck::unverified("the fit is singular".into());
    };
    // The floor's points and their pixels under the fit.
    let floor_pts: Vec<(Vec2, Vec2)> = (0..FLOOR_GRID)
        .flat_map(|i| (0..FLOOR_GRID).map(move |j| (i, j)))
        .filter_map(|(i, j)| {
            let s = (FLOOR_GRID - 1) as f64;
            let w = Vec2::new(
                floor.min.x + (floor.max.x - floor.min.x) * i as f64 / s,
                floor.min.y + (floor.max.y - floor.min.y) * j as f64 / s,
            );
            image_from_world.apply(w).map(|p| (w, p))
        })
        .collect();
    let mut loo_max = 0.0f64;
    // Squared deviations of the refits from the fit, per floor point.
    let mut dev2 = vec![0.0f64; floor_pts.len()];
    for &s in &sites {
        let (img, world): (Vec<Vec2>, Vec<Vec2>) = (0..n)
            .filter(|&k| pts.site[k] != s)
            .map(|k| (pts.img[k], pts.world[k]))
            .unzip();
        let left_out = pts.site_names.get(s).map(String::as_str).unwrap_or("?");
        let minimal = world.len() == 4
            && (minimal_set_degenerate([world[0], world[1], world[2], world[3]])
                || minimal_set_degenerate([img[0], img[1], img[2], img[3]]));
        if world.len() < 4 || is_degenerate(&world) || minimal {
            return FloorCheck::unverified(format!(
                "without {left_out} the other markers ({} points) cannot fix a homography: a fit with nothing to spare cannot see its own error",
                world.len()
            ));
        }
        let Ok(h) = fit_homography_dlt(&img, &world) else {
            return FloorCheck::unverified(format!(
                "the fit without {left_out} is singular: the other markers cannot check it"
            ));
        };
        for k in (0..n).filter(|&k| pts.site[k] == s) {
            let e = h
                .apply(pts.img[k])
                .map(|q| q.distance(pts.world[k]))
                .unwrap_or(f64::INFINITY);
            loo_max = loo_max.max(e);
        }
        for (d, (w, p)) in dev2.iter_mut().zip(&floor_pts) {
            let e = h.apply(*p).map(|q| q.distance(*w)).unwrap_or(f64::INFINITY);
            *d += e * e;
        }
    }
    let m = sites.len() as f64;
    let spread = dev2
        .iter()
        .map(|d| ((m - 1.0) / m * d).sqrt())
        .fold(0.0f64, f64::max);
    let (loo_mm, spread_mm) = (loo_max * 1000.0, spread * 1000.0);
    let bound = SPREAD_FACTOR * spread_mm + loo_mm + worst_residual_mm;
    if !bound.is_finite() {
        return FloorCheck::unverified(
            "a refit without one of the markers maps part of the floor to infinity".into(),
        );
    }
    FloorCheck {
        floor_error_mm: Some(bound),
        unverified: None,
        loo_max_mm: Some(loo_mm),
        spread_mm: Some(spread_mm),
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Matrix3;

    use super::*;

    /// Pixels from world metres: a camera 1 m up, f = 1000 px, slightly tilted.
    fn image_from_world() -> Homography {
        #[rustfmt::skip]
        let h = Matrix3::new(
            1000.0, 20.0, 640.0,
            -10.0, -1000.0, 360.0,
            0.02, 0.01, 1.0,
        );
        Homography(h)
    }

    fn floor() -> Rect {
        Rect {
            min: Vec2::new(-0.5, -0.3),
            max: Vec2::new(0.5, 0.3),
        }
    }

    /// The sites' world points, their pixels with a deterministic jitter of up to
    /// `jitter_px`, and the fit on them.
    fn fit(sites: &[Vec<Vec2>], jitter_px: f64) -> (Vec<Vec2>, Vec<Vec2>, Vec<usize>, Homography) {
        let h = image_from_world();
        let (mut img, mut world, mut site) = (Vec::new(), Vec::new(), Vec::new());
        for (s, pts) in sites.iter().enumerate() {
            for w in pts {
                let k = img.len() as f64;
                let j = Vec2::new((k * 2.3).sin(), (k * 1.7).cos()) * jitter_px;
                img.push(h.apply(*w).unwrap() + j);
                world.push(*w);
                site.push(s);
            }
        }
        let f = fit_homography_dlt(&img, &world).unwrap();
        (img, world, site, f)
    }

    fn check(sites: &[Vec<Vec2>], jitter_px: f64) -> (FloorCheck, f64) {
        let (img, world, site, f) = fit(sites, jitter_px);
        let names: Vec<String> = (0..sites.len()).map(|i| format!("site {i}")).collect();
        let worst_residual = img
            .iter()
            .zip(&world)
            .map(|(p, w)| f.apply(*p).unwrap().distance(*w) * 1000.0)
            .fold(0.0, f64::max);
        let c = check_floor(
            FitPoints {
                img: &img,
                world: &world,
                site: &site,
                site_names: &names,
            },
            &f,
            floor(),
            worst_residual,
        );
        // The true worst error over the floor: its points' true pixels through the fit.
        let mut truth = 0.0f64;
        for i in 0..=10 {
            for j in 0..=6 {
                let w = Vec2::new(-0.5 + 0.1 * i as f64, -0.3 + 0.1 * j as f64);
                let p = image_from_world().apply(w).unwrap();
                truth = truth.max(f.apply(p).unwrap().distance(w) * 1000.0);
            }
        }
        (c, truth)
    }

    fn discs(pts: &[(f64, f64)]) -> Vec<Vec<Vec2>> {
        pts.iter().map(|&(x, y)| vec![Vec2::new(x, y)]).collect()
    }

    fn tag(x: f64, y: f64) -> Vec<Vec2> {
        [(-1.0, 1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)]
            .iter()
            .map(|(dx, dy)| Vec2::new(x + 0.025 * dx, y + 0.025 * dy))
            .collect()
    }

    const SIX: [(f64, f64); 6] = [
        (-0.4, 0.21),
        (0.4, 0.21),
        (0.4, -0.21),
        (-0.4, -0.21),
        (0.0, 0.255),
        (0.0, -0.255),
    ];

    #[test]
    fn six_spread_discs_are_verified_and_bound_the_floor() {
        let (c, truth) = check(&discs(&SIX), 0.3);
        let bound = c.floor_error_mm.expect("verified");
        assert!(c.unverified.is_none());
        assert!(bound >= truth, "bound {bound:.3} mm < true {truth:.3} mm");
        assert!(
            bound < 10.0 * truth.max(0.05),
            "usable: {bound:.3} vs {truth:.3}"
        );
        // Exact points: the bound goes to zero with the error.
        let (c, _) = check(&discs(&SIX), 0.0);
        assert!(c.floor_error_mm.expect("verified") < 1e-6, "{c:?}");
    }

    #[test]
    fn fits_that_cannot_see_their_error_are_unverified_with_the_reason() {
        let (c, _) = check(&discs(&SIX[..4]), 0.3);
        assert_eq!(c.floor_error_mm, None);
        assert!(
            c.unverified
                .as_deref()
                .is_some_and(|r| r.contains("4 points") && r.contains("unknowns")),
            "{c:?}"
        );
        let (c, _) = check(&[tag(0.4, 0.21), tag(0.4, -0.21)], 0.3);
        assert!(
            c.unverified
                .as_deref()
                .is_some_and(|r| r.contains("only 2")),
            "{c:?}"
        );
        let (c, _) = check(&[tag(0.4, -0.21), tag(-0.4, -0.21), tag(0.0, -0.255)], 0.3);
        assert!(
            c.unverified
                .as_deref()
                .is_some_and(|r| r.contains("% of the floor")),
            "{c:?}"
        );
        // Five discs: each left out, four others still fix the fit.
        let (c, truth) = check(&discs(&SIX[..5]), 0.3);
        assert!(
            c.floor_error_mm.is_some_and(|b| b >= truth),
            "{c:?} {truth}"
        );
    }
}
