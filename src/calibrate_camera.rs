//! `brittlestar calibrate-camera`: the camera's intrinsics and lens distortion from
//! views of a chessboard or a ChArUco board, by OpenCV (`findChessboardCornersSB`
//! for a chessboard's sub-pixel corners; the aruco module's `detectMarkers` and
//! `interpolateCornersCharuco` for a ChArUco board's, which need not be wholly in
//! view; `calibrateCamera` for the fit). Input: a directory of images, an image,
//! a video file, or a live camera (`--device N`). Output: the `[vision.intrinsics]`
//! section as TOML (to paste or include), the reprojection RMS, and how the corners
//! cover the image: the part of its area inside some view's board, and how near
//! the board comes to each image corner (a 3x3 table of corner counts is printed
//! beside); too few views or too little coverage is refused with a message saying
//! what to do.
//!
//! It must only read frames and write the TOML it was asked for: no robot, no
//! daemon state.

use std::path::PathBuf;

use anyhow::Context;
use opencv::aruco;
use opencv::core::{Mat, Point2f, Point3f, Ptr, Size, TermCriteria, Vector};
use opencv::prelude::*;

use crate::vision::capture::{CaptureError, CaptureSpec, FrameSource, OpenCvCapture};
use crate::vision::config::{CaptureConfig, IntrinsicsConfig, ReplayTiming, TagDictionary};

/// Arguments of `brittlestar calibrate-camera`.
#[derive(clap::Args, Debug, Clone)]
pub struct CalibrateCameraArgs {
    /// A directory of images, an image, or a video file (omit with `--device`).
    pub path: Option<PathBuf>,
    /// A live camera: `/dev/video{N}`.
    #[arg(long)]
    pub device: Option<i32>,
    /// The board: a chessboard's inner corners `COLSxROWS` (e.g. 9x6), or a ChArUco
    /// board `charuco:COLSxROWS:MARKER_M[:DICTIONARY]` with its squares (e.g.
    /// `charuco:11x8:0.022`; dictionary `aruco6x6_250` (default), `aruco4x4_50` or
    /// `apriltag_36h11`).
    #[arg(long, default_value = "9x6")]
    pub board: String,
    /// Side of one square in metres (scales only the board poses, not intrinsics).
    #[arg(long, default_value_t = 0.025)]
    pub square_m: f64,
    /// Views needed before a fit is tried.
    #[arg(long, default_value_t = 10)]
    pub min_views: usize,
    /// Most views used from a video or a camera (every `--every`-th frame).
    #[arg(long, default_value_t = 30)]
    pub max_views: usize,
    /// From a video or a camera, try every n-th frame.
    #[arg(long, default_value_t = 10)]
    pub every: usize,
    /// Write the TOML snippet here (it is printed to stdout too).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Why a calibration was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrateError {
    #[error("board `{0}`: give a chessboard's inner corners as COLSxROWS, e.g. 9x6 (each >= 3), or a ChArUco board as charuco:COLSxROWS:MARKER_M[:DICTIONARY] with its squares (each >= 3), e.g. charuco:11x8:0.022, the marker smaller than --square-m, the dictionary aruco6x6_250, aruco4x4_50 or apriltag_36h11 and large enough for the board's markers")]
    BadBoard(String),
    #[error("only {found} views show {board}; at least {needed} are needed: add views (tilted, at different distances, and covering the corners of the image)")]
    TooFewViews {
        found: usize,
        needed: usize,
        board: String,
    },
    #[error("the board's corners do not reach the image's corners: {far}; distortion is largest there, so add views with the board's corners within {max_gap_px:.0} px of each image corner (the board may be partly out of view with a ChArUco board)")]
    CornersNotReached { far: String, max_gap_px: f64 },
    #[error("the views' boards cover {covered_pct:.0}% of the image (at least {needed_pct:.0}% needed; least covered: {sparse}); add views with the board there")]
    TooLittleCoverage {
        covered_pct: f64,
        needed_pct: f64,
        sparse: String,
    },
    #[error("images of different sizes ({a} and {b}); calibrate one camera mode at a time")]
    MixedSizes { a: String, b: String },
    #[error("opencv: {0}")]
    OpenCv(String),
}

impl From<opencv::Error> for CalibrateError {
    fn from(e: opencv::Error) -> Self {
        Self::OpenCv(e.to_string())
    }
}

/// A chessboard: inner corners and square size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    pub cols: i32,
    pub rows: i32,
    pub square_m: f64,
}

impl Board {
    pub fn parse(spec: &str, square_m: f64) -> Result<Self, CalibrateError> {
        let bad = || CalibrateError::BadBoard(spec.to_string());
        let (c, r) = spec.split_once(['x', 'X']).ok_or_else(bad)?;
        let cols: i32 = c.trim().parse().map_err(|_| bad())?;
        let rows: i32 = r.trim().parse().map_err(|_| bad())?;
        if cols < 3 || rows < 3 || cols > 50 || rows > 50 || square_m.is_nan() || square_m <= 0.0 {
            return Err(bad());
        }
        Ok(Self {
            cols,
            rows,
            square_m,
        })
    }

    fn object_points(&self) -> Vector<Point3f> {
        (0..self.rows)
            .flat_map(|r| (0..self.cols).map(move |c| (c, r)))
            .map(|(c, r)| {
                Point3f::new(
                    (c as f64 * self.square_m) as f32,
                    (r as f64 * self.square_m) as f32,
                    0.0,
                )
            })
            .collect()
    }
}

/// A ChArUco board: a chessboard whose white squares hold aruco markers, so that
/// every corner is identified and a partial view still counts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CharucoSpec {
    /// Squares across and down.
    pub cols: i32,
    pub rows: i32,
    pub square_m: f64,
    pub marker_m: f64,
    pub dictionary: TagDictionary,
}

impl CharucoSpec {
    /// Fewest interpolated corners for a view to count.
    pub const MIN_CORNERS: usize = 8;

    /// OpenCV's board.
    pub fn board(&self) -> Result<Ptr<aruco::CharucoBoard>, CalibrateError> {
        let dict = crate::vision::fiducials::predefined(self.dictionary)
            .map_err(|e| CalibrateError::OpenCv(e.to_string()))?;
        Ok(aruco::CharucoBoard::create(
            self.cols,
            self.rows,
            self.square_m as f32,
            self.marker_m as f32,
            &dict,
        )?)
    }
}

/// What `--board` names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    Chessboard(Board),
    Charuco(CharucoSpec),
}

impl Pattern {
    pub fn parse(spec: &str, square_m: f64) -> Result<Self, CalibrateError> {
        let Some(rest) = spec.strip_prefix("charuco:") else {
            return Board::parse(spec, square_m).map(Pattern::Chessboard);
        };
        let bad = || CalibrateError::BadBoard(spec.to_string());
        let mut parts = rest.split(':');
        let grid = Board::parse(parts.next().ok_or_else(bad)?, square_m).map_err(|_| bad())?;
        let marker_m: f64 = parts
            .next()
            .ok_or_else(bad)?
            .trim()
            .parse()
            .map_err(|_| bad())?;
        let dictionary = match parts.next().map(str::trim) {
            None | Some("aruco6x6_250") => TagDictionary::Aruco6x6_250,
            Some("aruco4x4_50") => TagDictionary::Aruco4x4_50,
            Some("apriltag_36h11") => TagDictionary::Apriltag36h11,
            Some(_) => return Err(bad()),
        };
        let markers = (grid.cols * grid.rows / 2) as u32 + 1;
        if parts.next().is_some()
            || !(marker_m > 0.0 && marker_m < square_m)
            || markers > dictionary.size()
        {
            return Err(bad());
        }
        Ok(Pattern::Charuco(CharucoSpec {
            cols: grid.cols,
            rows: grid.rows,
            square_m,
            marker_m,
            dictionary,
        }))
    }

    /// For messages: `the whole 9x6 chessboard`, `8 corners of the 11x8 ChArUco board`.
    pub fn describe(&self) -> String {
        match self {
            Pattern::Chessboard(b) => format!("the whole {}x{} chessboard", b.cols, b.rows),
            Pattern::Charuco(c) => format!(
                "at least {} corners of the {}x{} ChArUco board",
                CharucoSpec::MIN_CORNERS,
                c.cols,
                c.rows
            ),
        }
    }
}

/// One view's corners: image points and their board points.
#[derive(Debug, Clone)]
pub struct View {
    pub image: Vector<Point2f>,
    pub board: Vector<Point3f>,
}

/// Finds the board's corners in frames.
pub enum Detector {
    Chessboard(Board),
    Charuco {
        board: Ptr<aruco::CharucoBoard>,
        dictionary: Ptr<aruco::Dictionary>,
        params: Ptr<aruco::DetectorParameters>,
    },
}

impl Detector {
    pub fn new(p: &Pattern) -> Result<Self, CalibrateError> {
        Ok(match p {
            Pattern::Chessboard(b) => Detector::Chessboard(*b),
            Pattern::Charuco(c) => Detector::Charuco {
                board: c.board()?,
                dictionary: crate::vision::fiducials::predefined(c.dictionary)
                    .map_err(|e| CalibrateError::OpenCv(e.to_string()))?,
                params: aruco::DetectorParameters::create()?,
            },
        })
    }

    /// The corners in one image (`None`: not enough of the board is seen).
    pub fn detect(&self, image: &Mat) -> Result<Option<View>, CalibrateError> {
        match self {
            Detector::Chessboard(b) => Ok(detect_corners(image, b)?.map(|c| View {
                image: c,
                board: b.object_points(),
            })),
            Detector::Charuco {
                board,
                dictionary,
                params,
            } => {
                let mut grey = Mat::default();
                if image.channels() == 3 {
                    opencv::imgproc::cvt_color_def(
                        image,
                        &mut grey,
                        opencv::imgproc::COLOR_BGR2GRAY,
                    )?;
                } else {
                    grey = image.try_clone()?;
                }
                let mut corners = Vector::<Vector<Point2f>>::new();
                let mut ids = Vector::<i32>::new();
                let mut rejected = Vector::<Vector<Point2f>>::new();
                aruco::detect_markers(
                    &grey,
                    dictionary,
                    &mut corners,
                    &mut ids,
                    params,
                    &mut rejected,
                )?;
                if ids.is_empty() {
                    return Ok(None);
                }
                let mut ch_corners = Vector::<Point2f>::new();
                let mut ch_ids = Vector::<i32>::new();
                aruco::interpolate_corners_charuco(
                    &corners,
                    &ids,
                    &grey,
                    board,
                    &mut ch_corners,
                    &mut ch_ids,
                    &opencv::core::no_array(),
                    &opencv::core::no_array(),
                    2,
                )?;
                if ch_ids.len() < CharucoSpec::MIN_CORNERS {
                    return Ok(None);
                }
                let all = board.chessboard_corners();
                let obj: Vector<Point3f> = ch_ids
                    .iter()
                    .map(|i| all.get(i.max(0) as usize))
                    .collect::<Result<_, _>>()?;
                Ok(Some(View {
                    image: ch_corners,
                    board: obj,
                }))
            }
        }
    }
}

/// The board's corners in one image, sub-pixel (`None`: the board is not wholly
/// visible).
pub fn detect_corners(
    image: &Mat,
    board: &Board,
) -> Result<Option<Vector<Point2f>>, CalibrateError> {
    let mut grey = Mat::default();
    if image.channels() == 3 {
        opencv::imgproc::cvt_color_def(image, &mut grey, opencv::imgproc::COLOR_BGR2GRAY)?;
    } else {
        grey = image.try_clone()?;
    }
    let mut corners: Vector<Point2f> = Vector::new();
    let found = opencv::calib3d::find_chessboard_corners_sb(
        &grey,
        Size::new(board.cols, board.rows),
        &mut corners,
        opencv::calib3d::CALIB_CB_EXHAUSTIVE | opencv::calib3d::CALIB_CB_ACCURACY,
    )?;
    Ok((found && corners.len() == (board.cols * board.rows) as usize).then_some(corners))
}

/// A camera calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalibration {
    pub intrinsics: IntrinsicsConfig,
    pub width_px: i32,
    pub height_px: i32,
    /// OpenCV's RMS reprojection error over all corners of all views (pixels).
    pub rms_px: f64,
    pub views: usize,
    /// Corners per region of a 3x3 grid over the image, row by row.
    pub coverage: [[usize; 3]; 3],
    /// How the views' boards cover the image's area and reach its corners.
    pub area: AreaCoverage,
}

/// A board corner must come within this part of the image diagonal of every
/// image corner (245 px at 1280x720, 133 px at 640x480), where the lens distorts
/// most. (Views that came no nearer than 288 px at 1280x720 gave a model 44 px
/// wrong in the corners; views 234 px away recover k1 to 0.001.)
pub const MAX_CORNER_GAP: f64 = 1.0 / 6.0;

/// The part of the image area the views' boards must cover together.
pub const MIN_AREA_COVERED: f64 = 0.4;

/// Cells per side of the grid the covered area is counted on.
const AREA_GRID: usize = 48;

const IMAGE_CORNERS: [&str; 4] = ["top-left", "top-right", "bottom-right", "bottom-left"];

/// How the views' boards cover the image.
#[derive(Debug, Clone, PartialEq)]
pub struct AreaCoverage {
    /// The part of the image inside at least one view's board (the convex hull
    /// of its corners found).
    pub covered: f64,
    /// Per image corner (top-left, top-right, bottom-right, bottom-left), the
    /// distance to the nearest board corner of any view, pixels.
    pub corner_gap_px: [f64; 4],
    /// Covered part of each region of a 3x3 grid, row by row.
    pub regions: [[f64; 3]; 3],
}

/// The views' coverage of a `w` x `h` image.
pub fn area_coverage(views: &[View], w: i32, h: i32) -> AreaCoverage {
    use crate::geometry::{convex_hull, in_convex_polygon, Vec2};
    let (wf, hf) = (f64::from(w.max(1)), f64::from(h.max(1)));
    let hulls: Vec<Vec<Vec2>> = views
        .iter()
        .map(|v| {
            let pts: Vec<Vec2> = v
                .image
                .iter()
                .map(|p| Vec2::new(f64::from(p.x), f64::from(p.y)))
                .collect();
            convex_hull(&pts)
        })
        .collect();
    let corners = [(0.0, 0.0), (wf, 0.0), (wf, hf), (0.0, hf)].map(|(x, y)| Vec2::new(x, y));
    let corner_gap_px = corners.map(|c| {
        views
            .iter()
            .flat_map(|v| v.image.iter())
            .map(|p| Vec2::new(f64::from(p.x), f64::from(p.y)).distance(c))
            .fold(f64::INFINITY, f64::min)
    });
    let mut inside = 0usize;
    let mut regions = [[(0usize, 0usize); 3]; 3];
    for i in 0..AREA_GRID {
        for j in 0..AREA_GRID {
            let p = Vec2::new(
                (i as f64 + 0.5) / AREA_GRID as f64 * wf,
                (j as f64 + 0.5) / AREA_GRID as f64 * hf,
            );
            let hit = hulls.iter().any(|hl| in_convex_polygon(hl, p));
            let r = &mut regions[j * 3 / AREA_GRID][i * 3 / AREA_GRID];
            r.1 += 1;
            if hit {
                inside += 1;
                r.0 += 1;
            }
        }
    }
    AreaCoverage {
        covered: inside as f64 / (AREA_GRID * AREA_GRID) as f64,
        corner_gap_px,
        regions: regions.map(|row| row.map(|(a, n)| a as f64 / n.max(1) as f64)),
    }
}

/// Refuses views that leave an image corner or too much of the image unseen.
pub fn check_coverage(a: &AreaCoverage, w: i32, h: i32) -> Result<(), CalibrateError> {
    let max_gap_px = MAX_CORNER_GAP * f64::from(w).hypot(f64::from(h));
    let far: Vec<String> = IMAGE_CORNERS
        .iter()
        .zip(a.corner_gap_px)
        .filter(|(_, g)| g.is_nan() || *g > max_gap_px)
        .map(|(n, g)| format!("{n} (nearest board corner {g:.0} px away)"))
        .collect();
    if !far.is_empty() {
        return Err(CalibrateError::CornersNotReached {
            far: far.join(", "),
            max_gap_px,
        });
    }
    if a.covered.is_nan() || a.covered < MIN_AREA_COVERED {
        let mut by: Vec<(f64, &str)> = (0..3)
            .flat_map(|r| (0..3).map(move |c| (r, c)))
            .map(|(r, c)| (a.regions[r][c], REGION_NAMES[r][c]))
            .collect();
        by.sort_by(|x, y| x.0.total_cmp(&y.0));
        return Err(CalibrateError::TooLittleCoverage {
            covered_pct: 100.0 * a.covered,
            needed_pct: 100.0 * MIN_AREA_COVERED,
            sparse: by
                .iter()
                .take(3)
                .map(|(f, n)| format!("{n} {:.0}%", 100.0 * f))
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    Ok(())
}

const REGION_NAMES: [[&str; 3]; 3] = [
    ["top-left", "top", "top-right"],
    ["left", "centre", "right"],
    ["bottom-left", "bottom", "bottom-right"],
];

/// Corners per region of a 3x3 grid.
pub fn coverage(views: &[View], w: i32, h: i32) -> [[usize; 3]; 3] {
    let mut g = [[0usize; 3]; 3];
    for v in views {
        for p in v.image.iter() {
            let cx = ((p.x as f64 / w as f64 * 3.0) as usize).min(2);
            let cy = ((p.y as f64 / h as f64 * 3.0) as usize).min(2);
            g[cy][cx] += 1;
        }
    }
    g
}

/// Fits intrinsics and distortion (k1, k2, p1, p2, k3) to the views' corners.
pub fn calibrate(
    views: &[View],
    board: &Pattern,
    width_px: i32,
    height_px: i32,
    min_views: usize,
) -> Result<CameraCalibration, CalibrateError> {
    if views.len() < min_views.max(3) {
        return Err(CalibrateError::TooFewViews {
            found: views.len(),
            needed: min_views.max(3),
            board: board.describe(),
        });
    }
    let cov = coverage(views, width_px, height_px);
    let area = area_coverage(views, width_px, height_px);
    check_coverage(&area, width_px, height_px)?;
    let obj: Vector<Vector<Point3f>> = views.iter().map(|v| v.board.clone()).collect();
    let img: Vector<Vector<Point2f>> = views.iter().map(|v| v.image.clone()).collect();
    let mut k = Mat::default();
    let mut d = Mat::default();
    let (mut rv, mut tv) = (Vector::<Mat>::new(), Vector::<Mat>::new());
    let rms = opencv::calib3d::calibrate_camera(
        &obj,
        &img,
        Size::new(width_px, height_px),
        &mut k,
        &mut d,
        &mut rv,
        &mut tv,
        0,
        TermCriteria::new(
            opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS,
            100,
            1e-12,
        )?,
    )?;
    let at =
        |m: &Mat, i: i32, j: i32| -> Result<f64, CalibrateError> { Ok(*m.at_2d::<f64>(i, j)?) };
    let dist: Vec<f64> = (0..5)
        .map(|i| {
            if d.rows() == 1 {
                at(&d, 0, i)
            } else {
                at(&d, i, 0)
            }
        })
        .collect::<Result<_, _>>()?;
    Ok(CameraCalibration {
        intrinsics: IntrinsicsConfig {
            fx_px: at(&k, 0, 0)?,
            fy_px: at(&k, 1, 1)?,
            cx_px: at(&k, 0, 2)?,
            cy_px: at(&k, 1, 2)?,
            k1: dist[0],
            k2: dist[1],
            p1: dist[2],
            p2: dist[3],
            k3: dist[4],
        },
        width_px,
        height_px,
        rms_px: rms,
        views: views.len(),
        coverage: cov,
        area,
    })
}

impl CameraCalibration {
    /// The `[vision.intrinsics]` section.
    pub fn to_toml(&self) -> String {
        let k = &self.intrinsics;
        format!(
            "# brittlestar calibrate-camera: {} views at {}x{}, reprojection RMS {:.3} px\n\
             [vision.intrinsics]\n\
             fx_px = {:.4}\nfy_px = {:.4}\ncx_px = {:.4}\ncy_px = {:.4}\n\
             k1 = {:.6}\nk2 = {:.6}\np1 = {:.6}\np2 = {:.6}\nk3 = {:.6}\n",
            self.views,
            self.width_px,
            self.height_px,
            self.rms_px,
            k.fx_px,
            k.fy_px,
            k.cx_px,
            k.cy_px,
            k.k1,
            k.k2,
            k.p1,
            k.p2,
            k.k3
        )
    }

    /// Coverage as three lines of corner counts (and the part of each region
    /// inside a board), then the area covered and the gaps at the image corners.
    pub fn coverage_table(&self) -> String {
        let a = &self.area;
        let mut lines: Vec<String> = self
            .coverage
            .iter()
            .zip(&a.regions)
            .map(|(r, f)| {
                format!(
                    "{:>7} {:>7} {:>7}    ({:>3.0}% {:>3.0}% {:>3.0}% covered)",
                    r[0],
                    r[1],
                    r[2],
                    100.0 * f[0],
                    100.0 * f[1],
                    100.0 * f[2]
                )
            })
            .collect();
        lines.push(format!(
            "image area covered {:.0}%; nearest board corner to each image corner: {}",
            100.0 * a.covered,
            IMAGE_CORNERS
                .iter()
                .zip(a.corner_gap_px)
                .map(|(n, g)| format!("{n} {g:.0} px"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
        lines.join("\n")
    }
}

/// Collects the board views from the input.
fn collect_views(
    args: &CalibrateCameraArgs,
    board: &Pattern,
) -> anyhow::Result<(Vec<View>, i32, i32, usize)> {
    let detector = Detector::new(board)?;
    let mut views = Vec::new();
    let mut size: Option<(i32, i32)> = None;
    let mut tried = 0usize;
    let mut take = |img: &Mat, views: &mut Vec<View>| -> anyhow::Result<()> {
        let s = (img.cols(), img.rows());
        if let Some(prev) = size {
            if prev != s {
                return Err(CalibrateError::MixedSizes {
                    a: format!("{}x{}", prev.0, prev.1),
                    b: format!("{}x{}", s.0, s.1),
                }
                .into());
            }
        }
        size = Some(s);
        tried += 1;
        if let Some(v) = detector.detect(img)? {
            views.push(v);
        }
        Ok(())
    };
    let stream_spec = match (&args.path, args.device) {
        (Some(p), None) if p.is_dir() || crate::vision::capture::is_image_path(p) => {
            let files: Vec<PathBuf> = if p.is_dir() {
                let mut f: Vec<PathBuf> = std::fs::read_dir(p)
                    .with_context(|| format!("{}", p.display()))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| crate::vision::capture::is_image_path(p))
                    .collect();
                f.sort();
                f
            } else {
                vec![p.clone()]
            };
            for f in files {
                let img = opencv::imgcodecs::imread(
                    &f.to_string_lossy(),
                    opencv::imgcodecs::IMREAD_COLOR,
                )?;
                if img.empty() {
                    anyhow::bail!("{}: not an image OpenCV can read", f.display());
                }
                take(&img, &mut views)?;
            }
            None
        }
        (Some(p), None) => {
            if !p.exists() {
                anyhow::bail!("{}: no such file or directory", p.display());
            }
            Some(CaptureSpec::File(p.clone()))
        }
        (None, Some(d)) => Some(CaptureSpec::Device(d)),
        _ => anyhow::bail!("give a PATH (image directory, image or video) or --device N, not both"),
    };
    if let Some(spec) = stream_spec {
        let mut src = OpenCvCapture::open(spec, &CaptureConfig::default(), ReplayTiming::Fast)?;
        let mut n = 0usize;
        while views.len() < args.max_views {
            match src.next_frame() {
                Ok(f) => {
                    if n.is_multiple_of(args.every.max(1)) {
                        take(&f.image, &mut views)?;
                        if args.device.is_some() {
                            eprintln!("view {}: {} boards so far", n, views.len());
                        }
                    }
                    n += 1;
                }
                Err(CaptureError::EndOfStream) => break,
                Err(e) => return Err(e.into()),
            }
        }
    }
    let (w, h) = size.unwrap_or((0, 0));
    Ok((views, w, h, tried))
}

/// The command.
pub fn cli(args: &CalibrateCameraArgs) -> anyhow::Result<()> {
    run(args).map(|_| ())
}

/// The command, returning the calibration it printed.
pub fn run(args: &CalibrateCameraArgs) -> anyhow::Result<CameraCalibration> {
    let board = Pattern::parse(&args.board, args.square_m)?;
    let (views, w, h, tried) = collect_views(args, &board)?;
    eprintln!(
        "calibrate-camera: {} found in {} of {} frames",
        board.describe(),
        views.len(),
        tried
    );
    let cal = calibrate(&views, &board, w, h, args.min_views)?;
    eprintln!(
        "calibrate-camera: reprojection RMS {:.3} px over {} views; corners per image region:\n{}",
        cal.rms_px,
        cal.views,
        cal.coverage_table()
    );
    if cal.rms_px > 1.0 {
        eprintln!("calibrate-camera: warning: RMS above 1 px; check focus, motion blur and that the board is flat");
    }
    let toml = cal.to_toml();
    print!("{toml}");
    if let Some(out) = &args.out {
        std::fs::write(out, &toml).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(cal)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn board_spec_is_checked() {
        assert_eq!(
            Board::parse("9x6", 0.02).unwrap(),
            Board {
                cols: 9,
                rows: 6,
                square_m: 0.02
            }
        );
        assert!(Board::parse("9", 0.02).is_err());
        assert!(Board::parse("2x6", 0.02).is_err());
        assert!(Board::parse("9x6", 0.0).is_err());
        assert_eq!(
            Pattern::parse("charuco:11x8:0.022", 0.03).unwrap(),
            Pattern::Charuco(CharucoSpec {
                cols: 11,
                rows: 8,
                square_m: 0.03,
                marker_m: 0.022,
                dictionary: TagDictionary::Aruco6x6_250,
            })
        );
        assert!(
            Pattern::parse("charuco:11x8:0.04", 0.03).is_err(),
            "marker > square"
        );
        assert!(Pattern::parse("charuco:11x8:0.02:aruco4x4_50", 0.03).is_ok());
        assert!(
            Pattern::parse("charuco:12x10:0.02:aruco4x4_50", 0.03).is_err(),
            "61 markers > 50"
        );
        assert!(Pattern::parse("charuco:11x8:0.02:nope", 0.03).is_err());
    }

    #[test]
    fn too_few_views_and_empty_regions_are_refused_by_name() {
        let b = Pattern::parse("4x3", 0.02).unwrap();
        let v = View {
            image: (0..12)
                .map(|i| Point2f::new(10.0 + i as f32, 10.0))
                .collect(),
            board: (0..12).map(|i| Point3f::new(i as f32, 0.0, 0.0)).collect(),
        };
        let e = calibrate(std::slice::from_ref(&v), &b, 640, 480, 10).unwrap_err();
        assert!(
            matches!(e, CalibrateError::TooFewViews { found: 1, .. }),
            "{e}"
        );
        let e = calibrate(&vec![v; 12], &b, 640, 480, 10).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("bottom-right") && !msg.contains("top-left,"),
            "{msg}"
        );
    }

    /// A view: a `cols` x `rows` grid of corners `step` px apart from `(x0, y0)`.
    fn grid_view(x0: f32, y0: f32, step: f32, cols: usize, rows: usize) -> View {
        let (mut image, mut board) = (Vector::new(), Vector::new());
        for j in 0..rows {
            for i in 0..cols {
                image.push(Point2f::new(x0 + step * i as f32, y0 + step * j as f32));
                board.push(Point3f::new(0.02 * i as f32, 0.02 * j as f32, 0.0));
            }
        }
        View { image, board }
    }

    #[test]
    fn views_that_never_reach_the_image_corners_are_refused_though_every_cell_has_a_corner() {
        // The case: a corner in each 3x3 cell of a 1280x720 image, none
        // within 288 px of an image corner.
        let b = Pattern::parse("5x4", 0.02).unwrap();
        let views: Vec<View> = [300.0f32, 560.0, 860.0]
            .iter()
            .flat_map(|&x| {
                [200.0f32, 300.0, 470.0]
                    .iter()
                    .map(move |&y| grid_view(x, y, 30.0, 5, 4))
            })
            .collect();
        let cells = coverage(&views, 1280, 720);
        assert!(cells.iter().flatten().all(|&n| n > 0), "{cells:?}");
        let a = area_coverage(&views, 1280, 720);
        assert!(a.corner_gap_px.iter().all(|&g| g > 288.0), "{a:?}");
        let msg = calibrate(&views, &b, 1280, 720, 3)
            .map(|c| format!("accepted: {c:?}"))
            .unwrap_or_else(|e| e.to_string());
        for corner in ["top-left", "top-right", "bottom-right", "bottom-left"] {
            assert!(msg.contains(corner), "{msg}");
        }
        assert!(
            msg.contains("image's corners") && msg.contains("within 245 px"),
            "an actionable message: {msg}"
        );
    }

    #[test]
    fn views_in_the_corners_alone_cover_too_little_of_the_image() {
        let b = Pattern::parse("4x3", 0.02).unwrap();
        let views: Vec<View> = [
            (5.0f32, 5.0f32),
            (1180.0, 5.0),
            (1180.0, 650.0),
            (5.0, 650.0),
        ]
        .iter()
        .map(|&(x, y)| grid_view(x, y, 30.0, 4, 3))
        .collect();
        let msg = calibrate(&views, &b, 1280, 720, 3).unwrap_err().to_string();
        assert!(
            msg.contains("% of the image") && msg.contains("centre"),
            "{msg}"
        );
        // The same views with the middle of the image filled are not refused for
        // coverage.
        let mut more = views.clone();
        for (x, y) in [
            (80.0f32, 60.0f32),
            (500.0, 60.0),
            (80.0, 380.0),
            (500.0, 380.0),
            (900.0, 60.0),
            (900.0, 380.0),
        ] {
            more.push(grid_view(x, y, 60.0, 6, 5));
        }
        let a = area_coverage(&more, 1280, 720);
        assert!(check_coverage(&a, 1280, 720).is_ok(), "{a:?}");
    }
}
