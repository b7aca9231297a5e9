//! The `world_from_image` homography and its fitting: normalised DLT on nalgebra's
//! SVD, inside RANSAC, with the degenerate point sets (three in a line) refused.
//! Plain maths on point pairs: it must not know markers, tags or the camera.

use super::*;

/// A plane-to-plane homography. Serialised as its rows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(pub Matrix3<f64>);

impl Homography {
    pub fn apply(&self, p: Vec2) -> Option<Vec2> {
        geometry::apply_homography(&self.0, p)
    }

    pub fn inverse(&self) -> Option<Homography> {
        geometry::try_inverse3(&self.0).map(|m| Homography(normalize(m)))
    }

    /// Row-major entries: `rows[i][j]` is row `i`, column `j`.
    pub fn to_rows(&self) -> [[f64; 3]; 3] {
        std::array::from_fn(|i| std::array::from_fn(|j| self.0[(i, j)]))
    }
}

impl Serialize for Homography {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_rows().serialize(s)
    }
}

/// Scaled so that `h33 = 1` (or, when it is near 0, the largest entry is 1).
pub(super) fn normalize(m: Matrix3<f64>) -> Matrix3<f64> {
    let s = if m[(2, 2)].abs() > 1e-12 {
        m[(2, 2)]
    } else {
        m.transpose()
            .iter()
            .fold(0.0f64, |a, v| if v.abs() > a.abs() { *v } else { a })
    };
    if s == 0.0 {
        return m;
    }
    m / s
}

/// Hartley normalisation: centroid to the origin, mean distance sqrt(2).
pub(super) fn normalizer(pts: &[Vec2]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vec2::ZERO, |a, p| a + *p) * (1.0 / n);
    let d = pts.iter().map(|p| p.distance(c)).sum::<f64>() / n;
    let s = if d > 1e-15 {
        std::f64::consts::SQRT_2 / d
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

/// Whether a point set spans the plane (not all on one line), relative to its size.
pub fn is_degenerate(pts: &[Vec2]) -> bool {
    if pts.len() < 3 {
        return true;
    }
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vec2::ZERO, |a, p| a + *p) * (1.0 / n);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in pts {
        let d = *p - c;
        sxx += d.x * d.x;
        syy += d.y * d.y;
        sxy += d.x * d.y;
    }
    let ev = Matrix2::new(sxx, sxy, sxy, syy).symmetric_eigenvalues();
    let (l1, l2) = (ev.max(), ev.min());
    l1 <= 0.0 || l2 / l1 < 1e-4
}

/// Whether any three of four points are (nearly) collinear.
pub(super) fn minimal_set_degenerate(p: [Vec2; 4]) -> bool {
    let scale = (0..4)
        .flat_map(|i| (0..4).map(move |j| (i, j)))
        .map(|(i, j)| p[i].distance(p[j]))
        .fold(0.0, f64::max);
    if scale <= 0.0 {
        return true;
    }
    for (a, b, c) in [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)] {
        let area = (p[b] - p[a]).cross(p[c] - p[a]).abs();
        if area < 1e-3 * scale * scale {
            return true;
        }
    }
    false
}

/// `dst_from_src` by the normalised direct linear transform over all pairs (>= 4).
pub fn fit_homography_dlt(src: &[Vec2], dst: &[Vec2]) -> Result<Homography, CalibrationError> {
    if src.len() != dst.len() || src.len() < 4 {
        return Err(CalibrationError::Numeric(format!(
            "need >= 4 point pairs, got {} and {}",
            src.len(),
            dst.len()
        )));
    }
    if src.iter().chain(dst).any(|p| !p.is_finite()) {
        return Err(CalibrationError::Numeric("non-finite point".into()));
    }
    let ts = normalizer(src);
    let td = normalizer(dst);
    // A h = 0, two rows per pair; at least 9 rows (zero rows pad 4 pairs) so that
    // the SVD's V has all nine right singular vectors.
    let mut a = OMatrix::<f64, Dyn, U9>::zeros((2 * src.len()).max(9));
    for (k, (s, d)) in src.iter().zip(dst).enumerate() {
        let p = geometry::apply_homography(&ts, *s).unwrap_or(*s);
        let q = geometry::apply_homography(&td, *d).unwrap_or(*d);
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for j in 0..9 {
            a[(2 * k, j)] = r1[j];
            a[(2 * k + 1, j)] = r2[j];
        }
    }
    let svd = a.svd(false, true);
    let v_t = svd
        .v_t
        .ok_or_else(|| CalibrationError::Numeric("the SVD gave no right vectors".into()))?;
    // The right singular vector of the smallest singular value.
    let k = svd.singular_values.argmin().0;
    let hn = Matrix3::from_row_iterator(v_t.row(k).iter().copied());
    let td_inv = geometry::try_inverse3(&td)
        .ok_or_else(|| CalibrationError::Numeric("singular normaliser".into()))?;
    let h = normalize(td_inv * hn * ts);
    if h.iter().any(|v| !v.is_finite()) || geometry::try_inverse3(&h).is_none() {
        return Err(CalibrationError::Numeric("singular homography".into()));
    }
    Ok(Homography(h))
}

/// A RANSAC fit: the model refitted on its inliers.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacFit {
    pub dst_from_src: Homography,
    pub inliers: Vec<bool>,
}

/// RANSAC over minimal 4-point sets (all of them when few, otherwise a seeded
/// sample), inliers within `threshold` in the destination plane, then DLT on the
/// inliers.
pub fn fit_homography_ransac(
    src: &[Vec2],
    dst: &[Vec2],
    threshold: f64,
) -> Result<RansacFit, CalibrationError> {
    let n = src.len();
    if n < 4 || dst.len() != n {
        return Err(CalibrationError::Numeric(format!(
            "need >= 4 point pairs, got {n}"
        )));
    }
    let mut sets: Vec<[usize; 4]> = Vec::new();
    let combos = n * (n - 1) * (n - 2) * (n - 3) / 24;
    if combos <= 500 {
        for a in 0..n {
            for b in a + 1..n {
                for c in b + 1..n {
                    for d in c + 1..n {
                        sets.push([a, b, c, d]);
                    }
                }
            }
        }
    } else {
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let mut next = |m: usize| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % m as u64) as usize
        };
        while sets.len() < 500 {
            let mut set = [0usize; 4];
            let mut k = 0;
            while k < 4 {
                let i = next(n);
                if !set[..k].contains(&i) {
                    set[k] = i;
                    k += 1;
                }
            }
            sets.push(set);
        }
    }
    let mut best: Option<(usize, f64, Vec<bool>)> = None;
    for set in sets {
        let s4 = set.map(|i| src[i]);
        let d4 = set.map(|i| dst[i]);
        if minimal_set_degenerate(s4) || minimal_set_degenerate(d4) {
            continue;
        }
        let Ok(h) = fit_homography_dlt(&s4, &d4) else {
            continue;
        };
        let mut inl = vec![false; n];
        let mut count = 0;
        let mut cost = 0.0;
        for i in 0..n {
            let e = h
                .apply(src[i])
                .map(|p| p.distance(dst[i]))
                .unwrap_or(f64::INFINITY);
            if e <= threshold {
                inl[i] = true;
                count += 1;
                cost += e * e;
            } else {
                cost += threshold * threshold;
            }
        }
        let better = match &best {
            None => true,
            Some((bc, bcost, _)) => count > *bc || (count == *bc && cost < *bcost),
        };
        if better {
            best = Some((count, cost, inl));
        }
    }
    let Some((count, _, inliers)) = best else {
        return Err(CalibrationError::Numeric(
            "every 4-point subset is degenerate".into(),
        ));
    };
    if count < 4 {
        return Err(CalibrationError::Numeric(format!("only {count} inliers")));
    }
    let (s, d): (Vec<Vec2>, Vec<Vec2>) = src
        .iter()
        .zip(dst)
        .zip(&inliers)
        .filter(|(_, &k)| k)
        .map(|((a, b), _)| (*a, *b))
        .unzip();
    Ok(RansacFit {
        dst_from_src: fit_homography_dlt(&s, &d)?,
        inliers,
    })
}
