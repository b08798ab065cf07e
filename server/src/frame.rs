//! Eye-in-hand frames at the boundary: every frame that enters the system is an encoded PNG
//! or JPEG of a sane size. Only the header is read here; decoding happens where pixels are
//! needed (the Switcher's preprocessing).

use std::io::Cursor;

/// Smallest side accepted, in pixels: below it a ViT patch grid has nothing to see.
pub const MIN_SIDE: u32 = 16;
/// Largest side accepted, in pixels.
pub const MAX_SIDE: u32 = 4096;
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
    /// Too many bytes.
    #[error("the encoded frame is {0} bytes, over the limit of {MAX_FRAME_BYTES}")]
    TooLarge(usize),
}

/// Checks an encoded frame's format and size from its header.
pub fn check_frame(bytes: &[u8]) -> Result<FrameInfo, FrameError> {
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
}
