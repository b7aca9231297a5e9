//! A raw camera stream over a Unix socket: how a simulator running in its own
//! process (`brittlestar sim --frames PATH`) hands its rendered frames to the
//! daemon, like a network camera, so that nothing but pixels crosses over.
//!
//! Format (little-endian), one record per frame: a 32-byte header
//! `b"BSFR"`, version `u16` (= 1), reserved `u16` (= 0), width `u32`, height `u32`,
//! the source's frame number `u64`, the source's clock in microseconds `u64`;
//! then `width * height * 3` bytes of BGR, row-major, no padding.
//!
//! [`write_frame`] is the server's half, [`FrameStreamSource`] the daemon's: a
//! [`FrameSource`] that connects, reads records, and on any error (no server yet,
//! a closed socket, a stalled one, a bad header) reports `Disconnected` and
//! reconnects with backoff. It must not interpret the pixels.

use std::io::{self, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use opencv::core::{Mat, CV_8UC3};
use opencv::prelude::*;

use super::capture::{Backoff, CaptureError, Frame, FrameSource};

const MAGIC: &[u8; 4] = b"BSFR";
const VERSION: u16 = 1;
/// Header bytes before the pixels.
pub const HEADER_LEN: usize = 32;
/// Largest frame side accepted (a corrupt header must not allocate gigabytes).
pub const MAX_SIDE_PX: u32 = 8192;
/// A server that sends nothing for this long is treated as gone.
const READ_TIMEOUT: Duration = Duration::from_secs(2);

/// A frame header that does not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeaderError {
    #[error("not a brittlestar frame stream (magic {0:02x?})")]
    Magic([u8; 4]),
    #[error("frame stream version {0} (this build reads version {VERSION})")]
    Version(u16),
    #[error("frame size {0}x{1} outside 1..={MAX_SIDE_PX} px")]
    Size(u32, u32),
}

/// One record's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    pub width: u32,
    pub height: u32,
    pub seq: u64,
    pub timestamp_us: u64,
}

impl FrameHeader {
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0..4].copy_from_slice(MAGIC);
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[8..12].copy_from_slice(&self.width.to_le_bytes());
        b[12..16].copy_from_slice(&self.height.to_le_bytes());
        b[16..24].copy_from_slice(&self.seq.to_le_bytes());
        b[24..32].copy_from_slice(&self.timestamp_us.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8; HEADER_LEN]) -> Result<Self, HeaderError> {
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u64_at = |i: usize| {
            let mut w = [0u8; 8];
            w.copy_from_slice(&b[i..i + 8]);
            u64::from_le_bytes(w)
        };
        let magic = [b[0], b[1], b[2], b[3]];
        if &magic != MAGIC {
            return Err(HeaderError::Magic(magic));
        }
        let version = u16::from_le_bytes([b[4], b[5]]);
        if version != VERSION {
            return Err(HeaderError::Version(version));
        }
        let (width, height) = (u32_at(8), u32_at(12));
        if !(1..=MAX_SIDE_PX).contains(&width) || !(1..=MAX_SIDE_PX).contains(&height) {
            return Err(HeaderError::Size(width, height));
        }
        Ok(Self {
            width,
            height,
            seq: u64_at(16),
            timestamp_us: u64_at(24),
        })
    }

    fn pixel_bytes(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }
}

/// Writes one BGR frame (CV_8UC3, continuous or not) as a record.
pub fn write_frame(out: &mut impl Write, frame: &Frame) -> io::Result<()> {
    write_image(out, &frame.image, frame.seq, frame.timestamp_s)
}

fn write_image(
    out: &mut impl Write,
    img: &impl MatTraitConst,
    seq: u64,
    timestamp_s: f64,
) -> io::Result<()> {
    if img.typ() != CV_8UC3 || img.cols() <= 0 || img.rows() <= 0 {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "only non-empty 8-bit BGR frames can be streamed",
        ));
    }
    let header = FrameHeader {
        width: img.cols() as u32,
        height: img.rows() as u32,
        seq,
        timestamp_us: (timestamp_s.max(0.0) * 1e6) as u64,
    };
    out.write_all(&header.encode())?;
    let row_bytes = img.cols() as usize * 3;
    if img.is_continuous() {
        let data = img.data_bytes().map_err(io::Error::other)?;
        out.write_all(&data[..row_bytes * img.rows() as usize])?;
    } else {
        for r in 0..img.rows() {
            let row = img.row(r).map_err(io::Error::other)?;
            let row = row.try_clone().map_err(io::Error::other)?;
            out.write_all(&row.data_bytes().map_err(io::Error::other)?[..row_bytes])?;
        }
    }
    Ok(())
}

/// Reads one record (blocking), the pixels straight into a BGR `Mat` (one copy
/// per frame). `Ok(None)`: the server closed between records.
pub fn read_frame(input: &mut impl Read) -> Result<Option<(FrameHeader, Mat)>, CaptureError> {
    let mut h = [0u8; HEADER_LEN];
    match read_full(input, &mut h) {
        Ok(true) => {}
        Ok(false) => return Ok(None),
        Err(e) => return Err(CaptureError::Read(e.to_string())),
    }
    let header = FrameHeader::decode(&h).map_err(|e| CaptureError::Read(e.to_string()))?;
    let cv = |e: opencv::Error| CaptureError::Read(e.to_string());
    let mut image = Mat::new_rows_cols_with_default(
        header.height as i32,
        header.width as i32,
        CV_8UC3,
        opencv::core::Scalar::all(0.0),
    )
    .map_err(cv)?;
    let pixels = image.data_bytes_mut().map_err(cv)?;
    debug_assert_eq!(pixels.len(), header.pixel_bytes());
    input
        .read_exact(pixels)
        .map_err(|e| CaptureError::Read(format!("frame {} cut short: {e}", header.seq)))?;
    Ok(Some((header, image)))
}

/// `read_exact`, except that EOF before the first byte is `Ok(false)`.
fn read_full(input: &mut impl Read, buf: &mut [u8]) -> io::Result<bool> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..]) {
            Ok(0) if got == 0 => return Ok(false),
            Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(true)
}

/// The daemon's end: a camera at a Unix socket.
pub struct FrameStreamSource {
    path: PathBuf,
    stream: Option<UnixStream>,
    backoff: Backoff,
    seq: u64,
}

impl FrameStreamSource {
    /// Connects lazily: the first [`FrameSource::next_frame`] tries.
    pub fn new(path: impl Into<PathBuf>, reconnect_min: Duration, reconnect_max: Duration) -> Self {
        Self {
            path: path.into(),
            stream: None,
            backoff: Backoff::new(reconnect_min, reconnect_max),
            seq: 0,
        }
    }

    fn disconnected(&mut self, why: &str) -> CaptureError {
        self.stream = None;
        let (attempt, retry_in) = self.backoff.fail();
        tracing::debug!(path = %self.path.display(), attempt, "frame stream: {why}");
        CaptureError::Disconnected {
            source_name: self.describe(),
            attempt,
            retry_in,
        }
    }
}

impl FrameSource for FrameStreamSource {
    fn next_frame(&mut self) -> Result<Frame, CaptureError> {
        if self.stream.is_none() {
            match UnixStream::connect(&self.path) {
                Ok(s) => {
                    if let Err(e) = s.set_read_timeout(Some(READ_TIMEOUT)) {
                        return Err(self.disconnected(&format!("cannot set a timeout: {e}")));
                    }
                    self.stream = Some(s);
                }
                Err(e) => {
                    let err = self.disconnected(&format!("cannot connect: {e}"));
                    if let CaptureError::Disconnected { retry_in, .. } = &err {
                        std::thread::sleep(*retry_in);
                    }
                    return Err(err);
                }
            }
        }
        let Some(stream) = self.stream.as_mut() else {
            return Err(self.disconnected("no stream"));
        };
        match read_frame(stream) {
            Ok(Some((header, image))) => {
                self.backoff.reset();
                let frame = Frame {
                    image,
                    seq: self.seq,
                    captured_at: Instant::now(),
                    timestamp_s: header.timestamp_us as f64 / 1e6,
                };
                self.seq += 1;
                Ok(frame)
            }
            Ok(None) => Err(self.disconnected("the server closed the stream")),
            Err(e) => Err(self.disconnected(&e.to_string())),
        }
    }

    fn describe(&self) -> String {
        format!("frame stream {}", self.path.display())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, Vec3b};

    fn frame(w: i32, h: i32, seq: u64) -> Frame {
        let mut m = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(0.0)).unwrap();
        for y in 0..h {
            for x in 0..w {
                *m.at_2d_mut::<Vec3b>(y, x).unwrap() =
                    Vec3b::from([x as u8, y as u8, (x + y) as u8 ^ seq as u8]);
            }
        }
        Frame::new(m, seq, seq as f64 / 30.0)
    }

    #[test]
    fn a_frame_round_trips_pixel_for_pixel() {
        let f = frame(7, 5, 3);
        let mut buf = Vec::new();
        write_frame(&mut buf, &f).unwrap();
        assert_eq!(buf.len(), HEADER_LEN + 7 * 5 * 3);
        let (h, m) = read_frame(&mut buf.as_slice()).unwrap().unwrap();
        assert_eq!((h.width, h.height, h.seq), (7, 5, 3));
        assert_eq!(h.timestamp_us, 100_000);
        assert_eq!(
            m.at_2d::<Vec3b>(4, 6).unwrap(),
            f.image.at_2d::<Vec3b>(4, 6).unwrap()
        );
        assert_eq!(m.data_bytes().unwrap(), f.image.data_bytes().unwrap());
    }

    #[test]
    fn a_region_of_interest_streams_as_its_own_pixels() {
        let f = frame(9, 6, 0);
        let roi = Mat::roi(&f.image, opencv::core::Rect::new(2, 1, 4, 3))
            .unwrap()
            .try_clone()
            .unwrap();
        // A header over the parent's rows: not continuous.
        let view = Mat::roi(&f.image, opencv::core::Rect::new(2, 1, 4, 3)).unwrap();
        assert!(!view.is_continuous());
        let mut buf = Vec::new();
        write_image(&mut buf, &view, 0, 0.0).unwrap();
        let (h, m) = read_frame(&mut buf.as_slice()).unwrap().unwrap();
        assert_eq!(m.data_bytes().unwrap(), roi.data_bytes().unwrap());
        assert_eq!((h.width, h.height), (4, 3));
    }

    #[test]
    fn bad_headers_are_errors_not_allocations() {
        let good = FrameHeader {
            width: 4,
            height: 4,
            seq: 0,
            timestamp_us: 0,
        }
        .encode();
        let mut bad = good;
        bad[0] = b'X';
        assert!(matches!(
            FrameHeader::decode(&bad),
            Err(HeaderError::Magic(_))
        ));
        let mut bad = good;
        bad[4] = 9;
        assert_eq!(FrameHeader::decode(&bad), Err(HeaderError::Version(9)));
        let mut bad = good;
        bad[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            FrameHeader::decode(&bad),
            Err(HeaderError::Size(..))
        ));
        // A truncated record is an error; a clean end between records is not.
        let mut buf = Vec::new();
        write_frame(&mut buf, &frame(4, 4, 1)).unwrap();
        assert!(read_frame(&mut &buf[..HEADER_LEN + 5]).is_err());
        assert!(read_frame(&mut &buf[..10]).is_err());
        assert!(matches!(read_frame(&mut &buf[..0]), Ok(None)));
    }

    #[test]
    fn the_source_reconnects_after_the_server_goes_away() {
        let dir = std::env::temp_dir().join(format!("bs-fs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cam.sock");
        let _ = std::fs::remove_file(&path);
        let mut src =
            FrameStreamSource::new(&path, Duration::from_millis(1), Duration::from_millis(4));
        // No server yet.
        assert!(matches!(
            src.next_frame(),
            Err(CaptureError::Disconnected { attempt: 1, .. })
        ));
        let listener = std::os::unix::net::UnixListener::bind(&path).unwrap();
        let server = std::thread::spawn(move || {
            for round in 0..2u64 {
                let (mut s, _) = listener.accept().unwrap();
                write_frame(&mut s, &frame(8, 6, round * 10)).unwrap();
                write_frame(&mut s, &frame(8, 6, round * 10 + 1)).unwrap();
                // Dropping `s` closes the stream: the client must reconnect.
            }
        });
        let mut got = Vec::new();
        let mut disconnects = 0;
        while got.len() < 4 {
            match src.next_frame() {
                Ok(f) => got.push((f.seq, f.image.cols(), f.timestamp_s)),
                Err(CaptureError::Disconnected { .. }) => disconnects += 1,
                Err(e) => panic!("{e}"),
            }
            assert!(disconnects < 1000, "never reconnected");
        }
        server.join().unwrap();
        assert_eq!(got.iter().map(|g| g.0).collect::<Vec<_>>(), [0, 1, 2, 3]);
        assert!(got.iter().all(|g| g.1 == 8));
        assert!((got[2].2 - 10.0 / 30.0).abs() < 1e-5, "{got:?}");
        assert!(disconnects >= 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
