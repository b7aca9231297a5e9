//! The tracker's picture of what it found: every detection circled, crossed,
//! boxed and labelled on a copy of the frame (the annotated `/frame.jpg`).
//!
//! It must not change a detection: it only draws them.

use opencv::core::{Mat, Point, Rect as CvRect, Scalar};
use opencv::imgproc;
use opencv::prelude::*;

use super::{Detections, Tracker, TrackerError};

impl Tracker {
    /// A copy of `image` with every detection drawn and labelled.
    pub fn annotate(&self, image: &Mat, dets: &Detections) -> Result<Mat, TrackerError> {
        let mut out = image.try_clone()?;
        for cls in &dets.classes {
            let color = self
                .classes
                .iter()
                .position(|c| c.name == cls.name)
                .map(label_color)
                .unwrap_or(Scalar::new(255.0, 255.0, 255.0, 0.0));
            for d in &cls.blobs {
                let c = Point::new(d.x_px.round() as i32, d.y_px.round() as i32);
                let r = ((d.area_px as f64 / std::f64::consts::PI).sqrt() + 4.0) as i32;
                imgproc::circle(&mut out, c, r, Scalar::all(0.0), 3, imgproc::LINE_AA, 0)?;
                imgproc::circle(&mut out, c, r, color, 1, imgproc::LINE_AA, 0)?;
                for (a, b) in [((-3, 0), (3, 0)), ((0, -3), (0, 3))] {
                    let (a, b) = (
                        Point::new(c.x + a.0, c.y + a.1),
                        Point::new(c.x + b.0, c.y + b.1),
                    );
                    imgproc::line(&mut out, a, b, color, 1, imgproc::LINE_8, 0)?;
                }
                imgproc::rectangle(
                    &mut out,
                    CvRect::new(d.bbox.x0, d.bbox.y0, d.bbox.width(), d.bbox.height()),
                    color,
                    1,
                    imgproc::LINE_8,
                    0,
                )?;
                let label = format!("{} ({:.1}, {:.1})", cls.name, d.x_px, d.y_px);
                let org = Point::new(c.x + r + 3, c.y + 4);
                // A black outline under the colour, readable on any floor.
                for (paint, thickness) in [(Scalar::all(0.0), 3), (color, 1)] {
                    let font = imgproc::FONT_HERSHEY_SIMPLEX;
                    let aa = imgproc::LINE_AA;
                    imgproc::put_text(
                        &mut out, &label, org, font, 0.4, paint, thickness, aa, false,
                    )?;
                }
            }
        }
        Ok(out)
    }
}

fn label_color(k: usize) -> Scalar {
    const C: [[f64; 3]; 8] = [
        [255.0, 255.0, 255.0],
        [0.0, 255.0, 255.0],
        [255.0, 255.0, 0.0],
        [255.0, 0.0, 255.0],
        [0.0, 255.0, 0.0],
        [255.0, 128.0, 0.0],
        [0.0, 128.0, 255.0],
        [128.0, 255.0, 128.0],
    ];
    let c = C[k % C.len()];
    Scalar::new(c[0], c[1], c[2], 0.0)
}
