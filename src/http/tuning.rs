//! The page's colour tuning over HTTP: `POST /tune-colors` proposes a colour
//! class from a box drawn around one marker, `GET /tune-colors/pixel` reads one
//! pixel's HSV, and `GET /tune-colors/frame.png` serves the raw (un-annotated)
//! camera frame they work on, losslessly, so that a client sees the very pixels
//! and can overlay what a proposal accepts. All three read the daemon's latest
//! [`RawFrame`], which the vision thread publishes next to the annotated JPEG.
//!
//! It owns these bodies and their 4xx answers; the proposal itself is
//! [`crate::tune_colors::propose`], the same code as `brittlestar tune-colors`.
//! It must not change the config or the running tracker: the lab pastes the TOML
//! lines into its config and reloads (SIGHUP reloads only primitives; a restart
//! applies new classes).

use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::extract::rejection::BytesRejection;
use axum::extract::{Query, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware;
use axum::response::Response;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::api::ErrorBody;
use super::{guard, ApiError, AppState};
use crate::recorder::RawImage;
use crate::tune_colors::{self, TuneError};

/// The largest coordinate and box side the document admits (pixels); a box
/// beyond the actual frame gets 422.
pub const MAX_PX: u32 = 16_384;
/// The largest hue margin (OpenCV hue units of 2 deg).
pub const MAX_HUE_MARGIN: u8 = 30;
/// The class name when the request gives none.
pub const DEFAULT_CLASS: &str = "tuned";

/// The latest raw camera frame (BGR, as captured), for the colour tuning.
#[derive(Debug, Clone)]
pub struct RawFrame {
    pub image: RawImage,
    /// The frame's sequence number (as `x-frame-seq` of `/frame.jpg`).
    pub seq: u64,
}

/// A box in pixels of the raw camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PixelBox {
    /// Left column.
    #[serde(deserialize_with = "whole_px")]
    #[schema(minimum = 0, maximum = 16384)]
    pub x: u32,
    /// Top row.
    #[serde(deserialize_with = "whole_px")]
    #[schema(minimum = 0, maximum = 16384)]
    pub y: u32,
    /// Width (at least 1).
    #[serde(deserialize_with = "whole_px")]
    #[schema(minimum = 1, maximum = 16384)]
    pub w: u32,
    /// Height (at least 1).
    #[serde(deserialize_with = "whole_px")]
    #[schema(minimum = 1, maximum = 16384)]
    pub h: u32,
}

/// A whole number of pixels: JSON Schema's `integer` admits `12.0`, so the
/// body may too; a fraction, a negative or a huge number is refused.
fn whole(v: f64, max: u32) -> Result<u32, String> {
    if v.fract() == 0.0 && (0.0..=f64::from(max)).contains(&v) {
        Ok(v as u32)
    } else {
        Err(format!("{v} is not a whole number from 0 to {max}"))
    }
}

fn whole_px<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    let v = f64::deserialize(d)?;
    // Above MAX_PX but within u32 stays for parse_request's "at most" message.
    whole(v, u32::MAX).map_err(serde::de::Error::custom)
}

fn whole_margin<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u8>, D::Error> {
    let v = Option::<f64>::deserialize(d)?;
    v.map(|v| whole(v, 255).map(|m| m as u8))
        .transpose()
        .map_err(serde::de::Error::custom)
}

/// The `POST /tune-colors` body.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TuneRequest {
    /// The box around one marker on the raw frame (`GET /tune-colors/frame.png`).
    #[serde(rename = "box")]
    #[schema(rename = "box")]
    pub bbox: PixelBox,
    /// The class to propose (`[[vision.classes]] name`); default `tuned`.
    #[serde(default)]
    #[schema(min_length = 1, max_length = 64, pattern = "^[A-Za-z0-9_.-]{1,64}$")]
    pub class: Option<String>,
    /// Hue margin on both sides of the hues seen (2 deg units); default 4.
    #[serde(default, deserialize_with = "whole_margin")]
    #[schema(minimum = 0, maximum = 30)]
    pub hue_margin: Option<u8>,
}

/// A proposed colour class and what it accepts in the box.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TuneProposal {
    /// The class name of the lines.
    pub class: String,
    /// Hue range (OpenCV's 0..179, 2 deg units); `hue_min > hue_max` wraps
    /// through red.
    pub hue_min: u8,
    pub hue_max: u8,
    /// Saturation and value minimums (0..255); the maximums stay 255.
    pub sat_min: u8,
    pub val_min: u8,
    /// The accepted blob's area bounds (a third and three times the marker's).
    pub min_area_px: u32,
    pub max_area_px: u32,
    pub min_roundness: f64,
    /// The marker: pixels of the largest accepted blob in the box, and its
    /// centroid on the frame.
    pub area_px: u32,
    pub x_px: f64,
    pub y_px: f64,
    /// The `[[vision.classes]]` lines to paste into the config.
    pub toml: String,
    /// The frame the proposal was made on, and its size.
    pub frame_seq: u64,
    pub width_px: u32,
    pub height_px: u32,
}

/// `GET /tune-colors/pixel` query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct PixelQuery {
    /// Column on the raw frame.
    #[param(minimum = 0, maximum = 16384)]
    pub x: u32,
    /// Row on the raw frame.
    #[param(minimum = 0, maximum = 16384)]
    pub y: u32,
}

/// One pixel of the raw frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct PixelView {
    pub x: u32,
    pub y: u32,
    /// `[b, g, r]`, 0..255.
    pub bgr: [u8; 3],
    /// `[h, s, v]` as the tracker sees it: H 0..179 (2 deg units), S, V 0..255.
    pub hsv: [u8; 3],
    pub frame_seq: u64,
}

/// The HTTP answer to a failed proposal.
pub fn tune_error(e: TuneError) -> ApiError {
    let status = match e {
        TuneError::BadName(_) => StatusCode::BAD_REQUEST,
        // The frame is ours, not the client's: a size mismatch would be a bug.
        TuneError::BadImage { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        _ => StatusCode::UNPROCESSABLE_ENTITY,
    };
    ApiError::new(status, e.to_string())
}

async fn latest(s: &AppState) -> Result<Arc<RawFrame>, ApiError> {
    let frame = super::view_demand::fresh(&s.raw_frame, &s.view, super::VIEW_WAIT).await;
    frame.ok_or_else(|| {
        ApiError::new(
            StatusCode::CONFLICT,
            "no camera frame yet; try again in a moment",
        )
    })
}

fn px(v: u32) -> i32 {
    v.min(MAX_PX) as i32
}

/// The proposal for a parsed `POST /tune-colors` request on a raw frame: the
/// class name and margin defaulted, the box as given (a box that leaves the
/// frame is the proposal's error).
pub fn propose(req: &TuneRequest, image: &RawImage) -> Result<tune_colors::Proposal, TuneError> {
    let name = req.class.as_deref().unwrap_or(DEFAULT_CLASS);
    let margin = req.hue_margin.unwrap_or(4);
    let b = req.bbox;
    tune_colors::propose(
        &image.bgr,
        image.width as i32,
        image.height as i32,
        (px(b.x), px(b.y), px(b.w), px(b.h)),
        name,
        margin,
    )
}

/// Parses a `POST /tune-colors` body.
pub fn parse_request(body: &[u8]) -> Result<TuneRequest, ApiError> {
    const SHAPE: &str = r#"send {"box": {"x": .., "y": .., "w": .., "h": ..}, "class": "name"}"#;
    let value: serde_json::Value =
        serde_json::from_slice(body).map_err(|e| ApiError::bad_request(format!("{e}; {SHAPE}")))?;
    // serde would take a struct from an array too; the document says objects.
    if !value.is_object() || value.get("box").is_some_and(|b| !b.is_object()) {
        return Err(ApiError::bad_request(format!(
            "the body and its `box` must be JSON objects; {SHAPE}"
        )));
    }
    let req: TuneRequest = serde_json::from_value(value)
        .map_err(|e| ApiError::bad_request(format!("{e}; {SHAPE}")))?;
    let b = req.bbox;
    if [b.x, b.y, b.w, b.h].iter().any(|v| *v > MAX_PX) {
        return Err(ApiError::bad_request(format!(
            "box coordinates and sides are at most {MAX_PX} px"
        )));
    }
    if b.w == 0 || b.h == 0 {
        return Err(ApiError::bad_request("the box is empty: give w, h >= 1"));
    }
    if req.hue_margin.is_some_and(|m| m > MAX_HUE_MARGIN) {
        return Err(ApiError::bad_request(format!(
            "hue_margin is at most {MAX_HUE_MARGIN}"
        )));
    }
    if let Some(c) = &req.class {
        tune_colors::check_class_name(c).map_err(tune_error)?;
    }
    Ok(req)
}

/// Proposes the thresholds of one colour class from a box around a marker on
/// the latest raw camera frame (the same code as `brittlestar tune-colors`).
/// Nothing is applied: paste `toml` into the config and restart the daemon.
#[utoipa::path(post, path = "/tune-colors", request_body = TuneRequest,
    responses((status = 200, body = TuneProposal),
        (status = 400, body = ErrorBody, description = "Malformed body, unknown key, bad class name"),
        (status = 409, body = ErrorBody, description = "No camera frame yet"),
        (status = 422, body = ErrorBody, description = "The box leaves the frame or holds no coloured marker")))]
pub async fn post_tune_colors(
    State(s): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<TuneProposal>, ApiError> {
    let req = parse_request(&body?)?;
    let frame = latest(&s).await?;
    // A few milliseconds of pixel work: off the async threads.
    let out = tokio::task::spawn_blocking(move || propose(&req, &frame.image).map(|p| (p, frame)))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    let (p, frame) = out.map_err(tune_error)?;
    let c = &p.class;
    Ok(Json(TuneProposal {
        class: c.name.clone(),
        hue_min: c.hue_min,
        hue_max: c.hue_max,
        sat_min: c.sat_min,
        val_min: c.val_min,
        min_area_px: c.min_area_px,
        max_area_px: c.max_area_px,
        min_roundness: c.min_roundness,
        area_px: p.area_px,
        x_px: p.x_px,
        y_px: p.y_px,
        toml: p.to_toml(),
        frame_seq: frame.seq,
        width_px: frame.image.width,
        height_px: frame.image.height,
    }))
}

/// One pixel of the latest raw camera frame: its BGR and HSV.
#[utoipa::path(get, path = "/tune-colors/pixel", params(PixelQuery),
    responses((status = 200, body = PixelView),
        (status = 400, body = ErrorBody, description = "Missing or malformed x, y"),
        (status = 409, body = ErrorBody, description = "No camera frame yet"),
        (status = 422, body = ErrorBody, description = "The pixel is outside the frame")))]
pub async fn get_pixel(
    State(s): State<AppState>,
    q: Result<Query<PixelQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<PixelView>, ApiError> {
    let Query(q) = q.map_err(|e| {
        ApiError::bad_request(format!(
            "{}; send ?x=<column>&y=<row> in pixels",
            e.body_text()
        ))
    })?;
    let frame = latest(&s).await?;
    let img = &frame.image;
    let p = tune_colors::pixel(
        &img.bgr,
        img.width as i32,
        img.height as i32,
        px(q.x),
        px(q.y),
    )
    .map_err(tune_error)?;
    Ok(Json(PixelView {
        x: q.x,
        y: q.y,
        bgr: p.bgr,
        hsv: p.hsv,
        frame_seq: frame.seq,
    }))
}

/// The latest raw (un-annotated) camera frame as PNG, the pixels the tuning
/// endpoints read. Save it for `brittlestar tune-colors SNAPSHOT.png`.
#[utoipa::path(get, path = "/tune-colors/frame.png",
    responses((status = 200, content_type = "image/png", description = "The frame; `x-frame-seq` names it"),
        (status = 409, body = ErrorBody, description = "No camera frame yet")))]
pub async fn get_raw_frame(State(s): State<AppState>) -> Result<Response, ApiError> {
    let frame = latest(&s).await?;
    let seq = frame.seq;
    let png = tokio::task::spawn_blocking(move || encode_png(&frame.image))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
        .map_err(|e| {
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("PNG encoding failed: {e}"),
            )
        })?;
    let mut res = Response::new(Body::from(png));
    let h = res.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if let Ok(v) = HeaderValue::from_str(&seq.to_string()) {
        h.insert("x-frame-seq", v);
    }
    Ok(res)
}

fn encode_png(img: &RawImage) -> opencv::Result<Vec<u8>> {
    use opencv::core::{Mat, Vector, VectorToVec};
    use opencv::prelude::*;
    let flat = Mat::from_slice(&img.bgr)?;
    let mat = flat.reshape(3, img.height as i32)?;
    let mut buf = Vector::<u8>::new();
    // Fastest zlib level: a 720p frame in a few tens of milliseconds.
    let params = Vector::<i32>::from_slice(&[opencv::imgcodecs::IMWRITE_PNG_COMPRESSION, 1]);
    opencv::imgcodecs::imencode(".png", &mat, &mut buf, &params)?;
    Ok(buf.to_vec())
}

/// The routes: the proposal is a POST, so it is treated as the guard treats
/// every POST (the cross-site check, and the token when one is configured,
/// though it changes nothing); the pixel and the frame are reads.
pub fn routes(state: &AppState) -> Router<AppState> {
    let auth = middleware::from_fn_with_state(state.clone(), guard::require_token);
    let read = middleware::from_fn_with_state(state.clone(), guard::require_read_token);
    Router::new()
        .route("/tune-colors", post(post_tune_colors).route_layer(auth))
        .merge(
            Router::new()
                .route("/tune-colors/pixel", get(get_pixel))
                .route("/tune-colors/frame.png", get(get_raw_frame))
                .route_layer(read),
        )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_are_parsed_and_bounded() {
        // JSON Schema's integers include 3.0; `class` may be null (the default).
        let r = parse_request(br#"{"box":{"x":1,"y":2.0,"w":3,"h":4},"class":null}"#).unwrap();
        assert_eq!((r.bbox.y, r.class.as_deref()), (2, None));
        let r = parse_request(br#"{"box":{"x":1,"y":2,"w":3,"h":4},"class":"goal"}"#).unwrap();
        assert_eq!(
            (r.bbox, r.class.as_deref(), r.hue_margin),
            (
                PixelBox {
                    x: 1,
                    y: 2,
                    w: 3,
                    h: 4
                },
                Some("goal"),
                None
            )
        );
        let cases: &[(&[u8], &str)] = &[
            (b"", "EOF"),
            (br#"{"box":{"x":1,"y":2,"w":3}}"#, "missing field `h`"),
            (
                br#"{"box":{"x":1,"y":2,"w":3,"h":4},"z":1}"#,
                "unknown field",
            ),
            (
                br#"{"box":{"x":-1,"y":2,"w":3,"h":4}}"#,
                "not a whole number",
            ),
            (
                br#"{"box":{"x":1.5,"y":2,"w":3,"h":4}}"#,
                "not a whole number",
            ),
            (br#"{"box":{"x":"1","y":2,"w":3,"h":4}}"#, "invalid type"),
            (br#"{"box":{"x":1,"y":2,"w":0,"h":4}}"#, "empty"),
            (br#"{"box":{"x":99999,"y":2,"w":3,"h":4}}"#, "at most"),
            (
                br#"{"box":{"x":1,"y":2,"w":3,"h":4},"hue_margin":31}"#,
                "at most 30",
            ),
            (
                br#"{"box":{"x":1,"y":2,"w":3,"h":4},"class":"a b"}"#,
                "class name",
            ),
            (br#"{"box":[1,2,3,4]}"#, "objects"),
            (br#"[{"x":1,"y":2,"w":3,"h":4}]"#, "objects"),
        ];
        for (body, needle) in cases {
            let e = parse_request(body).unwrap_err();
            assert_eq!(e.status, StatusCode::BAD_REQUEST, "{e:?}");
            assert!(e.message.contains(needle), "{needle}: {e:?}");
        }
    }

    #[test]
    fn a_png_of_the_raw_frame_decodes_to_the_same_pixels() {
        use opencv::prelude::*;
        let (w, h) = (7u32, 5u32);
        let bgr: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let png = encode_png(&RawImage {
            width: w,
            height: h,
            bgr: bgr.clone(),
        })
        .unwrap();
        let m = opencv::imgcodecs::imdecode(
            &opencv::core::Vector::<u8>::from_slice(&png),
            opencv::imgcodecs::IMREAD_COLOR,
        )
        .unwrap();
        assert_eq!((m.cols(), m.rows()), (w as i32, h as i32));
        assert_eq!(m.data_bytes().unwrap(), &bgr[..]);
    }

    #[test]
    fn the_document_closes_and_bounds_the_bodies() {
        let v: serde_json::Value =
            serde_json::from_str(&crate::http::openapi().to_json().unwrap()).unwrap();
        let s = &v["components"]["schemas"];
        for name in ["TuneRequest", "PixelBox"] {
            assert_eq!(
                s[name]["additionalProperties"], false,
                "{name}: {}",
                s[name]
            );
        }
        assert_eq!(s["PixelBox"]["properties"]["w"]["minimum"], 1);
        assert_eq!(s["PixelBox"]["properties"]["x"]["maximum"], MAX_PX);
        assert_eq!(s["TuneRequest"]["required"], serde_json::json!(["box"]));
        let post = &v["paths"]["/tune-colors"]["post"];
        // A POST: the cross-site check and the token, as every POST.
        assert_eq!(post["security"][0]["bearer"], serde_json::json!([]));
        for code in ["400", "401", "403", "409", "422"] {
            assert!(post["responses"][code].is_object(), "POST lacks {code}");
        }
        let pixel = &v["paths"]["/tune-colors/pixel"]["get"];
        assert_eq!(
            pixel["parameters"][0]["schema"]["maximum"], MAX_PX,
            "{pixel}"
        );
        assert!(v["paths"]["/tune-colors/frame.png"]["get"]["responses"]["409"].is_object());
    }
}
