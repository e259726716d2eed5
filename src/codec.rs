//! Image codecs, in one place: decoding of a recording's images (PNG, JPEG, raw RGB)
//! with size limits checked before any pixel is decompressed, and the PNG and JPEG
//! encoders of the recording writers, the log sinks and the renderer.

use std::fmt;
use std::io::Cursor;

use image::{ImageFormat, ImageReader, RgbImage};

/// Why one image (or one frame) cannot be used: a short human reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameIssue(pub String);

impl FrameIssue {
    /// An issue from its text.
    pub fn new(reason: impl Into<String>) -> Self {
        FrameIssue(reason.into())
    }
}

impl fmt::Display for FrameIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for FrameIssue {}

/// The compressed formats a frame may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompressedFormat {
    /// PNG.
    Png,
    /// JPEG.
    Jpeg,
}

impl CompressedFormat {
    /// The file extension written for it ("png", "jpg").
    pub fn extension(self) -> &'static str {
        match self {
            CompressedFormat::Png => "png",
            CompressedFormat::Jpeg => "jpg",
        }
    }

    /// The `sensor_msgs/CompressedImage` format string ("png", "jpeg").
    pub fn ros_format(self) -> &'static str {
        match self {
            CompressedFormat::Png => "png",
            CompressedFormat::Jpeg => "jpeg",
        }
    }

    /// From a file extension (case-insensitive: png, jpg, jpeg).
    pub fn from_extension(ext: &str) -> Option<Self> {
        match ext.to_ascii_lowercase().as_str() {
            "png" => Some(CompressedFormat::Png),
            "jpg" | "jpeg" => Some(CompressedFormat::Jpeg),
            _ => None,
        }
    }

    /// From the leading bytes of the data (magic numbers).
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        match image::guess_format(bytes).ok()? {
            ImageFormat::Png => Some(CompressedFormat::Png),
            ImageFormat::Jpeg => Some(CompressedFormat::Jpeg),
            _ => None,
        }
    }

    fn image_format(self) -> ImageFormat {
        match self {
            CompressedFormat::Png => ImageFormat::Png,
            CompressedFormat::Jpeg => ImageFormat::Jpeg,
        }
    }
}

/// One image as read from the recording, not yet decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum EncodedImage {
    /// PNG or JPEG bytes (a file, or a `sensor_msgs/CompressedImage`).
    Compressed {
        /// The format, from the data's magic bytes.
        format: CompressedFormat,
        /// The encoded bytes.
        bytes: Vec<u8>,
        /// Where it came from, for messages (e.g. "left image left/000003.png").
        source: String,
    },
    /// Raw 8-bit RGB pixels, rows packed (a `sensor_msgs/Image`, bgr8 already swapped).
    Rgb8 {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// width·height·3 bytes, row-major, R G B.
        pixels: Vec<u8>,
        /// Where it came from, for messages.
        source: String,
    },
}

impl EncodedImage {
    /// Where the image came from (e.g. "left image left/000003.png").
    pub fn source(&self) -> &str {
        match self {
            EncodedImage::Compressed { source, .. } | EncodedImage::Rgb8 { source, .. } => source,
        }
    }
}

/// Limits checked before an image is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted width, pixels.
    pub max_width: u32,
    /// Largest accepted height, pixels.
    pub max_height: u32,
    /// The size every frame must have (`recording.json`'s image_width × image_height).
    pub expected: Option<(u32, u32)>,
    /// Largest image file read from a directory recording, bytes.
    pub max_file_bytes: u64,
}

impl Default for Limits {
    /// 8192×8192, no expected size, 256 MiB files.
    fn default() -> Self {
        Limits {
            max_width: 8192,
            max_height: 8192,
            expected: None,
            max_file_bytes: 256 << 20,
        }
    }
}

impl Limits {
    /// The default limits, expecting every image to be `width` × `height`.
    pub fn for_size(width: u32, height: u32) -> Self {
        Limits {
            expected: Some((width, height)),
            ..Limits::default()
        }
    }

    fn check(&self, source: &str, w: u32, h: u32) -> Result<(), FrameIssue> {
        if w > self.max_width || h > self.max_height {
            return Err(FrameIssue(format!(
                "{source}: image {w}×{h} exceeds limit {}×{}",
                self.max_width, self.max_height
            )));
        }
        if let Some((ew, eh)) = self.expected
            && (w, h) != (ew, eh)
        {
            return Err(FrameIssue(format!(
                "{source}: image is {w}×{h}, recording says {ew}×{eh}"
            )));
        }
        Ok(())
    }
}

/// Decodes one image to 8-bit RGB. The size is checked against `limits` from the
/// header before any pixel is decompressed; anything wrong is a [`FrameIssue`], on one
/// line.
pub fn decode_image(image: &EncodedImage, limits: &Limits) -> Result<RgbImage, FrameIssue> {
    decode(image, limits).map_err(|FrameIssue(reason)| FrameIssue(one_line(&reason)))
}

/// `text` on one line: the decoders' messages may contain or end with line breaks.
pub(crate) fn one_line(text: &str) -> String {
    if !text.contains(['\n', '\r']) {
        return text.to_string();
    }
    text.split(['\n', '\r'])
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

fn decode(image: &EncodedImage, limits: &Limits) -> Result<RgbImage, FrameIssue> {
    match image {
        EncodedImage::Rgb8 {
            width,
            height,
            pixels,
            source,
        } => {
            limits.check(source, *width, *height)?;
            RgbImage::from_raw(*width, *height, pixels.clone()).ok_or_else(|| {
                FrameIssue(format!(
                    "{source}: {} bytes of pixels do not fill {width}×{height} rgb8",
                    pixels.len()
                ))
            })
        }
        EncodedImage::Compressed { format, bytes, source } => {
            let corrupt = |e: image::ImageError| FrameIssue(format!("{source}: truncated or corrupt: {e}"));
            let (w, h) = ImageReader::with_format(Cursor::new(bytes), format.image_format())
                .into_dimensions()
                .map_err(corrupt)?;
            limits.check(source, w, h)?;
            let mut reader = ImageReader::with_format(Cursor::new(bytes), format.image_format());
            let mut lim = image::Limits::default();
            lim.max_image_width = Some(limits.max_width);
            lim.max_image_height = Some(limits.max_height);
            lim.max_alloc = Some(u64::from(limits.max_width) * u64::from(limits.max_height) * 8);
            reader.limits(lim);
            Ok(reader.decode().map_err(corrupt)?.into_rgb8())
        }
    }
}

/// An image that could not be encoded. The encoder's error is part of the message, not
/// a source.
#[derive(Debug, thiserror::Error)]
#[error("cannot encode {format}: {error}")]
pub struct EncodeError {
    /// The format asked for.
    pub format: &'static str,
    /// Why.
    pub error: image::ImageError,
}

/// Encodes an image as PNG with the `image` crate's default compression (the recording
/// writers' and the renderer's frames).
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, EncodeError> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|error| EncodeError { format: "PNG", error })?;
    Ok(out)
}

/// Encodes an image as PNG with fast compression and the Sub filter (the log sinks: the
/// log is for inspection, and encoding is most of their cost).
pub fn encode_png_fast(image: &RgbImage) -> Result<Vec<u8>, EncodeError> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let mut out = Vec::with_capacity(image.as_raw().len() / 4);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|error| EncodeError { format: "PNG", error })?;
    Ok(out)
}

/// Encodes an image as baseline JPEG at `quality` (1–100).
pub fn encode_jpeg(image: &RgbImage, quality: u8) -> Result<Vec<u8>, EncodeError> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|error| EncodeError { format: "JPEG", error })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cut_jpeg_is_a_one_line_issue() {
        let img = RgbImage::from_pixel(16, 16, image::Rgb([200, 30, 30]));
        let mut bytes = encode_jpeg(&img, 90).unwrap();
        bytes.truncate(bytes.len() / 2);
        let jpeg = EncodedImage::Compressed {
            format: CompressedFormat::Jpeg,
            bytes,
            source: "left image x.jpg".into(),
        };
        let issue = decode_image(&jpeg, &Limits::default()).unwrap_err();
        assert!(
            !issue.0.contains(['\n', '\r']) && issue.0.starts_with("left image x.jpg: "),
            "{issue:?}"
        );
    }
}
