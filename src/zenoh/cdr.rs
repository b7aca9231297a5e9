//! The pose as ROS 2's `geometry_msgs/msg/PoseStamped` in CDR (little-endian
//! XCDR1, encapsulation `00 01 00 00`), the bytes `zenoh-bridge-ros2dds` passes to
//! DDS unchanged: published on `brittlestar/<rig>/ros/pose` so a ROS 2 node sees
//! the topic `/brittlestar/<rig>/ros/pose` through the bridge.
//!
//! Encoding only, of values already measured; it must not publish, and it takes no
//! command (goals need the token, which a ROS message cannot carry).

/// Appends `v` after padding to `align` bytes (counted from the data's start,
/// after the 4-byte encapsulation header).
fn put(out: &mut Vec<u8>, align: usize, bytes: &[u8]) {
    while !(out.len() - 4).is_multiple_of(align) {
        out.push(0);
    }
    out.extend_from_slice(bytes);
}

/// `PoseStamped` for a planar pose: stamp from nanoseconds since the Unix epoch,
/// position `(x_m, y_m, 0)`, orientation the yaw `theta_rad` about +z.
pub fn pose_stamped(stamp_ns: u64, frame_id: &str, x_m: f64, y_m: f64, theta_rad: f64) -> Vec<u8> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    let sec = i32::try_from(stamp_ns / 1_000_000_000).unwrap_or(i32::MAX);
    let nanosec = u32::try_from(stamp_ns % 1_000_000_000).unwrap_or(0);
    put(&mut out, 4, &sec.to_le_bytes());
    put(&mut out, 4, &nanosec.to_le_bytes());
    let len = u32::try_from(frame_id.len() + 1).unwrap_or(u32::MAX);
    put(&mut out, 4, &len.to_le_bytes());
    out.extend_from_slice(frame_id.as_bytes());
    out.push(0);
    let (s, c) = (theta_rad / 2.0).sin_cos();
    for v in [x_m, y_m, 0.0, 0.0, 0.0, s, c] {
        put(&mut out, 8, &v.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_stamped_has_the_ros_layout() {
        let b = pose_stamped(
            1_700_000_001_250_000_000,
            "world",
            0.5,
            -0.25,
            std::f64::consts::PI,
        );
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(
            i32::from_le_bytes(b[4..8].try_into().unwrap()),
            1_700_000_001
        );
        assert_eq!(
            u32::from_le_bytes(b[8..12].try_into().unwrap()),
            250_000_000
        );
        assert_eq!(u32::from_le_bytes(b[12..16].try_into().unwrap()), 6);
        assert_eq!(&b[16..22], b"world\0");
        // 18 data bytes so far, padded to 24: the doubles start at 4 + 24.
        assert_eq!(&b[22..28], &[0; 6]);
        let f = |i: usize| f64::from_le_bytes(b[28 + 8 * i..36 + 8 * i].try_into().unwrap());
        assert_eq!((f(0), f(1), f(2)), (0.5, -0.25, 0.0));
        assert!(
            (f(5) - 1.0).abs() < 1e-12 && f(6).abs() < 1e-12,
            "{} {}",
            f(5),
            f(6)
        );
        assert_eq!(b.len(), 28 + 56);
    }
}
