//! Image codecs, in one place: decoding of a recording's images (PNG, JPEG, raw RGB)
//! with size limits checked before any pixel is decompressed, and the PNG and JPEG
//! encoders of the recording writers, the log sinks and the renderer.

use std::fmt;
use std::io::Cursor;

use image::{ImageFormat, ImageReader, RgbImage};
use serde::{Deserialize, Serialize};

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

/// [`decode_image`] of an image the caller gives up: raw pixels become the image without
/// a copy (a raw `sensor_msgs/Image` pair is 1.8 MB), compressed ones are decoded.
pub fn decode_image_owned(image: EncodedImage, limits: &Limits) -> Result<RgbImage, FrameIssue> {
    match image {
        EncodedImage::Rgb8 {
            width,
            height,
            pixels,
            source,
        } => raw_rgb8(&source, width, height, limits, || pixels),
        compressed => decode_image(&compressed, limits),
    }
}

/// Raw pixels as an image: the size checked against `limits` before `pixels` gives them
/// (a copy, or the caller's own buffer), then their length against the size.
fn raw_rgb8(
    source: &str,
    width: u32,
    height: u32,
    limits: &Limits,
    pixels: impl FnOnce() -> Vec<u8>,
) -> Result<RgbImage, FrameIssue> {
    limits.check(source, width, height)?;
    let pixels = pixels();
    let len = pixels.len();
    RgbImage::from_raw(width, height, pixels).ok_or_else(|| {
        FrameIssue(one_line(&format!(
            "{source}: {len} bytes of pixels do not fill {width}×{height} rgb8"
        )))
    })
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
        } => raw_rgb8(source, *width, *height, limits, || pixels.clone()),
        EncodedImage::Compressed { format, bytes, source } => {
            if *format == CompressedFormat::Jpeg {
                jpeg_sampling_supported(bytes).map_err(|why| FrameIssue(format!("{source}: {why}")))?;
            }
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

/// Checks a JPEG's frame header before the decoder sees it: every component's sampling
/// factors must divide the first (luma) component's. That covers every subsampling
/// cameras write (4:4:4, 4:2:2, 4:2:0, 4:1:1, 4:4:0); chroma sampled more finely than
/// luma makes the decoder's upsampler fail an assertion. A JPEG whose frame header is not
/// found is left to the decoder to refuse.
fn jpeg_sampling_supported(bytes: &[u8]) -> Result<(), String> {
    let mut at = 2;
    while at + 4 <= bytes.len() {
        if bytes[at] != 0xFF {
            return Ok(());
        }
        let marker = bytes[at + 1];
        if marker == 0xFF {
            at += 1; // fill byte
            continue;
        }
        if marker == 0x01 || (0xD0..=0xD9).contains(&marker) {
            at += 2;
            continue;
        }
        let len = usize::from(u16::from_be_bytes([bytes[at + 2], bytes[at + 3]]));
        let is_sof = matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC);
        if is_sof {
            let Some(seg) = bytes.get(at + 4..at + 2 + len) else {
                return Ok(());
            };
            let n = usize::from(*seg.get(5).unwrap_or(&0));
            let sampling: Vec<(u8, u8)> = (0..n)
                .filter_map(|k| seg.get(7 + 3 * k).map(|s| (s >> 4, s & 15)))
                .collect();
            let Some(&(h0, v0)) = sampling.first() else {
                return Ok(());
            };
            let divides = |a: u8, b: u8| a != 0 && b.is_multiple_of(a);
            if let Some((k, (h, v))) = sampling
                .iter()
                .enumerate()
                .find(|(_, (h, v))| !(divides(*h, h0) && divides(*v, v0)))
            {
                return Err(format!(
                    "JPEG component {} sampled {h}×{v} against luma {h0}×{v0}: not supported (chroma finer than luma)",
                    k + 1
                ));
            }
            return Ok(());
        }
        if marker == 0xDA {
            return Ok(());
        }
        at += 2 + len;
    }
    Ok(())
}

/// An image that could not be encoded. The encoder's error is part of the message, not
/// a source.
#[derive(Debug, thiserror::Error)]
#[error("cannot encode {format}: {error}")]
pub struct EncodeError {
    /// The format asked for.
    pub format: &'static str,
    /// Why: the encoder's message.
    pub error: String,
}

/// Encodes an image as PNG with the `image` crate's default compression (the recording
/// writers' and the renderer's frames).
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, EncodeError> {
    use image::codecs::png::{CompressionType, FilterType};
    png_with(image, CompressionType::default(), FilterType::default(), Vec::new())
}

/// Encodes an image as PNG with fast compression and the Sub filter (the log sinks: the
/// log is for inspection, and encoding is most of their cost).
pub fn encode_png_fast(image: &RgbImage) -> Result<Vec<u8>, EncodeError> {
    use image::codecs::png::{CompressionType, FilterType};
    let out = Vec::with_capacity(image.as_raw().len() / 4);
    png_with(image, CompressionType::Fast, FilterType::Sub, out)
}

fn png_with(
    image: &RgbImage,
    compression: image::codecs::png::CompressionType,
    filter: image::codecs::png::FilterType,
    mut out: Vec<u8>,
) -> Result<Vec<u8>, EncodeError> {
    use image::ImageEncoder;
    image::codecs::png::PngEncoder::new_with_quality(&mut out, compression, filter)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|error| EncodeError {
            format: "PNG",
            error: error.to_string(),
        })?;
    Ok(out)
}

/// The chroma sampling of a written JPEG.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum ChromaSampling {
    /// 4:4:4: Cb and Cr at full resolution (the `image` crate's encoder).
    #[serde(rename = "4:4:4")]
    Full,
    /// 4:2:0: Cb and Cr at half resolution in both directions, each sample the mean of
    /// a 2×2 block (libjpeg's `h2v2_downsample`, as cameras, OpenCV and
    /// `image_transport` write; the `jpeg-encoder` crate).
    #[default]
    #[serde(rename = "4:2:0")]
    Half,
}

/// Encodes an image as baseline JPEG at `quality` (1–100) with 4:4:4 chroma sampling.
pub fn encode_jpeg(image: &RgbImage, quality: u8) -> Result<Vec<u8>, EncodeError> {
    encode_jpeg_with(image, quality, ChromaSampling::Full)
}

/// Encodes an image as baseline JPEG at `quality` (1–100) with the given chroma sampling.
pub fn encode_jpeg_with(image: &RgbImage, quality: u8, chroma: ChromaSampling) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::new();
    let fail = |error: String| EncodeError { format: "JPEG", error };
    match chroma {
        ChromaSampling::Full => {
            use image::ImageEncoder;
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
                .write_image(
                    image.as_raw(),
                    image.width(),
                    image.height(),
                    image::ExtendedColorType::Rgb8,
                )
                .map_err(|e| fail(e.to_string()))?;
        }
        ChromaSampling::Half => {
            use jpeg_encoder::{ChromaSubsamplingMethod, ColorType, Encoder, SamplingFactor};
            let side = |v: u32| u16::try_from(v).map_err(|_| fail(format!("side {v} px over JPEG's 65535")));
            let (w, h) = (side(image.width())?, side(image.height())?);
            let mut enc = Encoder::new(&mut out, quality.clamp(1, 100));
            enc.set_sampling_factor(SamplingFactor::R_4_2_0);
            enc.set_chroma_subsampling_method(ChromaSubsamplingMethod::Average);
            enc.encode(image.as_raw(), w, h, ColorType::Rgb)
                .map_err(|e| fail(e.to_string()))?;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_jpeg_with_chroma_finer_than_luma_is_a_frame_issue_not_a_decoder_panic() {
        let img = RgbImage::from_pixel(16, 16, image::Rgb([200, 40, 40]));
        let good = encode_jpeg(&img, 90).expect("encodes");
        let mut bad = good.clone();
        // The frame header: find SOF0 and give component 2 a 2×2 sampling against luma 1×1.
        let sof = (0..bad.len() - 1)
            .find(|&i| bad[i] == 0xFF && bad[i + 1] == 0xC0)
            .expect("SOF0");
        assert_eq!(bad[sof + 4 + 7] >> 4, bad[sof + 4 + 10] >> 4, "4:4:4 as written");
        bad[sof + 4 + 10] = 0x22;
        let source = |bytes: Vec<u8>| EncodedImage::Compressed {
            format: CompressedFormat::Jpeg,
            bytes,
            source: "left image x.jpg".into(),
        };
        assert!(decode_image(&source(good), &Limits::default()).is_ok());
        let issue = decode_image(&source(bad), &Limits::default()).unwrap_err().0;
        assert!(
            issue.starts_with("left image x.jpg: JPEG component 2 sampled 2×2"),
            "{issue}"
        );
    }

    /// The SOF0 component table of a baseline JPEG: (id, sampling byte HhVv) per component.
    fn sof0_sampling(bytes: &[u8]) -> Vec<(u8, u8)> {
        let sof = (0..bytes.len() - 1)
            .find(|&i| bytes[i] == 0xFF && bytes[i + 1] == 0xC0)
            .expect("SOF0");
        let n = bytes[sof + 9] as usize;
        (0..n)
            .map(|k| (bytes[sof + 10 + 3 * k], bytes[sof + 11 + 3 * k]))
            .collect()
    }

    #[test]
    fn the_4_2_0_encoder_writes_luma_2x2_and_chroma_1x1_and_decodes_to_the_same_size() {
        let img = RgbImage::from_fn(37, 21, |x, y| image::Rgb([(7 * x) as u8, (11 * y) as u8, 90]));
        let half = encode_jpeg_with(&img, 85, ChromaSampling::Half).expect("encodes");
        let sampling: Vec<u8> = sof0_sampling(&half).iter().map(|&(_, s)| s).collect();
        assert_eq!(sampling, vec![0x22, 0x11, 0x11], "Y 2×2, Cb and Cr 1×1");
        let full = encode_jpeg_with(&img, 85, ChromaSampling::Full).expect("encodes");
        assert!(
            sof0_sampling(&full)
                .iter()
                .all(|&(_, s)| s == sof0_sampling(&full)[0].1)
        );
        let source = EncodedImage::Compressed {
            format: CompressedFormat::Jpeg,
            bytes: half,
            source: "x.jpg".into(),
        };
        let back = decode_image(&source, &Limits::default()).expect("decodes");
        assert_eq!(back.dimensions(), (37, 21));
        // A flat colour survives 4:2:0 q85 within a few levels.
        let flat = RgbImage::from_pixel(32, 32, image::Rgb([210, 35, 30]));
        let source = EncodedImage::Compressed {
            format: CompressedFormat::Jpeg,
            bytes: encode_jpeg_with(&flat, 85, ChromaSampling::Half).expect("encodes"),
            source: "flat.jpg".into(),
        };
        let back = decode_image(&source, &Limits::default()).expect("decodes");
        let p = back.get_pixel(16, 16).0;
        assert!(p.iter().zip([210u8, 35, 30]).all(|(&a, b)| a.abs_diff(b) <= 4), "{p:?}");
    }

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
