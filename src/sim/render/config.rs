//! How a rendered frame pair looks: image size, the two spheres' styles, background,
//! lighting, clutter, illumination ramp, sensor noise, supersampling and output
//! encoding, each with its default, and the check of a configuration's ranges.

use serde::{Deserialize, Serialize};

use super::photo::PhotoBackground;
pub use crate::codec::ChromaSampling;

/// Appearance of one marker sphere. In a configuration file both fields must be given
/// when the table is (the two markers have different defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SphereStyle {
    /// Radius, mm.
    pub radius_mm: f64,
    /// Albedo as 8-bit RGB: the colour of a surface facing the light at gain 1.
    pub rgb: [u8; 3],
}

/// A sphere of the scene besides the two markers, still or swinging: a red bin, ball or
/// lamp near the mark's path, a red cloth swinging through the view. It is drawn before
/// the markers (so it must lie behind them where they overlap in an image) and is not
/// part of the ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistractorSphere {
    /// Centre, rig frame, mm (the middle of the swing).
    pub centre_rig_mm: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// Albedo as 8-bit RGB.
    pub rgb: [u8; 3],
    /// A swing, when it moves; still (and always drawn) otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub swing: Option<Swing>,
}

/// A sinusoidal swing of a distractor: centre + amplitude × sin(2π (f − first) / period)
/// at frame f, drawn only for the `frames` frames from `first_frame` on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Swing {
    /// Amplitude, rig frame, mm.
    pub amplitude_mm: [f64; 3],
    /// Period, frames.
    pub period_frames: f64,
    /// The first frame it is in view.
    pub first_frame: u64,
    /// How many frames it is in view.
    pub frames: u64,
}

impl DistractorSphere {
    /// Its centre at frame `frame_index`, rig frame, mm, or `None` when it is out of view.
    pub fn centre_at(&self, frame_index: u64) -> Option<[f64; 3]> {
        let c = self.centre_rig_mm;
        let Some(s) = self.swing else { return Some(c) };
        if frame_index < s.first_frame || frame_index - s.first_frame >= s.frames {
            return None;
        }
        let phase = std::f64::consts::TAU * (frame_index - s.first_frame) as f64 / s.period_frames;
        Some(std::array::from_fn(|k| c[k] + s.amplitude_mm[k] * phase.sin()))
    }
}

/// Background: a grey with a mild low-frequency texture.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BackgroundStyle {
    /// Mean colour, 8-bit RGB. Default (110, 110, 110).
    pub rgb: [u8; 3],
    /// Standard deviation of the texture, grey levels (a sum of four seeded plane
    /// waves). Default 3.
    pub texture_sigma: f64,
    /// Typical wavelength of the texture, pixels. Default 160.
    pub texture_wavelength_px: f64,
}

impl Default for BackgroundStyle {
    fn default() -> Self {
        Self {
            rgb: [110, 110, 110],
            texture_sigma: 3.0,
            texture_wavelength_px: 160.0,
        }
    }
}

/// Lighting of the spheres (the background and clutter are not shaded).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightStyle {
    /// Direction towards the light in the rig frame (need not be unit). Default
    /// (−0.45, −0.6, −0.65): from the upper left, on the camera side.
    pub direction_to_light: [f64; 3],
    /// Ambient term, fraction of the albedo. Default 0.4, so the unlit side keeps its hue.
    pub ambient: f64,
    /// Lambert term, fraction of the albedo. Default 0.6.
    pub diffuse: f64,
    /// Specular (white) Blinn–Phong term, fraction of 255. Default 0.25.
    pub specular: f64,
    /// Blinn–Phong exponent. Default 40 (a small highlight).
    pub shininess: f64,
}

impl Default for LightStyle {
    fn default() -> Self {
        Self {
            direction_to_light: [-0.45, -0.6, -0.65],
            ambient: 0.4,
            diffuse: 0.6,
            specular: 0.25,
            shininess: 40.0,
        }
    }
}

/// Distractor blobs: flat-shaded ellipses of neighbouring hues at fixed seeded positions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClutterConfig {
    /// Number of blobs per camera. Default 0 (no clutter).
    pub count: usize,
    /// Smallest semi-major axis, pixels. Default 5.
    pub min_radius_px: f64,
    /// Largest semi-major axis, pixels. Default 14.
    pub max_radius_px: f64,
    /// Colours, used in turn. Default orange (230, 120, 30), brown (120, 70, 40),
    /// white (235, 235, 235).
    pub palette: Vec<[u8; 3]>,
    /// Alternative positions per blob: each frame a blob takes the first of its seeded
    /// positions that keeps it clear of both markers' silhouettes, and is left out when
    /// none does. Default 6.
    pub candidate_positions: usize,
    /// Clearance kept between a blob and a marker's silhouette, pixels. Default 6.
    pub clearance_px: f64,
}

impl Default for ClutterConfig {
    fn default() -> Self {
        Self {
            count: 0,
            min_radius_px: 5.0,
            max_radius_px: 14.0,
            palette: vec![[230, 120, 30], [120, 70, 40], [235, 235, 235]],
            candidate_positions: 6,
            clearance_px: 6.0,
        }
    }
}

/// Multiplicative illumination gain, applied to the whole image before the noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightingRamp {
    /// Spatial ramp a: the gain goes linearly from 1 − a to 1 + a across the image
    /// (0.2 for ±20 %). Default 0 (off).
    pub spatial_amplitude: f64,
    /// Direction of increasing gain, degrees from +u towards +v. Default 0 (left to right).
    pub spatial_angle_deg: f64,
    /// Temporal ramp a_t: the gain goes linearly (triangle wave) between 1 − a_t and
    /// 1 + a_t with the frame index. Default 0 (off).
    pub temporal_amplitude: f64,
    /// Period of the temporal triangle wave, frames. Default 200.
    pub temporal_period_frames: f64,
}

impl Default for LightingRamp {
    fn default() -> Self {
        Self {
            spatial_amplitude: 0.0,
            spatial_angle_deg: 0.0,
            temporal_amplitude: 0.0,
            temporal_period_frames: 200.0,
        }
    }
}

/// How [`super::StereoRenderer::encode`] writes an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "format", rename_all = "lowercase")]
#[derive(Default)]
pub enum ImageEncoding {
    /// Lossless PNG.
    #[default]
    Png,
    /// Baseline JPEG ([`crate::codec::encode_jpeg_with`]).
    Jpeg {
        /// Quality 1–100.
        quality: u8,
        /// Chroma sampling: `"4:2:0"` (the default: what cameras and `image_transport`
        /// write, so the front end is tested on it) or `"4:4:4"`.
        #[serde(default)]
        chroma: ChromaSampling,
    },
}

impl ImageEncoding {
    /// File extension without the dot: "png" or "jpg".
    pub fn extension(&self) -> &'static str {
        match self {
            ImageEncoding::Png => "png",
            ImageEncoding::Jpeg { .. } => "jpg",
        }
    }
}

/// Everything about how a frame pair looks. Every field has a default (see each).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Image width, pixels. Default 640.
    pub width: u32,
    /// Image height, pixels. Default 480.
    pub height: u32,
    /// The target ball P. Default radius 35 mm, yellow (230, 200, 40).
    pub target: SphereStyle,
    /// The end-effector mark Q. Default radius 18 mm, red (210, 35, 30).
    pub end_effector: SphereStyle,
    /// Background. See [`BackgroundStyle`].
    pub background: BackgroundStyle,
    /// Sphere lighting. See [`LightStyle`].
    pub light: LightStyle,
    /// Distractor blobs. Default none.
    pub clutter: ClutterConfig,
    /// Illumination ramp. Default none.
    pub ramp: LightingRamp,
    /// Sensor noise σ per channel, grey levels (approximately Gaussian: a scaled sum of
    /// four uniforms, bounded at ±3.46σ), drawn afresh each frame. Default 2.
    pub noise_sigma: f64,
    /// Supersampling N: edge pixels are computed from N×N rays. Default 4.
    pub supersample: u32,
    /// Output encoding. Default PNG.
    pub encoding: ImageEncoding,
    /// A photograph in place of the grey background (`[render.photo]`). Default none.
    pub photo: Option<PhotoBackground>,
    /// σ of a Gaussian low-pass of the chroma (Cb, Cr of BT.601) along each row, pixels:
    /// a composite (PAL) signal's chroma bandwidth, what a frame grabber's 4:2:2 leaves
    /// of it (≈ 1.6). The luma keeps its detail; the sensor noise is filtered with it.
    /// Default 0 (off).
    #[serde(skip_serializing_if = "is_zero")]
    pub chroma_row_sigma_px: f64,
    /// Spheres besides the markers (`[[render.distractors]]`). Default none.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub distractors: Vec<DistractorSphere>,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            target: SphereStyle {
                radius_mm: 35.0,
                rgb: [230, 200, 40],
            },
            end_effector: SphereStyle {
                radius_mm: 18.0,
                rgb: [210, 35, 30],
            },
            background: BackgroundStyle::default(),
            light: LightStyle::default(),
            clutter: ClutterConfig::default(),
            ramp: LightingRamp::default(),
            noise_sigma: 2.0,
            supersample: 4,
            encoding: ImageEncoding::Png,
            photo: None,
            chroma_row_sigma_px: 0.0,
            distractors: Vec::new(),
        }
    }
}

impl RenderConfig {
    /// A noiseless, untextured, flat-shaded configuration (ambient 1, no diffuse or
    /// specular term): every sphere pixel has exactly the albedo, so colour is a direct
    /// measure of coverage. Used to check the geometry.
    pub fn flat() -> Self {
        Self {
            background: BackgroundStyle {
                texture_sigma: 0.0,
                ..BackgroundStyle::default()
            },
            light: LightStyle {
                ambient: 1.0,
                diffuse: 0.0,
                specular: 0.0,
                ..LightStyle::default()
            },
            noise_sigma: 0.0,
            ..Self::default()
        }
    }
}

/// Why a renderer could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// A configuration value is out of range.
    #[error("invalid render configuration: {0}")]
    InvalidConfig(String),
    /// The background photograph cannot be read.
    #[error("background photo {0}")]
    Photo(String),
}

/// The largest image side rendered: the decoder's limit ([`crate::codec::Limits`]), so
/// that every rendered frame can be decoded. The renderer's tables grow with
/// width × height (a ray and a background value per pixel and camera).
const MAX_RENDER_SIDE: u32 = 8192;
/// The widest chroma low-pass, px (σ; its kernel spans ±3σ).
const MAX_CHROMA_ROW_SIGMA_PX: f64 = 64.0;
/// The most distractor blobs per camera.
const MAX_CLUTTER: usize = 10_000;
/// The most alternative positions per distractor blob.
const MAX_CANDIDATE_POSITIONS: usize = 1_000;

/// Checks the ranges of a configuration: what [`super::StereoRenderer::new`] refuses.
pub(super) fn validate(c: &RenderConfig) -> Result<(), RenderError> {
    let bad = |m: &str| Err(RenderError::InvalidConfig(m.to_string()));
    if c.width == 0 || c.height == 0 || c.width > MAX_RENDER_SIDE || c.height > MAX_RENDER_SIDE {
        return bad("width and height must be 1..=8192");
    }
    if c.clutter.count > MAX_CLUTTER || c.clutter.candidate_positions > MAX_CANDIDATE_POSITIONS {
        return bad("clutter count must be at most 10000 and candidate_positions at most 1000");
    }
    if !(c.target.radius_mm > 0.0 && c.end_effector.radius_mm > 0.0) {
        return bad("sphere radii must be positive");
    }
    for d in &c.distractors {
        if !(d.radius_mm > 0.0 && d.radius_mm.is_finite() && d.centre_rig_mm.iter().all(|x| x.is_finite())) {
            return bad("a distractor needs a finite centre and a positive radius");
        }
        if let Some(s) = d.swing
            && !(s.period_frames > 0.0 && s.period_frames.is_finite() && s.amplitude_mm.iter().all(|x| x.is_finite()))
        {
            return bad("a distractor's swing needs a finite amplitude and a positive period");
        }
    }
    if !(1..=16).contains(&c.supersample) {
        return bad("supersample must be 1..=16");
    }
    if let ImageEncoding::Jpeg { quality, .. } = c.encoding
        && !(1..=100).contains(&quality)
    {
        return bad("JPEG quality must be 1..=100");
    }
    if !(c.noise_sigma >= 0.0 && c.noise_sigma.is_finite()) {
        return bad("noise_sigma must be finite and non-negative");
    }
    if !(0.0..=MAX_CHROMA_ROW_SIGMA_PX).contains(&c.chroma_row_sigma_px) {
        return bad("chroma_row_sigma_px must be a number in [0, 64]");
    }
    if c.clutter.count > 0
        && (c.clutter.palette.is_empty()
            || !(c.clutter.min_radius_px > 0.0 && c.clutter.max_radius_px >= c.clutter.min_radius_px))
    {
        return bad("clutter needs a palette and 0 < min_radius_px <= max_radius_px");
    }
    Ok(())
}
