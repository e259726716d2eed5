//! The stereo renderer: synthetic camera images of the target ball (yellow) and the
//! end-effector mark (red) as seen through the rig model of [`crate::rig`], yaw and
//! radial distortion included.
//!
//! The spheres are true silhouettes, not painted discs: every pixel of each camera has
//! its viewing ray precomputed once (undistorted by Newton's method, rotated into the
//! rig frame), and each frame intersects those rays with the spheres, shades the hit by
//! ambient + Lambert + Blinn–Phong specular, and z-tests so the nearer sphere occludes
//! the farther. Pixels whose ray passes within about a pixel of a silhouette edge are
//! supersampled (N×N exact rays) for anti-aliasing. Work is restricted to the bounding
//! box of each sphere's exact outline.
//!
//! Pixel convention: the centre of pixel column `i`, row `j` is at (u, v) = (i, j), the
//! convention of [`crate::rig::Camera::pixel_of_camera_point`]; the image covers
//! u ∈ [−0.5, width − 0.5], v ∈ [−0.5, height − 0.5].
//!
//! Determinism: the background texture and clutter are drawn from the renderer's seed,
//! the sensor noise of a frame from (seed, frame index, camera); the same seed and
//! inputs give byte-identical images whatever was rendered before.

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder, RgbImage};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::model::{MarkerPixels, PixelUv, StereoPixels};
use crate::rig::{Side, StereoRig};
use crate::sim::rng::SimRng;
use crate::sim::silhouette::{polygon_area_centroid, silhouette_outline, undistort_normalised};

/// Number of vertices of the exact silhouette outline used for bounding boxes, the
/// analytic silhouette centroid and area, and the border-clipping test.
const OUTLINE_VERTICES: usize = 256;

/// Appearance of one marker sphere. In a configuration file both fields must be given
/// when the table is (the two markers have different defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SphereStyle {
    /// Radius, mm.
    pub radius_mm: f64,
    /// Albedo as 8-bit RGB: the colour of a surface facing the light at gain 1.
    pub rgb: [u8; 3],
}

/// Background: a grey with a mild low-frequency texture.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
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
#[serde(default)]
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
#[serde(default)]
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
#[serde(default)]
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

/// How [`StereoRenderer::encode`] writes an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "format", rename_all = "lowercase")]
#[derive(Default)]
pub enum ImageEncoding {
    /// Lossless PNG.
    #[default]
    Png,
    /// Baseline JPEG (the `image` crate's encoder, 4:2:0 chroma subsampling).
    Jpeg {
        /// Quality 1–100.
        quality: u8,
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
#[serde(default)]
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
}

/// How much of a marker one camera sees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum Visibility {
    /// The whole silhouette is in the image and nothing hides any of it.
    Full,
    /// Part of the silhouette is hidden by the other (nearer) sphere.
    Occluded {
        /// Hidden fraction of the silhouette's area.
        hidden_fraction: f64,
    },
    /// Part of the silhouette lies outside the image.
    Clipped {
        /// Fraction of the silhouette's area outside the image (1 when unbounded).
        outside_fraction: f64,
    },
    /// Both clipped by the border and partly hidden by the other sphere.
    ClippedAndOccluded {
        /// Fraction of the silhouette's area outside the image (1 when unbounded).
        outside_fraction: f64,
        /// Hidden fraction of the silhouette's area.
        hidden_fraction: f64,
    },
    /// No pixel of the marker is seen.
    NotVisible,
}

impl Visibility {
    /// Whether some of the marker is seen.
    pub fn is_visible(&self) -> bool {
        !matches!(self, Visibility::NotVisible)
    }
}

/// Ground truth of one marker in one camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerTruth {
    /// `project_side` of the sphere's centre: the point the paper's model uses.
    pub projected_centre: Option<PixelUv>,
    /// Area centroid of the whole silhouette (unclipped, unoccluded), from the exact
    /// outline through the camera model. Slightly outward of `projected_centre`.
    pub silhouette_centroid: Option<PixelUv>,
    /// Area of the whole silhouette, px².
    pub silhouette_area_px: Option<f64>,
    /// Coverage-weighted centroid of the rendered, visible part of the silhouette (what
    /// an ideal noiseless colour segmentation would find). `None` when not visible.
    pub visible_centroid: Option<PixelUv>,
    /// Rendered visible area, px² (anti-aliased coverage).
    pub visible_area_px: f64,
    /// Visibility, occlusion and clipping.
    pub visibility: Visibility,
}

/// Ground truth of one marker in both cameras.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoMarkerTruth {
    /// Camera 1.
    pub left: MarkerTruth,
    /// Camera 2.
    pub right: MarkerTruth,
}

impl StereoMarkerTruth {
    /// The truth in camera `side`.
    pub fn side(&self, side: Side) -> &MarkerTruth {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }

    fn pixels(&self, f: impl Fn(&MarkerTruth) -> Option<PixelUv>) -> Option<StereoPixels> {
        Some(StereoPixels {
            left: f(&self.left)?,
            right: f(&self.right)?,
        })
    }
}

/// One distractor blob as drawn in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClutterBlob {
    /// Centre, pixels.
    pub centre: PixelUv,
    /// Semi-major axis, pixels.
    pub semi_major_px: f64,
    /// Semi-minor axis, pixels.
    pub semi_minor_px: f64,
    /// Angle of the major axis from +u towards +v, radians.
    pub angle_rad: f64,
    /// Colour at the blob's centre before the lighting ramp and noise.
    pub rgb: [u8; 3],
}

/// Ground truth of a rendered pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// The frame index the pair was rendered for.
    pub frame_index: u64,
    /// The target P.
    pub target: StereoMarkerTruth,
    /// The end-effector mark Q.
    pub end_effector: StereoMarkerTruth,
    /// Clutter blobs drawn in camera 1.
    pub clutter_left: Vec<ClutterBlob>,
    /// Clutter blobs drawn in camera 2.
    pub clutter_right: Vec<ClutterBlob>,
}

impl FrameTruth {
    /// The projected sphere centres as the paper's observation, when both markers are in
    /// front of both cameras.
    pub fn projected_centres(&self) -> Option<MarkerPixels> {
        Some(MarkerPixels {
            target: self.target.pixels(|m| m.projected_centre)?,
            end_effector: self.end_effector.pixels(|m| m.projected_centre)?,
        })
    }

    /// The whole-silhouette centroids as an observation.
    pub fn silhouette_centroids(&self) -> Option<MarkerPixels> {
        Some(MarkerPixels {
            target: self.target.pixels(|m| m.silhouette_centroid)?,
            end_effector: self.end_effector.pixels(|m| m.silhouette_centroid)?,
        })
    }

    /// The rendered visible-area centroids as an observation.
    pub fn visible_centroids(&self) -> Option<MarkerPixels> {
        Some(MarkerPixels {
            target: self.target.pixels(|m| m.visible_centroid)?,
            end_effector: self.end_effector.pixels(|m| m.visible_centroid)?,
        })
    }
}

/// A rendered stereo pair with its ground truth.
#[derive(Debug, Clone)]
pub struct RenderedPair {
    /// Camera 1's image.
    pub left: RgbImage,
    /// Camera 2's image.
    pub right: RgbImage,
    /// What is where.
    pub truth: FrameTruth,
}

impl RenderedPair {
    /// The image of camera `side`.
    pub fn image(&self, side: Side) -> &RgbImage {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }
}

/// A clutter blob's fixed shape and its seeded alternative positions.
#[derive(Debug, Clone)]
struct ClutterSlot {
    candidates: Vec<(f64, f64)>,
    a: f64,
    b: f64,
    angle: f64,
    rgb: [f32; 3],
}

/// Per-camera precomputed state.
#[derive(Debug, Clone)]
struct CameraRaster {
    side: Side,
    /// Optical centre in the rig frame, mm.
    centre_rig: Vector3<f64>,
    /// Rotation from camera to rig frame.
    rig_from_cam: Matrix3<f64>,
    /// Unit viewing ray of each pixel centre in the rig frame, row-major; NaN where the
    /// distortion model cannot be inverted.
    rays: Vec<Vector3<f64>>,
    /// Largest angle between neighbouring pixels' rays, radians.
    pixel_angle: f64,
    /// Background colour of each pixel, row-major.
    background: Vec<[f32; 3]>,
    clutter: Vec<ClutterSlot>,
}

/// A marker as prepared for one frame in one camera.
#[derive(Debug, Clone)]
struct SphereFrame {
    rel: Vector3<f64>,
    axis: Vector3<f64>,
    radius: f64,
    c_minus_r2: f64,
    cos_inner: f64,
    cos_outer: f64,
    albedo: [f64; 3],
    /// Inclusive pixel box (x0, x1, y0, y1), `None` when off-image or behind.
    bbox: Option<(usize, usize, usize, usize)>,
    outline_area_centroid: Option<(f64, PixelUv)>,
    /// Bounding circle of the outline (centre, radius), pixels.
    bound: Option<(PixelUv, f64)>,
    clipped: bool,
    drawable: bool,
}

#[derive(Debug, Clone, Copy, Default)]
struct Coverage {
    visible: f64,
    visible_u: f64,
    visible_v: f64,
    unoccluded: f64,
}

/// Renders stereo pairs of the two markers through a fixed rig.
#[derive(Debug, Clone)]
pub struct StereoRenderer {
    rig: StereoRig,
    config: RenderConfig,
    seed: u64,
    cams: [CameraRaster; 2],
    light: Vector3<f64>,
    buffer: Vec<[f32; 3]>,
}

const NOISE_SALT: u64 = 0x6E6F_6973_6553_414C;
const BACKGROUND_SALT: u64 = 0x6267_7465_7874_7572;
const CLUTTER_SALT: u64 = 0x636C_7574_7465_7221;

impl StereoRenderer {
    /// A renderer for `rig` with `config`; `seed` fixes the background texture, the
    /// clutter and the noise sequence. Builds the per-pixel ray tables of both cameras.
    pub fn new(rig: &StereoRig, config: RenderConfig, seed: u64) -> Result<Self, RenderError> {
        validate(&config)?;
        let cams = [
            CameraRaster::build(rig, &config, seed, Side::Left),
            CameraRaster::build(rig, &config, seed, Side::Right),
        ];
        let l = config.light.direction_to_light;
        let light = Vector3::new(l[0], l[1], l[2]);
        let light = if light.norm() > 0.0 {
            light.normalize()
        } else {
            Vector3::new(0.0, 0.0, -1.0)
        };
        let n = config.width as usize * config.height as usize;
        Ok(Self {
            rig: *rig,
            config,
            seed,
            cams,
            light,
            buffer: vec![[0.0; 3]; n],
        })
    }

    /// The rig the images are rendered through.
    pub fn rig(&self) -> &StereoRig {
        &self.rig
    }

    /// The configuration.
    pub fn config(&self) -> &RenderConfig {
        &self.config
    }

    /// Renders both cameras' images of the target (centre `target_rig_mm`) and the
    /// end-effector mark (centre `end_effector_rig_mm`), rig frame, mm. `frame_index`
    /// selects the noise and the temporal lighting ramp.
    pub fn render_pair(
        &mut self,
        target_rig_mm: Vector3<f64>,
        end_effector_rig_mm: Vector3<f64>,
        frame_index: u64,
    ) -> RenderedPair {
        let (left, lt, le, lc) = self.render_side(0, &target_rig_mm, &end_effector_rig_mm, frame_index);
        let (right, rt, re, rc) = self.render_side(1, &target_rig_mm, &end_effector_rig_mm, frame_index);
        RenderedPair {
            left,
            right,
            truth: FrameTruth {
                frame_index,
                target: StereoMarkerTruth { left: lt, right: rt },
                end_effector: StereoMarkerTruth { left: le, right: re },
                clutter_left: lc,
                clutter_right: rc,
            },
        }
    }

    /// Encodes an image per the configuration's [`ImageEncoding`].
    pub fn encode(&self, image: &RgbImage) -> Vec<u8> {
        encode_image(image, self.config.encoding)
    }

    fn render_side(
        &mut self,
        k: usize,
        target: &Vector3<f64>,
        end_effector: &Vector3<f64>,
        frame_index: u64,
    ) -> (RgbImage, MarkerTruth, MarkerTruth, Vec<ClutterBlob>) {
        let cam = &self.cams[k];
        let side = cam.side;
        let (w, h) = (self.config.width as usize, self.config.height as usize);
        let styles = [self.config.target, self.config.end_effector];
        let centres = [*target, *end_effector];
        let spheres: Vec<SphereFrame> = (0..2)
            .map(|i| self.prepare_sphere(cam, &centres[i], &styles[i]))
            .collect();

        self.buffer.copy_from_slice(&cam.background);
        let clutter = draw_clutter(&mut self.buffer, w, h, cam, &spheres, &self.config.clutter);
        let coverage = self.draw_spheres(k, &spheres);

        let truths: Vec<MarkerTruth> = (0..2)
            .map(|i| marker_truth(self.rig.project_side(side, &centres[i]), &spheres[i], &coverage[i]))
            .collect();
        let image = self.finish(side, frame_index);
        (image, truths[0], truths[1], clutter)
    }

    fn prepare_sphere(&self, cam: &CameraRaster, centre: &Vector3<f64>, style: &SphereStyle) -> SphereFrame {
        let (w, h) = (self.config.width as f64, self.config.height as f64);
        let rel = centre - cam.centre_rig;
        let d = rel.norm();
        let radius = style.radius_mm;
        let albedo = style.rgb.map(|c| c as f64);
        let mut s = SphereFrame {
            rel,
            axis: if d > 0.0 { rel / d } else { Vector3::z() },
            radius,
            c_minus_r2: d * d - radius * radius,
            cos_inner: 2.0,
            cos_outer: 2.0,
            albedo,
            bbox: None,
            outline_area_centroid: None,
            bound: None,
            clipped: false,
            drawable: false,
        };
        if d <= radius {
            return s; // camera inside the sphere: not rendered
        }
        let beta = (radius / d).asin();
        let margin = 1.25 * cam.pixel_angle;
        s.cos_inner = if beta > margin { (beta - margin).cos() } else { 2.0 };
        s.cos_outer = (beta + margin).min(std::f64::consts::PI).cos();
        match silhouette_outline(&self.rig, cam.side, centre, radius, OUTLINE_VERTICES) {
            Some(outline) => {
                let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
                for p in &outline {
                    u0 = u0.min(p.u);
                    u1 = u1.max(p.u);
                    v0 = v0.min(p.v);
                    v1 = v1.max(p.v);
                }
                s.clipped = u0 < -0.5 || v0 < -0.5 || u1 > w - 0.5 || v1 > h - 0.5;
                s.outline_area_centroid = polygon_area_centroid(&outline);
                if let Some((_, c)) = s.outline_area_centroid {
                    let r = outline.iter().map(|p| p.distance(&c)).fold(0.0, f64::max);
                    s.bound = Some((c, r));
                }
                // 2 px beyond the outline covers the polygon's chord sag and the
                // anti-aliasing band
                let (x0, x1) = ((u0 - 2.0).floor(), (u1 + 2.0).ceil());
                let (y0, y1) = ((v0 - 2.0).floor(), (v1 + 2.0).ceil());
                if x1 >= 0.0 && y1 >= 0.0 && x0 <= w - 1.0 && y0 <= h - 1.0 {
                    s.bbox = Some((
                        x0.max(0.0) as usize,
                        x1.min(w - 1.0) as usize,
                        y0.max(0.0) as usize,
                        y1.min(h - 1.0) as usize,
                    ));
                }
            }
            None => {
                // the tangent cone reaches behind the camera: unbounded silhouette
                s.clipped = true;
                s.bbox = Some((0, w as usize - 1, 0, h as usize - 1));
            }
        }
        s.drawable = s.bbox.is_some();
        s
    }

    /// Shade of a sphere hit by unit ray `d` at distance `t`.
    fn shade(&self, s: &SphereFrame, d: &Vector3<f64>, t: f64) -> [f64; 3] {
        let l = &self.config.light;
        let n = (d * t - s.rel) / s.radius;
        let lambert = n.dot(&self.light).max(0.0);
        let half = self.light - d;
        let hn = half.norm();
        let spec = if hn > 0.0 && l.specular > 0.0 {
            l.specular * 255.0 * (n.dot(&half) / hn).max(0.0).powf(l.shininess)
        } else {
            0.0
        };
        let k = l.ambient + l.diffuse * lambert;
        s.albedo.map(|a| a * k + spec)
    }

    fn draw_spheres(&mut self, k: usize, spheres: &[SphereFrame]) -> [Coverage; 2] {
        let mut cov = [Coverage::default(); 2];
        let w = self.config.width as usize;
        let boxes: Vec<(usize, usize, usize, usize)> =
            spheres.iter().filter(|s| s.drawable).filter_map(|s| s.bbox).collect();
        if boxes.is_empty() {
            return cov;
        }
        let y_lo = boxes.iter().map(|b| b.2).min().unwrap_or(0);
        let y_hi = boxes.iter().map(|b| b.3).max().unwrap_or(0);
        let n_ss = self.config.supersample.max(1) as usize;
        let inv_n2 = 1.0 / (n_ss * n_ss) as f64;
        let mut buffer = std::mem::take(&mut self.buffer);
        for y in y_lo..=y_hi {
            // the x intervals of the boxes on this row, merged
            let mut spans: Vec<(usize, usize)> = boxes
                .iter()
                .filter(|b| b.2 <= y && y <= b.3)
                .map(|b| (b.0, b.1))
                .collect();
            spans.sort_unstable();
            let mut merged: Vec<(usize, usize)> = Vec::with_capacity(2);
            for sp in spans {
                match merged.last_mut() {
                    Some(last) if sp.0 <= last.1 + 1 => last.1 = last.1.max(sp.1),
                    _ => merged.push(sp),
                }
            }
            for (x0, x1) in merged {
                for x in x0..=x1 {
                    let idx = y * w + x;
                    let d = self.cams[k].rays[idx];
                    if d.x.is_nan() {
                        continue;
                    }
                    // classify the pixel against each sphere by the ray's angle to its centre
                    let mut any_edge = false;
                    let mut any_in = false;
                    let mut class = [0u8; 2]; // 0 outside, 1 edge, 2 inside
                    for (i, s) in spheres.iter().enumerate() {
                        if !s.drawable {
                            continue;
                        }
                        let c = d.dot(&s.axis);
                        if c > s.cos_inner {
                            class[i] = 2;
                            any_in = true;
                        } else if c >= s.cos_outer {
                            class[i] = 1;
                            any_edge = true;
                        }
                    }
                    if !any_edge && !any_in {
                        continue;
                    }
                    if !any_edge {
                        // one exact sample at the pixel centre, nearest hit wins
                        let mut best: Option<(usize, f64)> = None;
                        for (i, s) in spheres.iter().enumerate() {
                            if class[i] == 2
                                && let Some(t) = hit(s, &d)
                            {
                                cov[i].unoccluded += 1.0;
                                if best.is_none_or(|(_, bt)| t < bt) {
                                    best = Some((i, t));
                                }
                            }
                        }
                        if let Some((i, t)) = best {
                            let c = self.shade(&spheres[i], &d, t);
                            buffer[idx] = c.map(|v| v as f32);
                            cov[i].visible += 1.0;
                            cov[i].visible_u += x as f64;
                            cov[i].visible_v += y as f64;
                        }
                        continue;
                    }
                    // supersample N×N exact rays
                    let bg = buffer[idx];
                    let mut acc = [0.0f64; 3];
                    for sy in 0..n_ss {
                        let v = y as f64 - 0.5 + (sy as f64 + 0.5) / n_ss as f64;
                        for sx in 0..n_ss {
                            let u = x as f64 - 0.5 + (sx as f64 + 0.5) / n_ss as f64;
                            let mut col = [bg[0] as f64, bg[1] as f64, bg[2] as f64];
                            if let Some(r) = self.cams[k].ray_at(&self.rig, u, v) {
                                let mut best: Option<(usize, f64)> = None;
                                for (i, s) in spheres.iter().enumerate() {
                                    if class[i] != 0
                                        && let Some(t) = hit(s, &r)
                                    {
                                        cov[i].unoccluded += inv_n2;
                                        if best.is_none_or(|(_, bt)| t < bt) {
                                            best = Some((i, t));
                                        }
                                    }
                                }
                                if let Some((i, t)) = best {
                                    col = self.shade(&spheres[i], &r, t);
                                    cov[i].visible += inv_n2;
                                    cov[i].visible_u += u * inv_n2;
                                    cov[i].visible_v += v * inv_n2;
                                }
                            }
                            for c in 0..3 {
                                acc[c] += col[c];
                            }
                        }
                    }
                    buffer[idx] = acc.map(|a| (a * inv_n2) as f32);
                }
            }
        }
        self.buffer = buffer;
        cov
    }

    /// Lighting ramp, noise and quantisation of the working buffer into an image.
    fn finish(&self, side: Side, frame_index: u64) -> RgbImage {
        let (w, h) = (self.config.width, self.config.height);
        let ramp = &self.config.ramp;
        let g_t = if ramp.temporal_amplitude != 0.0 && ramp.temporal_period_frames > 0.0 {
            let phase = (frame_index as f64 / ramp.temporal_period_frames).fract();
            1.0 + ramp.temporal_amplitude * (1.0 - 4.0 * (phase - 0.5).abs())
        } else {
            1.0
        };
        let (sa, ca) = ramp.spatial_angle_deg.to_radians().sin_cos();
        let corners = [
            (0.0, 0.0),
            (w as f64 - 1.0, 0.0),
            (0.0, h as f64 - 1.0),
            (w as f64 - 1.0, h as f64 - 1.0),
        ];
        let proj: Vec<f64> = corners.iter().map(|(u, v)| u * ca + v * sa).collect();
        let pmin = proj.iter().cloned().fold(f64::MAX, f64::min);
        let pmax = proj.iter().cloned().fold(f64::MIN, f64::max);
        let spatial = ramp.spatial_amplitude != 0.0 && pmax > pmin;
        let a_s = ramp.spatial_amplitude;
        let sigma = self.config.noise_sigma as f32;
        let side_k = match side {
            Side::Left => 0,
            Side::Right => 1,
        };
        let mut rng = SimRng::stream(self.seed ^ NOISE_SALT, frame_index.wrapping_mul(2) + side_k);
        let mut img = RgbImage::new(w, h);
        let raw: &mut [u8] = &mut img;
        let w = w as usize;
        // the gain is linear along a row: g(x) = row_gain + slope·x
        let (norm, slope) = if spatial {
            (1.0 / (pmax - pmin), 2.0 * a_s * ca / (pmax - pmin))
        } else {
            (0.0, 0.0)
        };
        for (y, (out_row, in_row)) in raw.chunks_exact_mut(3 * w).zip(self.buffer.chunks_exact(w)).enumerate() {
            let row_gain = if spatial {
                1.0 + a_s * (2.0 * (y as f64 * sa - pmin) * norm - 1.0)
            } else {
                1.0
            };
            for (x, (o, px)) in out_row.chunks_exact_mut(3).zip(in_row).enumerate() {
                let g = (g_t * (row_gain + slope * x as f64)) as f32;
                for (o, &p) in o.iter_mut().zip(px) {
                    let mut val = p * g;
                    if sigma > 0.0 {
                        val += sigma * irwin_hall_normal(&mut rng);
                    }
                    // float-to-int casts saturate: this is round-half-up clamped to 0..=255
                    *o = (val + 0.5) as u8;
                }
            }
        }
        img
    }
}

/// Encodes an image as PNG or JPEG.
pub fn encode_image(image: &RgbImage, encoding: ImageEncoding) -> Vec<u8> {
    let mut out = Vec::new();
    let (w, h) = image.dimensions();
    let result = match encoding {
        ImageEncoding::Png => PngEncoder::new(&mut out).write_image(image.as_raw(), w, h, ExtendedColorType::Rgb8),
        ImageEncoding::Jpeg { quality } => {
            JpegEncoder::new_with_quality(&mut out, quality).write_image(image.as_raw(), w, h, ExtendedColorType::Rgb8)
        }
    };
    // In-memory encoding of an 8-bit RGB buffer whose size matches its dimensions cannot
    // fail for the sizes `validate` admits (1..=65535, JPEG's limit).
    result.expect("in-memory encoding of a valid RGB image");
    out
}

fn validate(c: &RenderConfig) -> Result<(), RenderError> {
    let bad = |m: &str| Err(RenderError::InvalidConfig(m.to_string()));
    if c.width == 0 || c.height == 0 || c.width > 65535 || c.height > 65535 {
        return bad("width and height must be 1..=65535");
    }
    if !(c.target.radius_mm > 0.0 && c.end_effector.radius_mm > 0.0) {
        return bad("sphere radii must be positive");
    }
    if !(1..=16).contains(&c.supersample) {
        return bad("supersample must be 1..=16");
    }
    if let ImageEncoding::Jpeg { quality } = c.encoding
        && !(1..=100).contains(&quality)
    {
        return bad("JPEG quality must be 1..=100");
    }
    if !(c.noise_sigma >= 0.0 && c.noise_sigma.is_finite()) {
        return bad("noise_sigma must be finite and non-negative");
    }
    if c.clutter.count > 0
        && (c.clutter.palette.is_empty()
            || !(c.clutter.min_radius_px > 0.0 && c.clutter.max_radius_px >= c.clutter.min_radius_px))
    {
        return bad("clutter needs a palette and 0 < min_radius_px <= max_radius_px");
    }
    Ok(())
}

/// Ray–sphere intersection: distance along unit ray `d` from the camera centre to the
/// nearer hit, if any.
fn hit(s: &SphereFrame, d: &Vector3<f64>) -> Option<f64> {
    let b = d.dot(&s.rel);
    let disc = b * b - s.c_minus_r2;
    if disc < 0.0 {
        return None;
    }
    let t = b - disc.sqrt();
    (t > 0.0).then_some(t)
}

/// Approximately standard normal: the centred, scaled sum of four 16-bit uniforms from
/// one 64-bit draw (Irwin–Hall, variance exactly 1 up to 2⁻³², bounded at ±√12).
fn irwin_hall_normal(rng: &mut SimRng) -> f32 {
    let x = rng.next_u64();
    let s = (x & 0xFFFF) + ((x >> 16) & 0xFFFF) + ((x >> 32) & 0xFFFF) + (x >> 48);
    // each term: mean 32767.5, variance (65536² − 1)/12
    const SCALE: f64 = 1.0 / (65536.0 * 0.577_350_269_189_625_8);
    ((s as f64 - 131_070.0) * SCALE) as f32
}

fn marker_truth(projected: Option<PixelUv>, s: &SphereFrame, cov: &Coverage) -> MarkerTruth {
    let area = s.outline_area_centroid.map(|(a, _)| a);
    let visible_centroid =
        (cov.visible > 0.0).then(|| PixelUv::new(cov.visible_u / cov.visible, cov.visible_v / cov.visible));
    let hidden = (cov.unoccluded - cov.visible).max(0.0);
    let occluded = hidden > 1e-9;
    let visibility = if cov.visible <= 0.0 {
        Visibility::NotVisible
    } else {
        let (outside, hidden_fraction) = match area {
            Some(a) if a > 0.0 => ((1.0 - cov.unoccluded / a).clamp(0.0, 1.0), (hidden / a).clamp(0.0, 1.0)),
            _ => (1.0, 0.0),
        };
        match (s.clipped, occluded) {
            (false, false) => Visibility::Full,
            (false, true) => Visibility::Occluded { hidden_fraction },
            (true, false) => Visibility::Clipped {
                outside_fraction: outside,
            },
            (true, true) => Visibility::ClippedAndOccluded {
                outside_fraction: outside,
                hidden_fraction,
            },
        }
    };
    MarkerTruth {
        projected_centre: projected,
        silhouette_centroid: s.outline_area_centroid.map(|(_, c)| c),
        silhouette_area_px: area,
        visible_centroid,
        visible_area_px: cov.visible,
        visibility,
    }
}

impl CameraRaster {
    fn build(rig: &StereoRig, config: &RenderConfig, seed: u64, side: Side) -> Self {
        let (w, h) = (config.width as usize, config.height as usize);
        let centre_rig = rig.rig_from_camera(side, &Vector3::zeros());
        let col = |e: Vector3<f64>| rig.rig_from_camera(side, &e) - centre_rig;
        let rig_from_cam = Matrix3::from_columns(&[col(Vector3::x()), col(Vector3::y()), col(Vector3::z())]);
        let mut cam = Self {
            side,
            centre_rig,
            rig_from_cam,
            rays: Vec::with_capacity(w * h),
            pixel_angle: 0.0,
            background: Vec::new(),
            clutter: Vec::new(),
        };
        for y in 0..h {
            for x in 0..w {
                let r = cam
                    .ray_at(rig, x as f64, y as f64)
                    .unwrap_or(Vector3::new(f64::NAN, f64::NAN, f64::NAN));
                cam.rays.push(r);
            }
        }
        // chord between unit vectors ≥ angle·(1 − angle²/24): for sub-milliradian
        // angles the chord is the angle
        let mut max_angle: f64 = 0.0;
        for y in 0..h {
            for x in 0..w {
                let r = cam.rays[y * w + x];
                if x + 1 < w {
                    let c = (cam.rays[y * w + x + 1] - r).norm();
                    if c.is_finite() {
                        max_angle = max_angle.max(c);
                    }
                }
                if y + 1 < h {
                    let c = (cam.rays[(y + 1) * w + x] - r).norm();
                    if c.is_finite() {
                        max_angle = max_angle.max(c);
                    }
                }
            }
        }
        cam.pixel_angle = if max_angle > 0.0 { max_angle } else { 1e-3 };
        let side_k = match side {
            Side::Left => 0,
            Side::Right => 1,
        };
        cam.background = background_texture(
            &config.background,
            w,
            h,
            &mut SimRng::stream(seed ^ BACKGROUND_SALT, side_k),
        );
        cam.clutter = clutter_slots(&config.clutter, w, h, &mut SimRng::stream(seed ^ CLUTTER_SALT, side_k));
        cam
    }

    /// Unit viewing ray through pixel position (u, v), rig frame.
    fn ray_at(&self, rig: &StereoRig, u: f64, v: f64) -> Option<Vector3<f64>> {
        let c = rig.camera(self.side);
        let (x, y) = undistort_normalised(c, (u - c.u0) / c.ku, (v - c.v0) / c.kv)?;
        Some(self.rig_from_cam * Vector3::new(x, y, 1.0).normalize())
    }
}

fn background_texture(style: &BackgroundStyle, w: usize, h: usize, rng: &mut SimRng) -> Vec<[f32; 3]> {
    const WAVES: usize = 4;
    let waves: Vec<(f64, f64, f64)> = (0..WAVES)
        .map(|_| {
            let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
            let lambda = style.texture_wavelength_px.max(1.0) * rng.uniform_in(0.6, 1.4);
            let k = std::f64::consts::TAU / lambda;
            let phase = rng.uniform_in(0.0, std::f64::consts::TAU);
            (k * angle.cos(), k * angle.sin(), phase)
        })
        .collect();
    // each wave has variance 1/2, so the sum of WAVES has WAVES/2
    let amp = style.texture_sigma / (WAVES as f64 / 2.0).sqrt();
    let base = style.rgb.map(|c| c as f64);
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let t = if amp != 0.0 {
                amp * waves
                    .iter()
                    .map(|(kx, ky, p)| (kx * x as f64 + ky * y as f64 + p).sin())
                    .sum::<f64>()
            } else {
                0.0
            };
            out.push(base.map(|b| (b + t) as f32));
        }
    }
    out
}

fn clutter_slots(cfg: &ClutterConfig, w: usize, h: usize, rng: &mut SimRng) -> Vec<ClutterSlot> {
    if cfg.palette.is_empty() {
        return Vec::new();
    }
    (0..cfg.count)
        .map(|i| {
            let a = rng.uniform_in(cfg.min_radius_px, cfg.max_radius_px.max(cfg.min_radius_px));
            let b = a * rng.uniform_in(0.6, 1.0);
            let angle = rng.uniform_in(0.0, std::f64::consts::PI);
            let bright = rng.uniform_in(0.95, 1.03);
            let rgb = cfg.palette[i % cfg.palette.len()].map(|c| (c as f64 * bright).min(255.0) as f32);
            let m = a + 1.0;
            let candidates = (0..cfg.candidate_positions.max(1))
                .map(|_| {
                    (
                        rng.uniform_in(m.min(w as f64 / 2.0), (w as f64 - m).max(w as f64 / 2.0)),
                        rng.uniform_in(m.min(h as f64 / 2.0), (h as f64 - m).max(h as f64 / 2.0)),
                    )
                })
                .collect();
            ClutterSlot {
                candidates,
                a,
                b,
                angle,
                rgb,
            }
        })
        .collect()
}

/// Draws the clutter blobs that can be placed clear of the markers; returns them.
fn draw_clutter(
    buffer: &mut [[f32; 3]],
    w: usize,
    h: usize,
    cam: &CameraRaster,
    spheres: &[SphereFrame],
    cfg: &ClutterConfig,
) -> Vec<ClutterBlob> {
    let mut drawn = Vec::new();
    for slot in &cam.clutter {
        let clear = |&(cx, cy): &(f64, f64)| {
            spheres.iter().all(|s| match (s.drawable, s.bound) {
                (true, Some((c, r))) => (cx - c.u).hypot(cy - c.v) > r + slot.a + cfg.clearance_px,
                _ => true,
            })
        };
        let Some(&(cx, cy)) = slot.candidates.iter().find(|p| clear(p)) else {
            continue;
        };
        let (sa, ca) = slot.angle.sin_cos();
        let ext = slot.a + 1.5;
        let x0 = (cx - ext).floor().max(0.0) as usize;
        let x1 = ((cx + ext).ceil() as usize).min(w - 1);
        let y0 = (cy - ext).floor().max(0.0) as usize;
        let y1 = ((cy + ext).ceil() as usize).min(h - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                let (p, q) = (dx * ca + dy * sa, -dx * sa + dy * ca);
                let (pa, qb) = (p / slot.a, q / slot.b);
                let rho = (pa * pa + qb * qb).sqrt();
                let coverage = if rho < 0.5 {
                    1.0
                } else {
                    // signed distance to the boundary ≈ (ρ − 1)/|∇ρ|
                    let grad = ((p / (slot.a * slot.a)).powi(2) + (q / (slot.b * slot.b)).powi(2)).sqrt() / rho;
                    (0.5 - (rho - 1.0) / grad).clamp(0.0, 1.0)
                };
                if coverage <= 0.0 {
                    continue;
                }
                // mild darkening towards the rim, like a matte bump
                let shade = (1.0 - 0.06 * rho.min(1.0).powi(2)) as f32;
                let cov = coverage as f32;
                let px = &mut buffer[y * w + x];
                for (p, &c) in px.iter_mut().zip(&slot.rgb) {
                    *p = *p * (1.0 - cov) + c * shade * cov;
                }
            }
        }
        drawn.push(ClutterBlob {
            centre: PixelUv::new(cx, cy),
            semi_major_px: slot.a,
            semi_minor_px: slot.b,
            angle_rad: slot.angle,
            rgb: slot.rgb.map(|c| c.round() as u8),
        });
    }
    drawn
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::silhouette::ideal_silhouette_ellipse;

    const BEHIND: Vector3<f64> = Vector3::new(0.0, 0.0, -500.0);

    /// Coverage of each pixel by a flat-shaded sphere of colour `a` over a uniform
    /// background `bg`: the pixel is cov·a + (1 − cov)·bg, so cov is its projection on
    /// a − bg.
    fn coverage_map(img: &RgbImage, a: [u8; 3], bg: [u8; 3]) -> Vec<(f64, f64, f64)> {
        let d: Vec<f64> = (0..3).map(|c| a[c] as f64 - bg[c] as f64).collect();
        let dd: f64 = d.iter().map(|x| x * x).sum();
        img.enumerate_pixels()
            .filter_map(|(x, y, p)| {
                let cov = (0..3).map(|c| (p[c] as f64 - bg[c] as f64) * d[c]).sum::<f64>() / dd;
                (cov > 0.02).then_some((x as f64, y as f64, cov.min(1.0)))
            })
            .collect()
    }

    /// (area, centroid) weighted by coverage, and the same for the binary mask cov ≥ ½.
    fn measure(cov: &[(f64, f64, f64)]) -> ((f64, PixelUv), (f64, PixelUv)) {
        let wsum = |f: &dyn Fn(f64) -> f64| {
            let (mut a, mut u, mut v) = (0.0, 0.0, 0.0);
            for &(x, y, c) in cov {
                let w = f(c);
                a += w;
                u += w * x;
                v += w * y;
            }
            (a, PixelUv::new(u / a, v / a))
        };
        (wsum(&|c| c), wsum(&|c| if c >= 0.5 { 1.0 } else { 0.0 }))
    }

    fn flat_renderer(rig: &StereoRig) -> StereoRenderer {
        StereoRenderer::new(rig, RenderConfig::flat(), 1).unwrap()
    }

    #[test]
    fn centred_sphere_area_is_pi_ku_r_over_z_squared() {
        let rig = StereoRig::paper_nominal();
        let mut r = flat_renderer(&rig);
        let pair = r.render_pair(Vector3::new(-75.0, 0.0, 1500.0), BEHIND, 0);
        let cfg = r.config().clone();
        let cov = coverage_map(&pair.left, cfg.target.rgb, cfg.background.rgb);
        let ((area, c), (bin_area, _)) = measure(&cov);
        let expected = std::f64::consts::PI * (1000.0 * 35.0 / 1500.0f64).powi(2);
        // π(kuR/Z)² differs from the exact πku²tan²β by (R/Z)² ≈ 0.05 %; 4×4
        // supersampling leaves ±1/32 coverage errors on ~150 edge pixels that mostly
        // cancel (≪ 0.5 %); 8-bit rounding is ±0.5/190 per edge pixel; the binary mask
        // adds up to ±½ px per edge pixel, random along the rim (≈ 1 %)
        assert!((area / expected - 1.0).abs() < 0.005, "{area} vs {expected}");
        assert!((bin_area / expected - 1.0).abs() < 0.02, "{bin_area} vs {expected}");
        assert!(c.distance(&PixelUv::new(320.0, 240.0)) < 0.02, "{c:?}");
        let t = pair.truth.target.left;
        assert_eq!(t.visibility, Visibility::Full);
        assert!((t.visible_area_px / expected - 1.0).abs() < 0.005);
        assert!((t.silhouette_area_px.unwrap() / expected - 1.0).abs() < 0.001);
    }

    #[test]
    fn off_axis_centroid_matches_the_analytic_ellipse() {
        let mut rig = StereoRig::paper_nominal();
        rig.right.yaw_rad = -0.03;
        let mut r = flat_renderer(&rig);
        let cfg = r.config().clone();
        for p in [Vector3::new(40.0, 30.0, 1500.0), Vector3::new(200.0, -120.0, 1000.0)] {
            let pair = r.render_pair(p, BEHIND, 0);
            for side in Side::BOTH {
                let e =
                    ideal_silhouette_ellipse(rig.camera(side), &rig.camera_from_rig(side, &p), cfg.target.radius_mm)
                        .unwrap();
                let cov = coverage_map(pair.image(side), cfg.target.rgb, cfg.background.rgb);
                let ((area, c), (_, cb)) = measure(&cov);
                // coverage weighting is unbiased up to the 1/16 supersampling steps, which
                // average out over the rim (≪ 0.03 px); the binary mask's ±½ px edge
                // decisions do not cancel as well (~0.05 px for a 25-px radius)
                assert!(c.distance(&e.centroid) < 0.03, "{side:?} {c:?} vs {:?}", e.centroid);
                assert!(cb.distance(&e.centroid) < 0.1, "{side:?} {cb:?} vs {:?}", e.centroid);
                assert!((area / e.area_px - 1.0).abs() < 0.005);
                let t = pair.truth.target.side(side);
                assert!(t.silhouette_centroid.unwrap().distance(&e.centroid) < 1e-3);
                assert!(t.visible_centroid.unwrap().distance(&e.centroid) < 0.03);
            }
        }
    }

    #[test]
    fn distorted_corner_sphere_sits_where_project_side_says() {
        let mut rig = StereoRig::paper_nominal();
        rig.left.k1 = -0.15;
        rig.right.k1 = -0.15;
        let mut r = flat_renderer(&rig);
        let cfg = r.config().clone();
        // camera-1 point (420, 285, 1500): distorted pixel ≈ (595, 427), 23 px radius,
        // clear of the corner at (639, 479)
        let p = Vector3::new(345.0, 285.0, 1500.0);
        let pair = r.render_pair(p, BEHIND, 0);
        let projected = rig.project_side(Side::Left, &p).unwrap();
        assert!(projected.u > 580.0 && projected.v > 415.0, "{projected:?}");
        let cov = coverage_map(&pair.left, cfg.target.rgb, cfg.background.rgb);
        let ((_, c), _) = measure(&cov);
        let t = pair.truth.target.left;
        assert_eq!(t.visibility, Visibility::Full);
        // rendered vs the exact outline's centroid: supersampling only (≪ 0.05 px)
        assert!(c.distance(&t.silhouette_centroid.unwrap()) < 0.05);
        // rendered vs the projected centre: the silhouette centroid lies outward by about
        // ku β² tanφ sec²φ ≈ 1000 · 0.0233² · 0.34 · 1.12 ≈ 0.2 px, a little less after
        // the barrel distortion squeezes the outer rim
        let off = c.distance(&projected);
        eprintln!("distorted corner: centroid {c:?}, projected {projected:?}, off {off:.3} px");
        assert!(off < 0.5, "{off}");
    }

    fn lens_area(r1: f64, r2: f64, d: f64) -> f64 {
        let a1 = r1 * r1 * ((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1)).acos();
        let a2 = r2 * r2 * ((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2)).acos();
        let k = ((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)).sqrt() / 2.0;
        a1 + a2 - k
    }

    #[test]
    fn nearer_sphere_occludes_the_farther() {
        let rig = StereoRig::paper_nominal();
        let mut r = flat_renderer(&rig);
        let cfg = r.config().clone();
        let target = Vector3::new(-75.0, 0.0, 1500.0); // centred in camera 1
        let mark = Vector3::new(-52.5, 0.0, 900.0); // 25 px to the right, nearer
        let pair = r.render_pair(target, mark, 0);
        let px = |u: u32, v: u32| pair.left.get_pixel(u, v).0;
        assert_eq!(px(320, 240), cfg.target.rgb);
        assert_eq!(px(340, 240), cfg.end_effector.rgb); // inside both: red wins
        let tl = pair.truth.target.left;
        let el = pair.truth.end_effector.left;
        assert_eq!(el.visibility, Visibility::Full);
        let (r1, r2) = (1000.0 * 35.0 / 1500.0, 1000.0 * 18.0 / 900.0);
        let expected = lens_area(r1, r2, 25.0) / (std::f64::consts::PI * r1 * r1);
        match tl.visibility {
            // the silhouettes are discs to 0.1 %, their centres within 0.1 px of the
            // projected centres, which moves the lens area by < 2 %
            Visibility::Occluded { hidden_fraction } => {
                assert!(
                    (hidden_fraction / expected - 1.0).abs() < 0.03,
                    "{hidden_fraction} vs {expected}"
                )
            }
            v => panic!("{v:?}"),
        }
        // the visible centroid moves away from the occluder; the whole-silhouette one
        // does not
        assert!(tl.visible_centroid.unwrap().u < 319.0);
        assert!(tl.silhouette_centroid.unwrap().distance(&PixelUv::new(320.0, 240.0)) < 1e-3);
        // swapped depths: the target hides the mark, partly (25 px off centre, 7.2 px
        // radius) or wholly (15 px off centre)
        let pair = r.render_pair(target, Vector3::new(-12.5, 0.0, 2500.0), 0);
        assert_eq!(pair.left.get_pixel(335, 240).0, cfg.target.rgb);
        assert!(
            matches!(pair.truth.end_effector.left.visibility, Visibility::Occluded { .. }),
            "{:?}",
            pair.truth.end_effector.left.visibility
        );
        assert_eq!(pair.truth.target.left.visibility, Visibility::Full);
        let pair = r.render_pair(target, Vector3::new(-37.5, 0.0, 2500.0), 0);
        assert_eq!(pair.left.get_pixel(335, 240).0, cfg.target.rgb);
        assert_eq!(pair.truth.end_effector.left.visibility, Visibility::NotVisible);
    }

    #[test]
    fn clipping_and_invisibility_are_reported() {
        let rig = StereoRig::paper_nominal();
        let mut r = flat_renderer(&rig);
        // centred on camera 1's right border u = 639.5: half outside
        let pair = r.render_pair(Vector3::new(404.25, 0.0, 1500.0), BEHIND, 0);
        match pair.truth.target.left.visibility {
            Visibility::Clipped { outside_fraction } => {
                assert!((outside_fraction - 0.5).abs() < 0.01, "{outside_fraction}")
            }
            v => panic!("{v:?}"),
        }
        let e = pair.truth.end_effector.left;
        assert_eq!(e.visibility, Visibility::NotVisible);
        assert!(e.projected_centre.is_none() && e.visible_centroid.is_none());
        assert!(pair.truth.projected_centres().is_none());
        // far off to the side: in front but outside the image
        let pair = r.render_pair(Vector3::new(3000.0, 0.0, 1500.0), BEHIND, 0);
        assert_eq!(pair.truth.target.left.visibility, Visibility::NotVisible);
        assert!(pair.truth.target.left.projected_centre.is_some());
    }

    #[test]
    fn typical_geometry_centroid_offsets() {
        let rig = StereoRig::paper_nominal();
        let mut r = flat_renderer(&rig);
        let (target, mark) = (Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0));
        let pair = r.render_pair(target, mark, 0);
        for (name, p, radius, truth) in [
            ("target", target, 35.0, &pair.truth.target),
            ("mark", mark, 18.0, &pair.truth.end_effector),
        ] {
            for side in Side::BOTH {
                let t = truth.side(side);
                let (pc, sc) = (t.projected_centre.unwrap(), t.silhouette_centroid.unwrap());
                let off = sc.distance(&pc);
                // small-angle form of sin2φ/(cos2φ + cos2β) − tanφ
                let c = rig.camera_from_rig(side, &p);
                let tan_phi = c.x.hypot(c.y) / c.z;
                let beta = (radius / c.norm()).asin();
                let approx = 1000.0 * beta * beta * tan_phi * (1.0 + tan_phi * tan_phi);
                eprintln!(
                    "{name} {side:?}: projected ({:.3}, {:.3}) silhouette ({:.3}, {:.3}) \
                     visible ({:.3}, {:.3}) offset {off:.4} px (approx {approx:.4})",
                    pc.u,
                    pc.v,
                    sc.u,
                    sc.v,
                    t.visible_centroid.unwrap().u,
                    t.visible_centroid.unwrap().v
                );
                assert!((off / approx - 1.0).abs() < 0.05, "{off} vs {approx}");
                assert!(off < 0.2);
                assert_eq!(t.visibility, Visibility::Full);
                assert!(t.visible_centroid.unwrap().distance(&sc) < 0.03);
            }
        }
    }

    fn busy_config() -> RenderConfig {
        RenderConfig {
            clutter: ClutterConfig {
                count: 9,
                ..ClutterConfig::default()
            },
            ramp: LightingRamp {
                spatial_amplitude: 0.2,
                temporal_amplitude: 0.1,
                temporal_period_frames: 50.0,
                ..LightingRamp::default()
            },
            ..RenderConfig::default()
        }
    }

    #[test]
    fn same_seed_same_bytes() {
        let rig = StereoRig::paper_nominal();
        let (t, q) = (Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0));
        let mut a = StereoRenderer::new(&rig, busy_config(), 7).unwrap();
        let mut b = StereoRenderer::new(&rig, busy_config(), 7).unwrap();
        let mut c = StereoRenderer::new(&rig, busy_config(), 8).unwrap();
        let a1 = a.render_pair(t, q, 1);
        let a2 = a.render_pair(t, q, 2);
        let b2 = b.render_pair(t, q, 2);
        let c2 = c.render_pair(t, q, 2);
        assert_eq!(a.encode(&a2.left), b.encode(&b2.left));
        assert_eq!(a.encode(&a2.right), b.encode(&b2.right));
        assert_eq!(a2.truth, b2.truth);
        assert_ne!(a1.left.as_raw(), a2.left.as_raw()); // fresh noise each frame
        assert_ne!(a2.left.as_raw(), c2.left.as_raw()); // another seed
        let again = a.render_pair(t, q, 1);
        assert_eq!(again.left.as_raw(), a1.left.as_raw());
    }

    #[test]
    fn jpeg_round_trip() {
        let rig = StereoRig::paper_nominal();
        let cfg = RenderConfig {
            encoding: ImageEncoding::Jpeg { quality: 90 },
            ..busy_config()
        };
        let mut r = StereoRenderer::new(&rig, cfg, 3).unwrap();
        let pair = r.render_pair(Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0), 0);
        let jpg = r.encode(&pair.left);
        let png = encode_image(&pair.left, ImageEncoding::Png);
        assert_eq!(&jpg[..2], &[0xFF, 0xD8]);
        // a mostly smooth 640×480 frame with σ = 2 noise: tens of kB at q 90, well
        // below the lossless PNG
        assert!(
            jpg.len() > 5_000 && jpg.len() < png.len(),
            "{} vs {}",
            jpg.len(),
            png.len()
        );
        let back = image::load_from_memory(&jpg).unwrap().to_rgb8();
        assert_eq!(back.dimensions(), pair.left.dimensions());
        let mad = back
            .as_raw()
            .iter()
            .zip(pair.left.as_raw())
            .map(|(&a, &b)| (a as f64 - b as f64).abs())
            .sum::<f64>()
            / back.as_raw().len() as f64;
        assert!(mad < 3.0, "{mad}");
        let png_back = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(png_back.as_raw(), pair.left.as_raw());
    }

    fn hue_deg(p: [u8; 3]) -> f64 {
        let [r, g, b] = p.map(|c| c as f64);
        let (mx, mn) = (r.max(g).max(b), r.min(g).min(b));
        if mx - mn < 1e-9 {
            return 0.0;
        }
        let h = if mx == r {
            (g - b) / (mx - mn)
        } else if mx == g {
            2.0 + (b - r) / (mx - mn)
        } else {
            4.0 + (r - g) / (mx - mn)
        };
        (h * 60.0).rem_euclid(360.0)
    }

    #[test]
    fn clutter_blobs_have_the_right_hues_and_keep_clear() {
        let rig = StereoRig::paper_nominal();
        let cfg = RenderConfig {
            clutter: ClutterConfig {
                count: 9,
                ..ClutterConfig::default()
            },
            noise_sigma: 0.0,
            ..RenderConfig::default()
        };
        let mut r = StereoRenderer::new(&rig, cfg, 11).unwrap();
        let pair = r.render_pair(Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0), 0);
        for side in Side::BOTH {
            let blobs = match side {
                Side::Left => &pair.truth.clutter_left,
                Side::Right => &pair.truth.clutter_right,
            };
            assert!(blobs.len() >= 6, "{side:?}: {}", blobs.len());
            let (mut orange, mut brown, mut white) = (0, 0, 0);
            for b in blobs {
                let p = pair
                    .image(side)
                    .get_pixel(b.centre.u.round() as u32, b.centre.v.round() as u32)
                    .0;
                // blob centre: the blob's colour (rim darkening is < 1 % within ½ px
                // of the centre), unless a later blob overlaps it
                let h = hue_deg(p);
                let (mx, mn) = (*p.iter().max().unwrap(), *p.iter().min().unwrap());
                if mn > 200 {
                    white += 1;
                } else if (20.0..30.0).contains(&h) && mx > 200 {
                    orange += 1; // (230, 120, 30): hue 27°
                } else if (15.0..30.0).contains(&h) && mx < 140 {
                    brown += 1; // (120, 70, 40): hue 22.5°
                }
                for m in [&pair.truth.target, &pair.truth.end_effector] {
                    let c = m.side(side).silhouette_centroid.unwrap();
                    let rad = (m.side(side).silhouette_area_px.unwrap() / std::f64::consts::PI).sqrt();
                    assert!(b.centre.distance(&c) > rad + b.semi_major_px + 5.0);
                }
            }
            assert!(orange >= 1 && brown >= 1 && white >= 1, "{orange} {brown} {white}");
            // the markers themselves are untouched by clutter
            let t = pair.truth.target.side(side).projected_centre.unwrap();
            let p = pair.image(side).get_pixel(t.u.round() as u32, t.v.round() as u32).0;
            assert!(p[0] > 150 && p[1] > 120 && p[2] < 60, "{p:?}");
        }
    }

    #[test]
    fn spatial_ramp_spans_plus_minus_a() {
        let rig = StereoRig::paper_nominal();
        let cfg = RenderConfig {
            ramp: LightingRamp {
                spatial_amplitude: 0.2,
                ..LightingRamp::default()
            },
            ..RenderConfig::flat()
        };
        let mut r = StereoRenderer::new(&rig, cfg, 1).unwrap();
        let pair = r.render_pair(BEHIND, BEHIND, 0);
        assert_eq!(pair.left.get_pixel(0, 100).0, [88; 3]); // 110 · 0.8
        assert_eq!(pair.left.get_pixel(639, 100).0, [132; 3]); // 110 · 1.2
    }

    #[test]
    fn config_defaults_fill_missing_fields() {
        let cfg: RenderConfig =
            toml::from_str("width = 320\nnoise_sigma = 0.5\n[encoding]\nformat = \"jpeg\"\nquality = 85\n").unwrap();
        assert_eq!((cfg.width, cfg.height), (320, 480));
        assert_eq!(cfg.encoding, ImageEncoding::Jpeg { quality: 85 });
        assert_eq!(cfg.target, RenderConfig::default().target);
        let json = serde_json::to_string(&RenderConfig::default()).unwrap();
        assert_eq!(
            serde_json::from_str::<RenderConfig>(&json).unwrap(),
            RenderConfig::default()
        );
        assert!(
            StereoRenderer::new(
                &StereoRig::paper_nominal(),
                RenderConfig {
                    width: 0,
                    ..RenderConfig::default()
                },
                0
            )
            .is_err()
        );
    }

    #[test]
    fn render_time_per_pair() {
        // timing only, not asserted (debug build, shared machine)
        let rig = StereoRig::paper_nominal();
        let t0 = std::time::Instant::now();
        let mut r = StereoRenderer::new(&rig, busy_config(), 5).unwrap();
        let build = t0.elapsed();
        let n = 5;
        let t1 = std::time::Instant::now();
        for k in 0..n {
            let _ = r.render_pair(
                Vector3::new(40.0, 30.0, 1500.0),
                Vector3::new(-150.0 + k as f64, 120.0, 900.0),
                k,
            );
        }
        let per = t1.elapsed() / n as u32;
        eprintln!("renderer build {build:?}, render_pair {per:?} per pair");
    }
}
