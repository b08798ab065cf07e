//! The authors' recording files: NumPy `.npz` archives (a zip of `.npy` arrays, stored or
//! deflated), decoded without numpy.
//!
//! A recording holds `traj` (3×N positions), `ori` (4×N quaternions, w x y z), `grip` (1×N
//! or N) and `img` (N×H×W grayscale frames, `uint8`); the optional `img_feedback_flag`,
//! `spiral_flag` and any other arrays are ignored without being decompressed.
//!
//! The decoder takes untrusted input: it never panics, and it never allocates from a size it
//! has not checked. Each array's size is computed from its `.npy` header with overflow checks
//! and compared with what is left of a budget of decompressed bytes ([`MAX_DECODED_BYTES`] by
//! default) before anything is allocated; the payload must then be exactly that long.
//!
//! `.npy` support: format versions 1, 2 and 3; the header dict with `descr`, `fortran_order`
//! and `shape`; dtypes `f4`, `f8`, `i8`, `u1` and `b1` in either byte order; C and Fortran
//! order. Positions and quaternions must be floating point, `grip` may be any of those dtypes,
//! `img` must be `u1`.
use std::io::{Cursor, Read, Write};

use thiserror::Error;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipArchive, ZipWriter};

/// Default cap on the decompressed bytes of the arrays one archive may make the decoder read.
pub const MAX_DECODED_BYTES: u64 = 1 << 30;

/// Cap on the length of one `.npy` header (numpy itself writes far shorter ones).
const MAX_HEADER_LEN: usize = 64 * 1024;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// One grayscale eye-in-hand camera frame, row-major (`height` rows of `width` pixels).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayFrame {
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width × height` intensities, row after row.
    pub pixels: Vec<u8>,
}

/// A validated recording: N samples (at 20 Hz) of pose, gripper and camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// End-effector positions (x, y, z).
    pub traj: Vec<[f64; 3]>,
    /// End-effector orientations as quaternions (w, x, y, z).
    pub ori: Vec<[f64; 4]>,
    /// Gripper state.
    pub grip: Vec<f64>,
    /// Camera frames, all of one size.
    pub frames: Vec<GrayFrame>,
}

impl Recording {
    /// The number of samples.
    pub fn len(&self) -> usize {
        self.traj.len()
    }

    /// Whether the recording has no samples (a decoded one never has).
    pub fn is_empty(&self) -> bool {
        self.traj.is_empty()
    }
}

/// Why an `.npz` could not be decoded or written.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum NpzError {
    /// The bytes are not a zip archive.
    #[error("not an .npz file (an .npz is a zip archive of .npy arrays): {0}")]
    NotZip(String),
    /// The archive is damaged (bad entry, CRC mismatch, unsupported compression, …).
    #[error("the .npz archive is damaged at '{entry}': {detail}")]
    Corrupt {
        /// The archive entry, e.g. `traj.npy`.
        entry: String,
        /// What went wrong.
        detail: String,
    },
    /// A required array is absent.
    #[error("the .npz has no array '{name}' (it holds: {found}); a recording needs traj, ori, grip and img")]
    MissingArray {
        /// The missing array.
        name: String,
        /// The arrays the archive holds, comma-separated.
        found: String,
    },
    /// An entry does not start with the `.npy` magic, or has an unknown format version.
    #[error("array '{array}' is not an .npy array: {detail}")]
    NotNpy {
        /// The array.
        array: String,
        /// What was found instead.
        detail: String,
    },
    /// The `.npy` header dict cannot be read.
    #[error("array '{array}' has a malformed .npy header: {detail}")]
    BadHeader {
        /// The array.
        array: String,
        /// What is wrong with it.
        detail: String,
    },
    /// A dtype this decoder does not read at all.
    #[error("array '{array}' has dtype '{descr}', which is not supported (f4, f8, i8, u1, b1)")]
    UnsupportedDtype {
        /// The array.
        array: String,
        /// The header's `descr`.
        descr: String,
    },
    /// A supported dtype, but not one this array may have.
    #[error("array '{array}' has dtype '{found}'; expected {expected}")]
    WrongDtype {
        /// The array.
        array: String,
        /// The header's `descr`.
        found: String,
        /// What the array may be.
        expected: &'static str,
    },
    /// An array of the wrong shape.
    #[error("array '{array}' has shape {found:?}; expected {expected}")]
    WrongShape {
        /// The array.
        array: String,
        /// The shape found.
        found: Vec<u64>,
        /// The shape expected.
        expected: &'static str,
    },
    /// The arrays disagree on the number of samples N.
    #[error("the arrays disagree on the number of samples: traj {traj:?}, ori {ori:?}, grip {grip:?}, img {img:?}")]
    LengthMismatch {
        /// Shape of `traj`.
        traj: Vec<u64>,
        /// Shape of `ori`.
        ori: Vec<u64>,
        /// Shape of `grip`.
        grip: Vec<u64>,
        /// Shape of `img`.
        img: Vec<u64>,
    },
    /// The recording has no samples.
    #[error("the recording has no samples (N = 0)")]
    Empty,
    /// Decoding would exceed the cap on decompressed bytes.
    #[error("array '{array}' needs {needed} bytes, over the {left} bytes left of the {limit}-byte cap on decompressed data")]
    TooLarge {
        /// The array.
        array: String,
        /// Bytes the array needs (or `u64::MAX` where the count overflows).
        needed: u64,
        /// Bytes left of the cap.
        left: u64,
        /// The cap.
        limit: u64,
    },
    /// The payload is shorter or longer than the header says.
    #[error("array '{array}' should hold {expected} bytes of data after its header, but {found}")]
    WrongLength {
        /// The array.
        array: String,
        /// Bytes the header promises.
        expected: u64,
        /// What was found.
        found: String,
    },
    /// NaN or infinity in a pose or gripper array.
    #[error("array '{array}' holds a non-finite value at flat index {index}")]
    NonFinite {
        /// The array.
        array: String,
        /// C-order index of the first such value.
        index: usize,
    },
    /// The writer was given inconsistent data.
    #[error("cannot write array '{array}': {detail}")]
    BadInput {
        /// The array.
        array: String,
        /// What is inconsistent.
        detail: String,
    },
}

/// Decodes an `.npz` recording with the default cap of [`MAX_DECODED_BYTES`]; the entry
/// point for fuzzing.
pub fn decode_npz(bytes: &[u8]) -> Result<Recording, NpzError> {
    decode_npz_limited(bytes, MAX_DECODED_BYTES)
}

/// Decodes an `.npz` recording, reading at most `max_decoded_bytes` of decompressed array data.
pub fn decode_npz_limited(bytes: &[u8], max_decoded_bytes: u64) -> Result<Recording, NpzError> {
    let mut archive =
        ZipArchive::new(Cursor::new(bytes)).map_err(|e| NpzError::NotZip(e.to_string()))?;
    let names: Vec<String> = archive.file_names().map(str::to_string).collect();
    let mut budget = Budget {
        left: max_decoded_bytes,
        limit: max_decoded_bytes,
    };
    let mut read = |name: &str| -> Result<Array, NpzError> {
        let entry = format!("{name}.npy");
        if !names.contains(&entry) {
            let mut found: Vec<&str> = names
                .iter()
                .map(|n| n.strip_suffix(".npy").unwrap_or(n))
                .collect();
            found.sort_unstable();
            return Err(NpzError::MissingArray {
                name: name.to_string(),
                found: found.join(", "),
            });
        }
        let corrupt = |e: &dyn std::fmt::Display| NpzError::Corrupt {
            entry: entry.clone(),
            detail: e.to_string(),
        };
        let file = archive.by_name(&entry).map_err(|e| corrupt(&e))?;
        read_npy(name, file, &mut budget)
    };
    let traj = read("traj")?;
    let ori = read("ori")?;
    let grip = read("grip")?;
    let img = read("img")?;
    assemble(traj, ori, grip, img)
}

/// The decoded bytes a file may still take, of the limit per file.
struct Budget {
    left: u64,
    limit: u64,
}

impl Budget {
    /// Takes `needed` bytes for array `name` from what is left, or refuses it: the bytes to
    /// allocate.
    fn take(&mut self, name: &str, needed: u64) -> Result<usize, NpzError> {
        let too_large = |left| NpzError::TooLarge {
            array: name.to_string(),
            needed,
            left,
            limit: self.limit,
        };
        if needed > self.left {
            return Err(too_large(self.left));
        }
        self.left -= needed;
        usize::try_from(needed).map_err(|_| too_large(self.left))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    F4,
    F8,
    I8,
    U1,
    B1,
}

impl Kind {
    fn size(self) -> u64 {
        match self {
            Kind::F4 => 4,
            Kind::F8 | Kind::I8 => 8,
            Kind::U1 | Kind::B1 => 1,
        }
    }
}

#[derive(Debug)]
struct Header {
    descr: String,
    kind: Kind,
    big_endian: bool,
    fortran: bool,
    shape: Vec<u64>,
}

/// A decoded array in C order.
struct Array {
    name: String,
    header: Header,
    data: Vec<u8>,
}

fn read_npy(name: &str, mut r: impl Read, budget: &mut Budget) -> Result<Array, NpzError> {
    let corrupt = |e: std::io::Error| NpzError::Corrupt {
        entry: format!("{name}.npy"),
        detail: e.to_string(),
    };
    let header = read_npy_header(name, &mut r)?;
    let needed = header
        .shape
        .iter()
        .try_fold(header.kind.size(), |acc, &d| acc.checked_mul(d))
        .unwrap_or(u64::MAX);
    let len = budget.take(name, needed)?;
    let mut data = vec![0u8; len];
    let wrong_length = |found: String| NpzError::WrongLength {
        array: name.to_string(),
        expected: needed,
        found,
    };
    if !read_full(&mut r, &mut data).map_err(corrupt)? {
        return Err(wrong_length("the data is cut short".into()));
    }
    // Reading to the end also makes the zip reader check the entry's CRC.
    let mut extra = [0u8; 1];
    if read_full(&mut r, &mut extra).map_err(corrupt)? {
        return Err(wrong_length("more data follows".into()));
    }
    if header.fortran && header.shape.len() > 1 {
        data = fortran_to_c(&data, &header.shape, header.kind.size() as usize);
    }
    Ok(Array {
        name: name.to_string(),
        header,
        data,
    })
}

/// The preamble and header of array `name`'s `.npy` entry: magic, format version, header
/// length (capped) and the header itself.
fn read_npy_header(name: &str, r: &mut impl Read) -> Result<Header, NpzError> {
    let corrupt = |e: std::io::Error| NpzError::Corrupt {
        entry: format!("{name}.npy"),
        detail: e.to_string(),
    };
    let not_npy = |detail: String| NpzError::NotNpy {
        array: name.to_string(),
        detail,
    };
    let mut prefix = [0u8; 8];
    read_full(&mut *r, &mut prefix)
        .map_err(corrupt)?
        .then_some(())
        .ok_or_else(|| not_npy("it is shorter than the 8-byte .npy preamble".into()))?;
    if &prefix[..6] != MAGIC {
        return Err(not_npy(format!(
            "it does not start with the .npy magic (found {:02x?})",
            &prefix[..6]
        )));
    }
    let (major, minor) = (prefix[6], prefix[7]);
    let len_bytes = match major {
        1 => 2,
        2 | 3 => 4,
        _ => {
            return Err(not_npy(format!(
                "unknown .npy format version {major}.{minor}"
            )))
        }
    };
    let mut len_buf = [0u8; 4];
    let short = || not_npy("its header is cut short".into());
    read_full(&mut *r, &mut len_buf[..len_bytes])
        .map_err(corrupt)?
        .then_some(())
        .ok_or_else(short)?;
    let header_len = u32::from_le_bytes(len_buf) as usize;
    if header_len > MAX_HEADER_LEN {
        return Err(NpzError::BadHeader {
            array: name.to_string(),
            detail: format!("header of {header_len} bytes, over the {MAX_HEADER_LEN}-byte cap"),
        });
    }
    let mut header_bytes = vec![0u8; header_len];
    read_full(&mut *r, &mut header_bytes)
        .map_err(corrupt)?
        .then_some(())
        .ok_or_else(short)?;
    parse_header(name, &header_bytes, major)
}

/// Fills `buf` completely; `Ok(false)` when the reader ends first.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<bool> {
    let mut filled = 0;
    while filled < buf.len() {
        match r.read(&mut buf[filled..]) {
            Ok(0) => return Ok(false),
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(true)
}

/// Reorders Fortran-order elements (first index fastest) into C order (last index fastest).
/// The caller has checked that `data.len()` is the product of `shape` times `item`.
fn fortran_to_c(data: &[u8], shape: &[u64], item: usize) -> Vec<u8> {
    let dims: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
    // Fortran strides, in elements.
    let mut fstride = vec![1usize; dims.len()];
    for i in 1..dims.len() {
        fstride[i] = fstride[i - 1] * dims[i - 1];
    }
    let mut out = Vec::with_capacity(data.len());
    let mut idx = vec![0usize; dims.len()];
    let count = data.len() / item.max(1);
    for _ in 0..count {
        let src: usize = idx.iter().zip(&fstride).map(|(i, s)| i * s).sum();
        out.extend_from_slice(&data[src * item..(src + 1) * item]);
        // Advance the C-order multi-index.
        for k in (0..dims.len()).rev() {
            idx[k] += 1;
            if idx[k] < dims[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

fn parse_header(name: &str, bytes: &[u8], major: u8) -> Result<Header, NpzError> {
    let bad = |detail: String| NpzError::BadHeader {
        array: name.to_string(),
        detail,
    };
    // Versions 1 and 2 are latin-1, version 3 is UTF-8; only ASCII matters for the keys.
    let text: String = if major == 3 {
        std::str::from_utf8(bytes)
            .map_err(|_| bad("version 3 header is not UTF-8".into()))?
            .to_string()
    } else {
        bytes.iter().map(|&b| char::from(b)).collect()
    };
    let mut p = Lit {
        chars: text.chars().collect(),
        at: 0,
    };
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    p.expect('{').map_err(&bad)?;
    loop {
        p.skip_ws();
        if p.eat('}') {
            break;
        }
        let key = p.string().map_err(&bad)?;
        p.skip_ws();
        p.expect(':').map_err(&bad)?;
        p.skip_ws();
        match key.as_str() {
            "descr" => descr = Some(p.string().map_err(&bad)?),
            "fortran_order" => fortran = Some(p.boolean().map_err(&bad)?),
            "shape" => shape = Some(p.tuple().map_err(&bad)?),
            other => return Err(bad(format!("unexpected key '{other}'"))),
        }
        p.skip_ws();
        if !p.eat(',') {
            p.skip_ws();
            p.expect('}').map_err(&bad)?;
            break;
        }
    }
    p.skip_ws();
    if p.at != p.chars.len() {
        return Err(bad("text after the header dict".into()));
    }
    let descr = descr.ok_or_else(|| bad("no 'descr' key".into()))?;
    let fortran = fortran.ok_or_else(|| bad("no 'fortran_order' key".into()))?;
    let shape = shape.ok_or_else(|| bad("no 'shape' key".into()))?;
    let unsupported = || NpzError::UnsupportedDtype {
        array: name.to_string(),
        descr: descr.clone(),
    };
    let (order, code) = match descr.chars().next() {
        Some(c @ ('<' | '>' | '|' | '=')) => (c, &descr[1..]),
        _ => ('=', descr.as_str()),
    };
    let kind = match code {
        "f4" => Kind::F4,
        "f8" => Kind::F8,
        "i8" => Kind::I8,
        "u1" => Kind::U1,
        "b1" => Kind::B1,
        _ => return Err(unsupported()),
    };
    let big_endian = order == '>' && kind.size() > 1;
    Ok(Header {
        descr,
        kind,
        big_endian,
        fortran,
        shape,
    })
}

/// A reader of the Python literals numpy writes in `.npy` headers.
struct Lit {
    chars: Vec<char>,
    at: usize,
}

impl Lit {
    fn skip_ws(&mut self) {
        while self.chars.get(self.at).is_some_and(|c| c.is_whitespace()) {
            self.at += 1;
        }
    }

    fn eat(&mut self, c: char) -> bool {
        if self.chars.get(self.at) == Some(&c) {
            self.at += 1;
            true
        } else {
            false
        }
    }

    fn expect(&mut self, c: char) -> Result<(), String> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!("expected '{c}' at character {}", self.at))
        }
    }

    fn string(&mut self) -> Result<String, String> {
        let quote = match self.chars.get(self.at) {
            Some(&q @ ('\'' | '"')) => q,
            _ => return Err(format!("expected a quoted string at character {}", self.at)),
        };
        self.at += 1;
        let start = self.at;
        while let Some(&c) = self.chars.get(self.at) {
            if c == quote {
                let s = self.chars[start..self.at].iter().collect();
                self.at += 1;
                return Ok(s);
            }
            if c == '\\' {
                return Err("escapes in strings are not supported".into());
            }
            self.at += 1;
        }
        Err("unterminated string".into())
    }

    fn word(&mut self) -> String {
        let start = self.at;
        while self
            .chars
            .get(self.at)
            .is_some_and(|c| c.is_ascii_alphanumeric())
        {
            self.at += 1;
        }
        self.chars[start..self.at].iter().collect()
    }

    fn boolean(&mut self) -> Result<bool, String> {
        match self.word().as_str() {
            "True" => Ok(true),
            "False" => Ok(false),
            w => Err(format!("expected True or False, found '{w}'")),
        }
    }

    fn tuple(&mut self) -> Result<Vec<u64>, String> {
        self.expect('(')?;
        let mut dims = Vec::new();
        loop {
            self.skip_ws();
            if self.eat(')') {
                return Ok(dims);
            }
            if dims.len() >= 32 {
                return Err("more than 32 dimensions".into());
            }
            let w = self.word();
            let digits = w.strip_suffix('L').unwrap_or(&w);
            let d = digits
                .parse::<u64>()
                .ok()
                .filter(|_| digits.bytes().all(|b| b.is_ascii_digit()))
                .ok_or_else(|| format!("expected a dimension, found '{w}'"))?;
            dims.push(d);
            self.skip_ws();
            if !self.eat(',') {
                self.skip_ws();
                self.expect(')')?;
                return Ok(dims);
            }
        }
    }
}

impl Array {
    /// The values as f64 in C order; `floats_only` restricts the dtype to f4/f8.
    fn to_f64(&self, floats_only: bool) -> Result<Vec<f64>, NpzError> {
        let h = &self.header;
        let expected = if floats_only {
            "floating point (f4 or f8)"
        } else {
            "numeric (f4, f8, i8, u1 or b1)"
        };
        if floats_only && !matches!(h.kind, Kind::F4 | Kind::F8) {
            return Err(NpzError::WrongDtype {
                array: self.name.clone(),
                found: h.descr.clone(),
                expected,
            });
        }
        let be = h.big_endian;
        let values: Vec<f64> = match h.kind {
            Kind::F4 => self
                .data
                .chunks_exact(4)
                .map(|c| {
                    let b = [c[0], c[1], c[2], c[3]];
                    f64::from(if be {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    })
                })
                .collect(),
            Kind::F8 | Kind::I8 => self
                .data
                .chunks_exact(8)
                .map(|c| {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(c);
                    match (h.kind, be) {
                        (Kind::F8, false) => f64::from_le_bytes(b),
                        (Kind::F8, true) => f64::from_be_bytes(b),
                        (_, false) => i64::from_le_bytes(b) as f64,
                        (_, true) => i64::from_be_bytes(b) as f64,
                    }
                })
                .collect(),
            Kind::U1 | Kind::B1 => self.data.iter().map(|&b| f64::from(b)).collect(),
        };
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(NpzError::NonFinite {
                array: self.name.clone(),
                index,
            });
        }
        Ok(values)
    }

    fn shape_error(&self, expected: &'static str) -> NpzError {
        NpzError::WrongShape {
            array: self.name.clone(),
            found: self.header.shape.clone(),
            expected,
        }
    }
}

fn assemble(traj: Array, ori: Array, grip: Array, img: Array) -> Result<Recording, NpzError> {
    let n_traj = match traj.header.shape[..] {
        [3, n] => n,
        _ => return Err(traj.shape_error("(3, N)")),
    };
    let n_ori = match ori.header.shape[..] {
        [4, n] => n,
        _ => return Err(ori.shape_error("(4, N)")),
    };
    let n_grip = match grip.header.shape[..] {
        [1, n] | [n] => n,
        _ => return Err(grip.shape_error("(1, N) or (N,)")),
    };
    let (n_img, height, width) = match img.header.shape[..] {
        [n, h, w] if h > 0 && w > 0 => (n, h, w),
        _ => return Err(img.shape_error("(N, H, W) with H, W > 0")),
    };
    if !(n_traj == n_ori && n_ori == n_grip && n_grip == n_img) {
        return Err(NpzError::LengthMismatch {
            traj: traj.header.shape.clone(),
            ori: ori.header.shape.clone(),
            grip: grip.header.shape.clone(),
            img: img.header.shape.clone(),
        });
    }
    if n_traj == 0 {
        return Err(NpzError::Empty);
    }
    if img.header.kind != Kind::U1 {
        return Err(NpzError::WrongDtype {
            array: img.name.clone(),
            found: img.header.descr.clone(),
            expected: "u1 (8-bit grayscale)",
        });
    }
    let too_big =
        |d: u64| u32::try_from(d).map_err(|_| img.shape_error("(N, H, W) with H, W < 2^32"));
    let (height32, width32) = (too_big(height)?, too_big(width)?);

    // The sizes below were all checked against the byte budget, so they fit in usize.
    let n = n_traj as usize;
    let t = traj.to_f64(true)?;
    let o = ori.to_f64(true)?;
    let g = grip.to_f64(false)?;
    let traj = (0..n).map(|i| [t[i], t[n + i], t[2 * n + i]]).collect();
    let ori = (0..n)
        .map(|i| [o[i], o[n + i], o[2 * n + i], o[3 * n + i]])
        .collect();
    let frame_len = (height * width) as usize;
    let frames = img
        .data
        .chunks_exact(frame_len)
        .map(|px| GrayFrame {
            width: width32,
            height: height32,
            pixels: px.to_vec(),
        })
        .collect();
    Ok(Recording {
        traj,
        ori,
        grip: g,
        frames,
    })
}

/// Whether [`NpzWriter`] stores or deflates its arrays (numpy's `savez` / `savez_compressed`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// Stored, uncompressed.
    Stored,
    /// Deflated.
    Deflated,
}

/// Writes `.npz` archives of `.npy` (format 1.0, little-endian, C-order) arrays.
pub struct NpzWriter {
    zip: ZipWriter<Cursor<Vec<u8>>>,
    options: SimpleFileOptions,
}

impl NpzWriter {
    /// An empty archive.
    pub fn new(compression: Compression) -> Self {
        let method = match compression {
            Compression::Stored => CompressionMethod::Stored,
            Compression::Deflated => CompressionMethod::Deflated,
        };
        NpzWriter {
            zip: ZipWriter::new(Cursor::new(Vec::new())),
            options: SimpleFileOptions::default().compression_method(method),
        }
    }

    /// Adds array `name` (stored as `name.npy`) of dtype `<f8`.
    pub fn add_f64(&mut self, name: &str, shape: &[u64], data: &[f64]) -> Result<(), NpzError> {
        let payload: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.add_raw(name, "<f8", false, shape, &payload)
    }

    /// Adds array `name` of dtype `|u1`.
    pub fn add_u8(&mut self, name: &str, shape: &[u64], data: &[u8]) -> Result<(), NpzError> {
        self.add_raw(name, "|u1", false, shape, data)
    }

    /// Adds an array given as a dtype `descr` (e.g. `<f4`), order, shape (at most 32
    /// dimensions) and raw payload bytes, which must be as long as the shape and dtype say
    /// (for a dtype this module reads; others are written as given).
    pub fn add_raw(
        &mut self,
        name: &str,
        descr: &str,
        fortran_order: bool,
        shape: &[u64],
        payload: &[u8],
    ) -> Result<(), NpzError> {
        let bad = |detail: String| NpzError::BadInput {
            array: name.to_string(),
            detail,
        };
        if shape.len() > 32 {
            return Err(bad(format!("{} dimensions; at most 32", shape.len())));
        }
        if descr.len() > 64 || !descr.bytes().all(|b| b.is_ascii_graphic() && b != b'\'') {
            return Err(bad(format!("dtype {descr:?} is not a short numpy descr")));
        }
        if let Ok(h) = parse_header(name, header_dict(descr, fortran_order, shape).as_bytes(), 1) {
            let needed = shape
                .iter()
                .try_fold(h.kind.size(), |acc, &d| acc.checked_mul(d));
            if needed != Some(payload.len() as u64) {
                return Err(bad(format!(
                    "shape {shape:?} of '{descr}' needs {needed:?} bytes, got {}",
                    payload.len()
                )));
            }
        }
        let mut bytes = npy_header(descr, fortran_order, shape);
        bytes.extend_from_slice(payload);
        self.zip
            .start_file(format!("{name}.npy"), self.options)
            .map_err(|e| bad(e.to_string()))?;
        self.zip.write_all(&bytes).map_err(|e| bad(e.to_string()))
    }

    /// The finished archive.
    pub fn finish(self) -> Result<Vec<u8>, NpzError> {
        self.zip
            .finish()
            .map(Cursor::into_inner)
            .map_err(|e| NpzError::BadInput {
                array: String::new(),
                detail: e.to_string(),
            })
    }
}

fn header_dict(descr: &str, fortran_order: bool, shape: &[u64]) -> String {
    let dims = match shape {
        [d] => format!("({d},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let order = if fortran_order { "True" } else { "False" };
    format!("{{'descr': '{descr}', 'fortran_order': {order}, 'shape': {dims}, }}")
}

/// A version 1.0 `.npy` preamble and header, padded with spaces and a newline to a multiple of
/// 64 bytes as numpy writes it.
fn npy_header(descr: &str, fortran_order: bool, shape: &[u64]) -> Vec<u8> {
    let mut dict = header_dict(descr, fortran_order, shape);
    let unpadded = MAGIC.len() + 4 + dict.len() + 1;
    dict.extend(std::iter::repeat_n(' ', (64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    // At most 32 dimensions and a short descr keep the header far below v1's 65535 bytes.
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Encodes a recording as an `.npz` with `traj` (3, N), `ori` (4, N), `grip` (1, N) as `<f8`
/// and `img` (N, H, W) as `|u1`, the layout of the authors' files.
pub fn encode_npz(rec: &Recording, compression: Compression) -> Result<Vec<u8>, NpzError> {
    let n = rec.traj.len();
    let n64 = n as u64;
    let bad = |array: &str, detail: String| NpzError::BadInput {
        array: array.to_string(),
        detail,
    };
    if rec.ori.len() != n || rec.grip.len() != n || rec.frames.len() != n {
        return Err(bad(
            "recording",
            format!(
                "traj {}, ori {}, grip {} and frames {} samples differ",
                n,
                rec.ori.len(),
                rec.grip.len(),
                rec.frames.len()
            ),
        ));
    }
    let (w, h) = rec.frames.first().map_or((0, 0), |f| (f.width, f.height));
    let mut pixels = Vec::with_capacity(n * w as usize * h as usize);
    for (i, f) in rec.frames.iter().enumerate() {
        if (f.width, f.height) != (w, h) || f.pixels.len() as u64 != u64::from(w) * u64::from(h) {
            return Err(bad(
                "img",
                format!(
                    "frame {i} is {}×{} with {} pixels; frame 0 is {w}×{h}",
                    f.width,
                    f.height,
                    f.pixels.len()
                ),
            ));
        }
        pixels.extend_from_slice(&f.pixels);
    }
    let traj: Vec<f64> = (0..3)
        .flat_map(|k| rec.traj.iter().map(move |p| p[k]))
        .collect();
    let ori: Vec<f64> = (0..4)
        .flat_map(|k| rec.ori.iter().map(move |q| q[k]))
        .collect();
    let mut wr = NpzWriter::new(compression);
    wr.add_f64("traj", &[3, n64], &traj)?;
    wr.add_f64("ori", &[4, n64], &ori)?;
    wr.add_f64("grip", &[1, n64], &rec.grip)?;
    wr.add_u8("img", &[n64, u64::from(h), u64::from(w)], &pixels)?;
    wr.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A recording of `n` samples with `w`×`h` frames and distinct values everywhere.
    pub(crate) fn sample(n: usize, w: u32, h: u32) -> Recording {
        Recording {
            traj: (0..n)
                .map(|i| [i as f64, 0.5 + i as f64, -(i as f64)])
                .collect(),
            ori: (0..n).map(|i| [1.0, 0.0, 0.1 * i as f64, -0.2]).collect(),
            grip: (0..n).map(|i| (i % 2) as f64).collect(),
            frames: (0..n)
                .map(|i| GrayFrame {
                    width: w,
                    height: h,
                    pixels: (0..w * h).map(|p| (p as usize * 7 + i) as u8).collect(),
                })
                .collect(),
        }
    }

    #[test]
    fn round_trips_stored_and_deflated() {
        let rec = sample(5, 8, 6);
        for c in [Compression::Stored, Compression::Deflated] {
            let bytes = encode_npz(&rec, c).unwrap();
            assert_eq!(decode_npz(&bytes).unwrap(), rec);
        }
    }

    #[test]
    fn header_is_padded_like_numpy() {
        let h = npy_header("<f8", false, &[3, 5]);
        assert_eq!(h.len() % 64, 0);
        assert_eq!(h.last(), Some(&b'\n'));
        assert_eq!(parse_header("x", &h[10..], 1).unwrap().shape, vec![3, 5]);
    }

    type Spec<'a> = (&'a str, &'a str, bool, &'a [u64], Vec<u8>);

    /// An archive of the given arrays, each as (name, descr, fortran, shape, payload).
    fn archive(arrays: &[Spec<'_>]) -> Vec<u8> {
        let mut w = NpzWriter::new(Compression::Stored);
        for (name, descr, fortran, shape, payload) in arrays {
            w.add_raw(name, descr, *fortran, shape, payload).unwrap();
        }
        w.finish().unwrap()
    }

    /// Like [`archive`], deflated, and without checking payload lengths against shapes.
    fn unchecked_archive(arrays: &[Spec<'_>]) -> Vec<u8> {
        let mut w = NpzWriter::new(Compression::Deflated);
        for (name, descr, fortran, shape, payload) in arrays {
            let mut bytes = npy_header(descr, *fortran, shape);
            bytes.extend_from_slice(payload);
            w.zip.start_file(format!("{name}.npy"), w.options).unwrap();
            w.zip.write_all(&bytes).unwrap();
        }
        w.finish().unwrap()
    }

    fn f8(values: &[f64]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    /// A valid 2-sample recording's arrays, to be altered by a test.
    fn arrays() -> Vec<Spec<'static>> {
        vec![
            ("traj", "<f8", false, &[3, 2], f8(&[1., 2., 3., 4., 5., 6.])),
            (
                "ori",
                "<f8",
                false,
                &[4, 2],
                f8(&[1., 1., 0., 0., 0., 0., 0., 0.]),
            ),
            ("grip", "<f8", false, &[2], f8(&[0., 1.])),
            ("img", "|u1", false, &[2, 1, 2], vec![1, 2, 3, 4]),
            ("spiral_flag", "|b1", false, &[2], vec![0, 1]),
        ]
    }

    #[test]
    fn reads_other_dtypes_byte_orders_and_fortran_order() {
        let mut a = arrays();
        // traj as big-endian f4 in Fortran order: element (r, c) at c*3 + r.
        let t: Vec<u8> = [1f32, 2., 3., 4., 5., 6.]
            .iter()
            .flat_map(|v| v.to_be_bytes())
            .collect();
        a[0] = ("traj", ">f4", true, &[3, 2], t);
        a[2] = ("grip", "|b1", false, &[1, 2], vec![0, 1]);
        // img in Fortran order: shape (2, 1, 2), element (n, 0, w) at n + 2*w.
        a[3] = ("img", "|u1", true, &[2, 1, 2], vec![1, 3, 2, 4]);
        a.push(("img_feedback_flag", "<i8", false, &[2], vec![0; 16]));
        let rec = decode_npz(&archive(&a)).unwrap();
        assert_eq!(rec.traj, vec![[1., 2., 3.], [4., 5., 6.]]);
        assert_eq!(rec.grip, vec![0., 1.]);
        assert_eq!(rec.frames[0].pixels, vec![1, 2]);
        assert_eq!(rec.frames[1].pixels, vec![3, 4]);
        assert_eq!((rec.frames[0].width, rec.frames[0].height), (2, 1));
    }

    #[test]
    fn missing_array_is_named() {
        let mut a = arrays();
        a.remove(1);
        let err = decode_npz(&archive(&a)).unwrap_err();
        assert_eq!(
            err,
            NpzError::MissingArray {
                name: "ori".into(),
                found: "grip, img, spiral_flag, traj".into()
            }
        );
        assert!(err.to_string().contains("no array 'ori'"));
    }

    #[test]
    fn wrong_shapes_say_what_was_found() {
        let mut a = arrays();
        a[0] = ("traj", "<f8", false, &[2, 3], f8(&[0.; 6]));
        assert_eq!(
            decode_npz(&archive(&a)).unwrap_err(),
            NpzError::WrongShape {
                array: "traj".into(),
                found: vec![2, 3],
                expected: "(3, N)"
            }
        );
        let mut a = arrays();
        a[3] = ("img", "|u1", false, &[4], vec![0; 4]);
        assert!(matches!(
            decode_npz(&archive(&a)).unwrap_err(),
            NpzError::WrongShape { array, .. } if array == "img"
        ));
        let mut a = arrays();
        a[2] = ("grip", "<f8", false, &[3], f8(&[0.; 3]));
        let err = decode_npz(&archive(&a)).unwrap_err();
        assert!(matches!(err, NpzError::LengthMismatch { ref grip, .. } if grip == &vec![3]));
        assert!(err.to_string().contains("grip [3]"));
    }

    #[test]
    fn empty_recording_is_rejected() {
        let a: Vec<Spec<'_>> = vec![
            ("traj", "<f8", false, &[3, 0], vec![]),
            ("ori", "<f8", false, &[4, 0], vec![]),
            ("grip", "<f8", false, &[1, 0], vec![]),
            ("img", "|u1", false, &[0, 6, 8], vec![]),
        ];
        assert_eq!(decode_npz(&archive(&a)).unwrap_err(), NpzError::Empty);
    }

    #[test]
    fn wrong_and_unsupported_dtypes() {
        let mut a = arrays();
        a[3] = ("img", "<f8", false, &[2, 1, 2], f8(&[0.; 4]));
        assert!(matches!(
            decode_npz(&archive(&a)).unwrap_err(),
            NpzError::WrongDtype { array, .. } if array == "img"
        ));
        let mut a = arrays();
        a[0] = ("traj", "<i8", false, &[3, 2], vec![0; 48]);
        assert!(matches!(
            decode_npz(&archive(&a)).unwrap_err(),
            NpzError::WrongDtype { array, .. } if array == "traj"
        ));
        let mut a = arrays();
        a[1] = ("ori", "<c16", false, &[4, 2], vec![0; 128]);
        assert_eq!(
            decode_npz(&archive(&a)).unwrap_err(),
            NpzError::UnsupportedDtype {
                array: "ori".into(),
                descr: "<c16".into()
            }
        );
    }

    #[test]
    fn non_finite_values_are_rejected() {
        for bad in [f64::NAN, f64::INFINITY] {
            let mut a = arrays();
            a[1] = (
                "ori",
                "<f8",
                false,
                &[4, 2],
                f8(&[1., 1., 0., bad, 0., 0., 0., 0.]),
            );
            assert_eq!(
                decode_npz(&archive(&a)).unwrap_err(),
                NpzError::NonFinite {
                    array: "ori".into(),
                    index: 3
                }
            );
        }
    }

    #[test]
    fn not_a_zip_and_truncated_zip() {
        assert!(matches!(decode_npz(b"hello"), Err(NpzError::NotZip(_))));
        assert!(matches!(decode_npz(&[]), Err(NpzError::NotZip(_))));
        let bytes = archive(&arrays());
        for cut in [bytes.len() / 2, bytes.len() - 1, 30] {
            let err = decode_npz(&bytes[..cut]).unwrap_err();
            assert!(matches!(err, NpzError::NotZip(_)), "cut {cut}: {err}");
        }
    }

    #[test]
    fn corrupted_payload_fails_the_crc() {
        let mut bytes = archive(&arrays());
        // Flip a byte inside traj's data (just after its 128-byte .npy header).
        let at = bytes.windows(6).position(|w| w == MAGIC).unwrap() + 128 + 3;
        bytes[at] ^= 0xff;
        assert!(matches!(
            decode_npz(&bytes).unwrap_err(),
            NpzError::Corrupt { entry, .. } if entry == "traj.npy"
        ));
    }

    #[test]
    fn huge_header_shape_is_refused_before_allocating() {
        for shape in [
            &[1u64 << 40, 1 << 20, 1 << 20][..],
            &[u64::MAX, u64::MAX, 2],
        ] {
            let mut a = arrays();
            a[3] = ("img", "|u1", false, shape, vec![]);
            assert!(matches!(
                decode_npz(&unchecked_archive(&a)).unwrap_err(),
                NpzError::TooLarge { array, .. } if array == "img"
            ));
        }
        // The cap is on the total: traj (48 bytes) + ori (64) fit in 112, grip does not.
        assert!(matches!(
            decode_npz_limited(&archive(&arrays()), 112).unwrap_err(),
            NpzError::TooLarge { array, left: 0, .. } if array == "grip"
        ));
    }

    #[test]
    fn payload_of_the_wrong_length() {
        let mut a = arrays();
        a[0].4.truncate(40);
        // add_raw refuses to write it.
        assert!(matches!(
            decode_npz(&unchecked_archive(&a)).unwrap_err(),
            NpzError::WrongLength { array, expected: 48, .. } if array == "traj"
        ));
        let mut a = arrays();
        a[0].4.push(0);
        let mut w = NpzWriter::new(Compression::Stored);
        assert!(matches!(
            w.add_raw(a[0].0, a[0].1, a[0].2, a[0].3, &a[0].4),
            Err(NpzError::BadInput { .. })
        ));
    }

    fn raw_entry(npy: &[u8]) -> Vec<u8> {
        let mut w = NpzWriter::new(Compression::Stored);
        w.zip.start_file("traj.npy", w.options).unwrap();
        w.zip.write_all(npy).unwrap();
        w.finish().unwrap()
    }

    #[test]
    fn malformed_npy_headers() {
        let cases: [(&[u8], &str); 6] = [
            (b"PK not npy", "magic"),
            (b"\x93NUMPY\x07\x00", "version"),
            (b"\x93NUMPY\x01\x00\x05\x00{'de", "cut short"),
            (b"\x93NUMPY\x01\x00\x02\x00{}", "no 'descr'"),
            (b"\x93NUMPY\x01\x00\x04\x00{'a'", "expected ':'"),
            (b"\x93NUMPY\x02\x00\xff\xff\xff\xff", "cap"),
        ];
        for (npy, needle) in cases {
            let err = decode_npz(&raw_entry(npy)).unwrap_err();
            assert!(
                matches!(err, NpzError::NotNpy { .. } | NpzError::BadHeader { .. }),
                "{err}"
            );
            assert!(err.to_string().contains(needle), "{err} lacks {needle}");
        }
        let h = b"{'descr': '<f8', 'fortran_order': False, 'shape': (3, -2), }";
        let mut npy = b"\x93NUMPY\x03\x00".to_vec();
        npy.extend_from_slice(&(h.len() as u32).to_le_bytes());
        npy.extend_from_slice(h);
        assert!(matches!(
            decode_npz(&raw_entry(&npy)).unwrap_err(),
            NpzError::BadHeader { detail, .. } if detail.contains("expected a dimension")
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn damaged_archives_never_panic(
            seed in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
            cut in any::<prop::sample::Index>(),
            deflate in any::<bool>(),
        ) {
            let c = if deflate { Compression::Deflated } else { Compression::Stored };
            let mut bytes = encode_npz(&sample(3, 4, 2), c).unwrap();
            for (i, b) in &seed {
                let at = i.index(bytes.len());
                bytes[at] = *b;
            }
            let _ = decode_npz(&bytes);
            let _ = decode_npz(&bytes[..cut.index(bytes.len())]);
        }
    }
}
