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
//!
//! The parts: `config` (how a pair looks), `scene` (the rays of each camera and the
//! spheres prepared for a frame), `raster` (background, clutter, shading, supersampling,
//! ramp and noise), `truth` (what is where: projected centres, the analytic silhouette
//! centroid and area, clipping, occlusion and the visible centroid).

mod config;
mod interlace;
mod photo;
mod raster;
mod scene;
mod truth;

use image::RgbImage;
use nalgebra::Vector3;

use self::config::validate;
pub use self::config::{
    BackgroundStyle, ChromaSampling, ClutterConfig, DistractorSphere, ImageEncoding, LightStyle, LightingRamp,
    RenderConfig, RenderError, SphereStyle, Swing,
};
pub use self::interlace::weave;
pub use self::photo::{BUNDLED_PHOTOS, PhotoBackground};
use self::scene::{CameraRaster, prepare_sphere};
use self::truth::marker_truth;
pub use self::truth::{ClutterBlob, FrameTruth, MarkerTruth, StereoMarkerTruth, Visibility};
use crate::rig::{Side, StereoRig};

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

/// One camera's image of a pair with the truth of what it shows.
struct SideRender {
    image: RgbImage,
    target: MarkerTruth,
    end_effector: MarkerTruth,
    clutter: Vec<ClutterBlob>,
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

/// Salts of the renderer's seed for its three random streams.
const NOISE_SALT: u64 = 0x6E6F_6973_6553_414C;
const BACKGROUND_SALT: u64 = 0x6267_7465_7874_7572;
const CLUTTER_SALT: u64 = 0x636C_7574_7465_7221;

impl StereoRenderer {
    /// A renderer for `rig` with `config`; `seed` fixes the background texture, the
    /// clutter and the noise sequence. Builds the per-pixel ray tables of both cameras.
    pub fn new(rig: &StereoRig, config: RenderConfig, seed: u64) -> Result<Self, RenderError> {
        validate(&config)?;
        let photo = config
            .photo
            .as_ref()
            .map(|p| p.load().map(|img| (img, p.depth_mm)))
            .transpose()?;
        let photo = photo.as_ref().map(|(img, z)| (img, *z));
        let cams = [
            CameraRaster::build(rig, &config, seed, Side::Left, photo),
            CameraRaster::build(rig, &config, seed, Side::Right, photo),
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

    /// Camera `side`'s background as drawn behind the spheres (texture or photograph),
    /// before the lighting ramp and the noise.
    pub fn background(&self, side: Side) -> RgbImage {
        let cam = &self.cams[side.index()];
        let (w, h) = (self.config.width, self.config.height);
        RgbImage::from_fn(w, h, |x, y| {
            let p = cam.background[(y * w + x) as usize];
            image::Rgb(p.map(|c| (c + 0.5) as u8))
        })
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
        self.render_exposed_pair(target_rig_mm, &[end_effector_rig_mm], end_effector_rig_mm, frame_index)
    }

    /// [`Self::render_pair`] with the end-effector moving while the shutter is open: the
    /// light of its positions `exposure_rig_mm` (sampled evenly over the exposure, rig
    /// frame, mm) integrated, each sample weighted alike, before the sensor noise and the
    /// quantisation (motion blur). The truth's projected centre is `mid_rig_mm`'s (the
    /// exposure's mid time); its silhouette and visible centroids and areas the mean of the
    /// samples'. One sample is [`Self::render_pair`] exactly.
    pub fn render_exposed_pair(
        &mut self,
        target_rig_mm: Vector3<f64>,
        exposure_rig_mm: &[Vector3<f64>],
        mid_rig_mm: Vector3<f64>,
        frame_index: u64,
    ) -> RenderedPair {
        let exposure = if exposure_rig_mm.is_empty() {
            std::slice::from_ref(&mid_rig_mm)
        } else {
            exposure_rig_mm
        };
        let left = self.render_side(0, target_rig_mm, exposure, mid_rig_mm, frame_index);
        let right = self.render_side(1, target_rig_mm, exposure, mid_rig_mm, frame_index);
        RenderedPair {
            left: left.image,
            right: right.image,
            truth: FrameTruth {
                frame_index,
                target: StereoMarkerTruth {
                    left: left.target,
                    right: right.target,
                },
                end_effector: StereoMarkerTruth {
                    left: left.end_effector,
                    right: right.end_effector,
                },
                clutter_left: left.clutter,
                clutter_right: right.clutter,
            },
        }
    }

    /// Encodes an image per the configuration's [`ImageEncoding`].
    pub fn encode(&self, image: &RgbImage) -> Vec<u8> {
        encode_image(image, self.config.encoding)
    }

    /// Renders camera `k`'s image of the target at `target` and the end-effector over
    /// its `exposure` positions (at `mid` for the truth's projected centre): each sample
    /// composed in the working buffer, the buffers averaged when there are several.
    fn render_side(
        &mut self,
        k: usize,
        target_centre: Vector3<f64>,
        exposure: &[Vector3<f64>],
        mid: Vector3<f64>,
        frame_index: u64,
    ) -> SideRender {
        let side = self.cams[k].side;
        let first = exposure.first().copied().unwrap_or(mid);
        let (target, first_ee, clutter) = self.compose_side(k, &[target_centre, first], frame_index);
        if exposure.len() <= 1 {
            return SideRender {
                image: self.finish(side, frame_index),
                target,
                end_effector: first_ee,
                clutter,
            };
        }
        let mut sum = self.buffer.clone();
        let mut ees = vec![first_ee];
        for q in &exposure[1..] {
            let (_, ee, _) = self.compose_side(k, &[target_centre, *q], frame_index);
            ees.push(ee);
            for (acc, px) in sum.iter_mut().zip(&self.buffer) {
                for (a, &p) in acc.iter_mut().zip(px) {
                    *a += p;
                }
            }
        }
        let w = 1.0 / exposure.len() as f32;
        for (dst, acc) in self.buffer.iter_mut().zip(sum) {
            *dst = acc.map(|a| a * w);
        }
        let end_effector = truth::mean_truth(&ees, self.rig.project_side(side, &mid));
        SideRender {
            image: self.finish(side, frame_index),
            target,
            end_effector,
            clutter,
        }
    }

    /// Composes camera `k`'s scene with the spheres at `centres` (target, end-effector)
    /// in the working buffer (before the ramp and the noise); the two markers' truth and
    /// the clutter drawn.
    fn compose_side(
        &mut self,
        k: usize,
        centres: &[Vector3<f64>; 2],
        frame_index: u64,
    ) -> (MarkerTruth, MarkerTruth, Vec<ClutterBlob>) {
        let cam = &self.cams[k];
        let side = cam.side;
        let (w, h) = (self.config.width as usize, self.config.height as usize);
        let styles = [self.config.target, self.config.end_effector];
        let spheres: Vec<_> = (0..2)
            .map(|i| prepare_sphere(&self.rig, cam, &centres[i], &styles[i], (w as f64, h as f64)))
            .collect();

        let distractors: Vec<_> = self
            .config
            .distractors
            .iter()
            .filter_map(|d| {
                let c = d.centre_at(frame_index)?;
                let style = SphereStyle {
                    radius_mm: d.radius_mm,
                    rgb: d.rgb,
                };
                Some(prepare_sphere(
                    &self.rig,
                    cam,
                    &Vector3::from(c),
                    &style,
                    (w as f64, h as f64),
                ))
            })
            .collect();

        self.buffer.copy_from_slice(&cam.background);
        let clutter = raster::draw_clutter(&mut self.buffer, w, h, cam, &spheres, &self.config.clutter);
        // The distractors behind the markers, two at a time (the sphere pass draws two).
        for pair in distractors.chunks(2) {
            self.draw_spheres(k, pair);
        }
        let coverage = self.draw_spheres(k, &spheres);

        let [target, end_effector] = [0, 1].map(|i| {
            marker_truth(
                self.rig.project_side(side, &centres[i]),
                &spheres[i].outline,
                &coverage[i],
            )
        });
        (target, end_effector, clutter)
    }
}

/// Encodes an image as PNG or JPEG ([`crate::codec`]).
pub fn encode_image(image: &RgbImage, encoding: ImageEncoding) -> Vec<u8> {
    let result = match encoding {
        ImageEncoding::Png => crate::codec::encode_png(image),
        ImageEncoding::Jpeg { quality, chroma } => crate::codec::encode_jpeg_with(image, quality, chroma),
    };
    // In-memory encoding of an 8-bit RGB buffer whose size matches its dimensions cannot
    // fail for the sizes `validate` admits (1..=8192, within JPEG's limit of 65535).
    result.expect("in-memory encoding of a valid RGB image")
}

#[cfg(test)]
mod tests;
