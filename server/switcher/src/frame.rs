//! Eye-in-hand frames at the boundary: every frame that enters the system is an encoded PNG
//! or JPEG of a sane size whose pixels decode. The limits here — sides, decoded pixels,
//! encoded bytes — are the only ones: the Switcher's preprocessing decodes under them too, so
//! a frame the boundary accepted always embeds, and a small file that claims (or inflates
//! to) a huge image is refused before it costs memory or time.

use std::io::Cursor;

/// Smallest side accepted, in pixels: below it a ViT patch grid has nothing to see.
pub const MIN_SIDE: u32 = 16;
/// Largest side accepted, in pixels.
pub const MAX_SIDE: u32 = 2048;
/// Most decoded pixels accepted: a 3-megapixel camera (2048 × 1536); eye-in-hand cameras
/// stream far less, and the Switcher sees 224 × 224.
pub const MAX_PIXELS: u64 = 2048 * 1536;
/// Largest encoded frame accepted, in bytes.
pub const MAX_FRAME_BYTES: usize = 8 << 20;

/// The encoding of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameFormat {
    /// PNG.
    Png,
    /// JPEG.
    Jpeg,
}

/// What a frame's header says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameInfo {
    /// The encoding.
    pub format: FrameFormat,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// A frame refused at the boundary.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FrameError {
    /// Not PNG or JPEG.
    #[error("the frame is not a PNG or JPEG image; encode eye-in-hand frames as one of those")]
    Format,
    /// The header does not parse.
    #[error("the frame's {0:?} header is unreadable: {1}")]
    Header(FrameFormat, String),
    /// Too small or too large.
    #[error("the frame is {width}×{height}; each side must be {MIN_SIDE}..={MAX_SIDE} pixels (224×224 is what the Switcher uses)")]
    Size {
        /// Width found.
        width: u32,
        /// Height found.
        height: u32,
    },
    /// Too many pixels.
    #[error("the frame is {width}×{height}, over the limit of {MAX_PIXELS} pixels (224×224 is what the Switcher uses)")]
    TooManyPixels {
        /// Width found.
        width: u32,
        /// Height found.
        height: u32,
    },
    /// Too many bytes.
    #[error("the encoded frame is {0} bytes, over the limit of {MAX_FRAME_BYTES}")]
    TooLarge(usize),
    /// The header reads, the pixels do not.
    #[error("the frame's {0:?} pixels do not decode ({1}): send whole, uncorrupted images")]
    Pixels(FrameFormat, String),
}

/// Whether a `width` × `height` image is within [`MAX_PIXELS`].
pub fn within_pixels(width: u32, height: u32) -> bool {
    u64::from(width) * u64::from(height) <= MAX_PIXELS
}

/// Decoder limits for a frame of the size its header gave: a header that lies cannot make
/// the decoder allocate more than that image needs.
pub fn decode_limits(width: u32, height: u32) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(u64::from(width) * u64::from(height) * 8 + (1 << 20));
    limits
}

/// Checks an encoded frame: format and size from its header, then every pixel decodes.
pub fn check_frame(bytes: &[u8]) -> Result<FrameInfo, FrameError> {
    let info = check_header(bytes)?;
    let mut reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|_| FrameError::Format)?;
    reader.limits(decode_limits(info.width, info.height));
    reader
        .decode()
        .map_err(|e| FrameError::Pixels(info.format, e.to_string()))?;
    Ok(info)
}

/// Checks an encoded frame's format and size from its header alone.
pub fn check_header(bytes: &[u8]) -> Result<FrameInfo, FrameError> {
    if bytes.len() > MAX_FRAME_BYTES {
        return Err(FrameError::TooLarge(bytes.len()));
    }
    let reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|_| FrameError::Format)?;
    let format = match reader.format() {
        Some(image::ImageFormat::Png) => FrameFormat::Png,
        Some(image::ImageFormat::Jpeg) => FrameFormat::Jpeg,
        _ => return Err(FrameError::Format),
    };
    let (width, height) = reader
        .into_dimensions()
        .map_err(|e| FrameError::Header(format, e.to_string()))?;
    if !(MIN_SIDE..=MAX_SIDE).contains(&width) || !(MIN_SIDE..=MAX_SIDE).contains(&height) {
        return Err(FrameError::Size { width, height });
    }
    if !within_pixels(width, height) {
        return Err(FrameError::TooManyPixels { width, height });
    }
    Ok(FrameInfo {
        format,
        width,
        height,
    })
}

/// Encodes an 8-bit grayscale or RGB image as PNG (test fixtures, importers, the simulator).
pub fn encode_png(
    width: u32,
    height: u32,
    channels: u8,
    pixels: &[u8],
) -> Result<Vec<u8>, image::ImageError> {
    let color = if channels == 1 {
        image::ExtendedColorType::L8
    } else {
        image::ExtendedColorType::Rgb8
    };
    let mut out = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut out),
        pixels,
        width,
        height,
        color,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_png_and_jpeg_and_names_what_is_wrong() {
        let png = encode_png(224, 224, 3, &vec![128; 224 * 224 * 3]).unwrap();
        assert_eq!(
            check_frame(&png).unwrap(),
            FrameInfo {
                format: FrameFormat::Png,
                width: 224,
                height: 224
            }
        );
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
            .encode(&vec![50u8; 32 * 40], 32, 40, image::ExtendedColorType::L8)
            .unwrap();
        assert_eq!(check_frame(&jpeg).unwrap().format, FrameFormat::Jpeg);
        assert_eq!(check_frame(b"GIF89a....").unwrap_err(), FrameError::Format);
        assert_eq!(check_frame(b"").unwrap_err(), FrameError::Format);
        let tiny = encode_png(8, 8, 1, &[0; 64]).unwrap();
        assert_eq!(
            check_frame(&tiny).unwrap_err(),
            FrameError::Size {
                width: 8,
                height: 8
            }
        );
        assert!(matches!(
            check_frame(&png[..20]),
            Err(FrameError::Header(FrameFormat::Png, _))
        ));
    }

    #[test]
    fn a_frame_whose_pixels_do_not_decode_is_refused() {
        let png = encode_png(64, 64, 3, &vec![90; 64 * 64 * 3]).unwrap();
        // The header (and IHDR) intact, the image data cut short.
        let cut = &png[..png.len() - 30];
        assert!(check_header(cut).is_ok());
        assert!(matches!(
            check_frame(cut),
            Err(FrameError::Pixels(FrameFormat::Png, _))
        ));
        // (JPEG's decoder fills a truncated scan in, so a cut JPEG decodes: it embeds too.)
    }

    #[test]
    fn a_small_file_of_a_huge_image_is_refused_from_its_header() {
        // A 2048 × 2048 gray PNG of zeros compresses to a few kB; it claims 4.2 Mpx.
        let bomb = encode_png(2048, 2048, 1, &vec![0; 2048 * 2048]).unwrap();
        assert!(bomb.len() < 100_000, "{} bytes", bomb.len());
        assert_eq!(
            check_frame(&bomb).unwrap_err(),
            FrameError::TooManyPixels {
                width: 2048,
                height: 2048
            }
        );
        let wide = encode_png(4096, 16, 1, &vec![0; 4096 * 16]).unwrap();
        assert!(matches!(check_frame(&wide), Err(FrameError::Size { .. })));
    }
}
