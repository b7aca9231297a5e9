//! Raw camera frames as the recorder keeps them: copies of OpenCV `Mat`s and back,
//! and their PNG or JPEG encoding for the `/camera/image` channel. It must not
//! choose the format (the config does) nor touch files.

use super::*;

impl RawImage {
    /// A copy of an 8-bit BGR `Mat`'s pixels.
    pub fn from_mat(img: &opencv::core::Mat) -> Result<RawImage, String> {
        use opencv::prelude::*;
        if img.typ() != opencv::core::CV_8UC3 || img.empty() {
            return Err("only non-empty 8-bit BGR frames are recorded".into());
        }
        let row_bytes = img.cols() as usize * 3;
        let mut bgr = Vec::with_capacity(row_bytes * img.rows() as usize);
        if img.is_continuous() {
            let data = img.data_bytes().map_err(|e| e.to_string())?;
            bgr.extend_from_slice(&data[..row_bytes * img.rows() as usize]);
        } else {
            for r in 0..img.rows() {
                let row = img
                    .row(r)
                    .and_then(|r| r.try_clone())
                    .map_err(|e| e.to_string())?;
                bgr.extend_from_slice(&row.data_bytes().map_err(|e| e.to_string())?[..row_bytes]);
            }
        }
        Ok(RawImage {
            width: img.cols() as u32,
            height: img.rows() as u32,
            bgr,
        })
    }

    /// The pixels as an 8-bit BGR `Mat` (one copy).
    pub fn to_mat(&self) -> Result<opencv::core::Mat, String> {
        use opencv::prelude::*;
        if self.bgr.len() != self.width as usize * self.height as usize * 3 {
            return Err(format!(
                "{} bytes for a {}x{} BGR frame",
                self.bgr.len(),
                self.width,
                self.height
            ));
        }
        let h = i32::try_from(self.height).map_err(|e| e.to_string())?;
        let w = i32::try_from(self.width).map_err(|e| e.to_string())?;
        let mut mat = opencv::core::Mat::new_rows_cols_with_default(
            h,
            w,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(0.0),
        )
        .map_err(|e| e.to_string())?;
        mat.data_bytes_mut()
            .map_err(|e| e.to_string())?
            .copy_from_slice(&self.bgr);
        Ok(mat)
    }
}

/// PNG (fastest compression level) or JPEG of a raw BGR frame.
pub fn encode_image(
    img: &RawImage,
    format: ImageFormat,
    jpeg_quality: u8,
) -> Result<Vec<u8>, String> {
    use opencv::core::{Vector, VectorToVec};
    let mat = img.to_mat()?;
    let (ext, params) = match format {
        ImageFormat::Png => (".png", [opencv::imgcodecs::IMWRITE_PNG_COMPRESSION, 1]),
        ImageFormat::Jpeg => (
            ".jpg",
            [
                opencv::imgcodecs::IMWRITE_JPEG_QUALITY,
                i32::from(jpeg_quality),
            ],
        ),
    };
    let mut buf = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&params);
    match opencv::imgcodecs::imencode(ext, &mat, &mut buf, &params) {
        Ok(true) => Ok(buf.to_vec()),
        Ok(false) => Err("the encoder refused the frame".into()),
        Err(e) => Err(e.to_string()),
    }
}
