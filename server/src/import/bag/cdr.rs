//! A decoder of OMG CDR (XCDR1, as ROS 2 and rosbag2 write it) for the few ROS 2 messages a
//! demonstration is made of: `sensor_msgs/msg/CompressedImage` and `Image`,
//! `geometry_msgs/msg/PoseStamped` and `sensor_msgs/msg/JointState`.
//!
//! Untrusted input: every length is checked against the bytes that remain before anything is
//! allocated, so a message can never claim more memory than it is long.

/// Why a CDR message does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than its encapsulation header.
    #[error("shorter than the 4-byte CDR encapsulation header")]
    NoHeader,
    /// Not plain CDR (e.g. parameter lists or XCDR2).
    #[error("encapsulation {0:#06x} is not plain CDR (0x0000 big- or 0x0001 little-endian)")]
    Encapsulation(u16),
    /// The message ends inside a field.
    #[error("ends inside field `{0}`")]
    Truncated(&'static str),
    /// A string is not NUL-terminated UTF-8.
    #[error("field `{0}` is not a NUL-terminated UTF-8 string")]
    BadString(&'static str),
}

/// A position in a CDR message, reading fields in order.
pub struct CdrReader<'a> {
    body: &'a [u8],
    at: usize,
    little_endian: bool,
}

impl<'a> CdrReader<'a> {
    /// A reader of `message`, encapsulation header included.
    pub fn new(message: &'a [u8]) -> Result<Self, CdrError> {
        let Some((head, body)) = message.split_first_chunk::<4>() else {
            return Err(CdrError::NoHeader);
        };
        let little_endian = match u16::from_be_bytes([head[0], head[1]]) {
            0x0000 => false,
            0x0001 => true,
            other => return Err(CdrError::Encapsulation(other)),
        };
        Ok(CdrReader {
            body,
            at: 0,
            little_endian,
        })
    }

    /// The next `N` bytes of field `field`, aligned to `N` from the body's start.
    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        let start = self.at.next_multiple_of(N);
        let bytes = self
            .body
            .get(start..start + N)
            .ok_or(CdrError::Truncated(field))?;
        self.at = start + N;
        Ok(bytes.try_into().expect("the slice is N long"))
    }

    /// A `uint8`.
    pub fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take::<1>(field)?[0])
    }

    /// A `uint32`.
    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        let b = self.take::<4>(field)?;
        Ok(if self.little_endian {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    /// An `int32`.
    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(self.u32(field)? as i32)
    }

    /// A `float64`.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        let b = self.take::<8>(field)?;
        Ok(if self.little_endian {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }

    /// A sequence's length, checked against the bytes left for `element_size`-byte elements.
    fn len(&mut self, field: &'static str, element_size: usize) -> Result<usize, CdrError> {
        let n = self.u32(field)? as usize;
        let left = self.body.len() - self.at;
        if n.saturating_mul(element_size) > left {
            return Err(CdrError::Truncated(field));
        }
        Ok(n)
    }

    /// A `uint8[]` (or `byte[]`), borrowed.
    pub fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.len(field, 1)?;
        let out = &self.body[self.at..self.at + n];
        self.at += n;
        Ok(out)
    }

    /// A `string`: its length counts the terminating NUL.
    pub fn string(&mut self, field: &'static str) -> Result<&'a str, CdrError> {
        let raw = self.bytes(field)?;
        let Some((0, text)) = raw.split_last() else {
            return Err(CdrError::BadString(field));
        };
        std::str::from_utf8(text).map_err(|_| CdrError::BadString(field))
    }

    /// A `float64[]`.
    pub fn f64s(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.len(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }

    /// A `string[]`.
    pub fn strings(&mut self, field: &'static str) -> Result<Vec<&'a str>, CdrError> {
        // Each string takes at least its 4-byte length and its NUL.
        let n = self.len(field, 5)?;
        (0..n).map(|_| self.string(field)).collect()
    }
}

/// `std_msgs/msg/Header`: when (ns since the Unix epoch, from `builtin_interfaces/Time`) and
/// in which frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Header<'a> {
    /// The stamp, ns; negative seconds read as before the epoch and are refused by callers.
    pub stamp_ns: i64,
    /// `frame_id`.
    pub frame_id: &'a str,
}

/// Reads a `std_msgs/msg/Header`.
pub fn header<'a>(r: &mut CdrReader<'a>) -> Result<Header<'a>, CdrError> {
    let sec = r.i32("header.stamp.sec")?;
    let nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    Ok(Header {
        stamp_ns: i64::from(sec) * 1_000_000_000 + i64::from(nanosec),
        frame_id,
    })
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImage<'a> {
    /// Its header.
    pub header: Header<'a>,
    /// e.g. `jpeg`, `png`, `rgb8; jpeg compressed bgr8`.
    pub format: &'a str,
    /// The encoded image.
    pub data: &'a [u8],
}

/// Decodes a `sensor_msgs/msg/CompressedImage`.
pub fn compressed_image(message: &[u8]) -> Result<CompressedImage<'_>, CdrError> {
    let mut r = CdrReader::new(message)?;
    Ok(CompressedImage {
        header: header(&mut r)?,
        format: r.string("format")?,
        data: r.bytes("data")?,
    })
}

/// `sensor_msgs/msg/Image`: raw pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<'a> {
    /// Its header.
    pub header: Header<'a>,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// e.g. `rgb8`, `bgr8`, `mono8`.
    pub encoding: &'a str,
    /// Whether multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// `step × height` bytes of pixels.
    pub data: &'a [u8],
}

/// Decodes a `sensor_msgs/msg/Image`.
pub fn image(message: &[u8]) -> Result<Image<'_>, CdrError> {
    let mut r = CdrReader::new(message)?;
    Ok(Image {
        header: header(&mut r)?,
        height: r.u32("height")?,
        width: r.u32("width")?,
        encoding: r.string("encoding")?,
        is_bigendian: r.u8("is_bigendian")?,
        step: r.u32("step")?,
        data: r.bytes("data")?,
    })
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStamped<'a> {
    /// Its header.
    pub header: Header<'a>,
    /// x y z, metres.
    pub position: [f64; 3],
    /// The quaternion as ROS orders it: x y z w.
    pub orientation_xyzw: [f64; 4],
}

/// Decodes a `geometry_msgs/msg/PoseStamped`.
pub fn pose_stamped(message: &[u8]) -> Result<PoseStamped<'_>, CdrError> {
    let mut r = CdrReader::new(message)?;
    let header = header(&mut r)?;
    let mut position = [0.0; 3];
    for (v, field) in
        position
            .iter_mut()
            .zip(["pose.position.x", "pose.position.y", "pose.position.z"])
    {
        *v = r.f64(field)?;
    }
    let mut orientation_xyzw = [0.0; 4];
    for (v, field) in orientation_xyzw.iter_mut().zip([
        "pose.orientation.x",
        "pose.orientation.y",
        "pose.orientation.z",
        "pose.orientation.w",
    ]) {
        *v = r.f64(field)?;
    }
    Ok(PoseStamped {
        header,
        position,
        orientation_xyzw,
    })
}

/// `sensor_msgs/msg/JointState` (velocities and efforts are not needed and not read).
#[derive(Debug, Clone, PartialEq)]
pub struct JointState<'a> {
    /// Its header.
    pub header: Header<'a>,
    /// Joint names.
    pub name: Vec<&'a str>,
    /// Joint positions (m or rad), by name.
    pub position: Vec<f64>,
}

/// Decodes a `sensor_msgs/msg/JointState`.
pub fn joint_state(message: &[u8]) -> Result<JointState<'_>, CdrError> {
    let mut r = CdrReader::new(message)?;
    Ok(JointState {
        header: header(&mut r)?,
        name: r.strings("name")?,
        position: r.f64s("position")?,
    })
}

#[cfg(test)]
pub(crate) mod testing {
    //! Writing CDR, for tests and fuzz seeds.

    /// A little-endian CDR writer (aligned as the reader aligns).
    #[derive(Default)]
    pub struct Writer(pub Vec<u8>);

    impl Writer {
        pub fn new() -> Self {
            Writer(vec![0, 1, 0, 0])
        }
        pub fn align(&mut self, n: usize) {
            while !(self.0.len() - 4).is_multiple_of(n) {
                self.0.push(0);
            }
        }
        pub fn u32(&mut self, v: u32) -> &mut Self {
            self.align(4);
            self.0.extend(v.to_le_bytes());
            self
        }
        pub fn f64(&mut self, v: f64) -> &mut Self {
            self.align(8);
            self.0.extend(v.to_le_bytes());
            self
        }
        pub fn string(&mut self, s: &str) -> &mut Self {
            self.u32(s.len() as u32 + 1);
            self.0.extend(s.as_bytes());
            self.0.push(0);
            self
        }
        pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
            self.u32(b.len() as u32);
            self.0.extend(b);
            self
        }
        pub fn header(&mut self, sec: u32, nanosec: u32, frame: &str) -> &mut Self {
            self.u32(sec).u32(nanosec).string(frame)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::Writer;
    use super::*;

    #[test]
    fn a_pose_stamped_reads_with_its_alignment_padding() {
        let mut w = Writer::new();
        // "base" + NUL is 5 bytes: the first float64 is padded to 8.
        w.header(12, 500, "base");
        for v in [0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0] {
            w.f64(v);
        }
        let p = pose_stamped(&w.0).unwrap();
        assert_eq!(p.header.stamp_ns, 12_000_000_500);
        assert_eq!(p.header.frame_id, "base");
        assert_eq!(p.position, [0.1, 0.2, 0.3]);
        assert_eq!(p.orientation_xyzw, [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn joint_states_and_images_read_their_sequences() {
        let mut w = Writer::new();
        w.header(1, 0, "")
            .u32(2)
            .string("finger1")
            .string("finger2");
        w.u32(2).f64(0.02).f64(0.03).u32(0).u32(0);
        let j = joint_state(&w.0).unwrap();
        assert_eq!(j.name, ["finger1", "finger2"]);
        assert_eq!(j.position, [0.02, 0.03]);

        let mut w = Writer::new();
        w.header(1, 0, "cam").string("png").bytes(&[1, 2, 3]);
        let c = compressed_image(&w.0).unwrap();
        assert_eq!((c.format, c.data), ("png", &[1u8, 2, 3][..]));
    }

    #[test]
    fn lengths_past_the_end_and_other_encodings_are_refused() {
        let mut w = Writer::new();
        w.header(1, 0, "cam").string("png").u32(u32::MAX);
        assert_eq!(
            compressed_image(&w.0).unwrap_err(),
            CdrError::Truncated("data")
        );
        let mut w = Writer::new();
        w.header(1, 0, "").u32(u32::MAX);
        assert_eq!(joint_state(&w.0).unwrap_err(), CdrError::Truncated("name"));
        assert_eq!(
            pose_stamped(&[0, 3, 0, 0]).unwrap_err(),
            CdrError::Encapsulation(3)
        );
        assert_eq!(pose_stamped(&[0, 1]).unwrap_err(), CdrError::NoHeader);
        // A string without its NUL.
        let mut w = Writer::new();
        w.u32(1).u32(0).u32(1);
        w.0.push(b'x');
        assert_eq!(
            pose_stamped(&w.0).unwrap_err(),
            CdrError::BadString("header.frame_id")
        );
    }
}
