//! [`RrdSink`]: the intermediates of a run as a Rerun recording (`.rrd`).

use std::path::{Path, PathBuf};

use super::rerun_api as rerun;
use image::RgbImage;
use rerun::RecordingStream;

use super::rrd_layout::{
    COMMAND_RGB, ESTIMATE_P_RGB, ESTIMATE_Q_RGB, LEGEND_3D, MASK_ALPHA, MEASURED_P_RGB, MEASURED_Q_RGB, TRUTH_P_RGB,
    TRUTH_Q_RGB, default_blueprint,
};
use super::rrd_rig::{DrawnRig, recording_id_of, recording_name_of};
use super::true_r_pq;
use crate::codec::encode_png_fast;
use crate::control::{Mode, NominalRig};
use crate::model::ParamVector;
use crate::pipeline::{FrameOutcome, FrameSink, SinkError};
use crate::rig::Side;
use crate::summary::Summary;
use crate::vision::{Blob, VisionConfig, class_mask};

/// The sequence timeline: the frame number.
pub const FRAME_TIMELINE: &str = "frame";
/// The duration timeline: seconds since the start (`t_s`).
pub const TIME_TIMELINE: &str = "time";

/// Distance of the drawn image plane from each camera's centre, mm (the size of the
/// frusta in the 3-D view; it has no bearing on the projection).
pub const IMAGE_PLANE_DISTANCE_MM: f32 = 250.0;

/// Class ids of the segmentation masks (and their annotation context at `/rig`); class 0
/// (no mark) is transparent.
const BACKGROUND_CLASS: u16 = 0;
const TARGET_CLASS: u16 = 1;
const END_EFFECTOR_CLASS: u16 = 2;

/// How camera images go into the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RrdImageEncoding {
    /// PNG (`rerun::EncodedImage`, lossless, fast settings): about half the size of
    /// raw RGB for the (noisy) rendered frames, and in a debug build faster overall
    /// than raw, whose larger chunks cost more to compress and write than the PNG
    /// encoding (~6 ms an image) costs.
    #[default]
    Png,
    /// Raw RGB8 (`rerun::Image`): no encoding cost, 3 bytes a pixel in the file.
    Raw,
}

/// Options of the [`RrdSink`].
#[derive(Debug, Clone, PartialEq)]
pub struct RrdOptions {
    /// Log the images and masks of every `image_every`-th frame (by position in the run);
    /// 1 (the default) logs every frame, 0 logs none. Everything else is logged every
    /// frame.
    pub image_every: usize,
    /// How images are stored.
    pub image_encoding: RrdImageEncoding,
    /// The recording's name (the file name of its path, [`RrdOptions::for_recording`]):
    /// the recording id is [`recording_id_of`] this name, the same for every run of the
    /// recording, and the viewer shows the name. `None` (the default): a random id.
    pub recording_name: Option<String>,
    /// The cameras drawn before the first valid calibration (default: the default
    /// `[control.nominal]`, ku0 = 1000 px, D0 = 150 mm), principal points at the image
    /// centre.
    pub nominal_rig: NominalRig,
}

impl RrdOptions {
    /// The default options for the recording at `path` (named by its file name, see
    /// [`recording_name_of`]) with the nominal rig of its configuration.
    pub fn for_recording(path: &Path, nominal_rig: NominalRig) -> Self {
        Self::named(recording_name_of(path), nominal_rig)
    }

    /// The default options for a recording named `name`, with a nominal rig.
    pub fn named(name: impl Into<String>, nominal_rig: NominalRig) -> Self {
        RrdOptions {
            recording_name: Some(name.into()),
            nominal_rig,
            ..Default::default()
        }
    }
}

impl Default for RrdOptions {
    fn default() -> Self {
        RrdOptions {
            image_every: 1,
            image_encoding: RrdImageEncoding::Png,
            recording_name: None,
            nominal_rig: NominalRig::default(),
        }
    }
}

/// Writes the intermediates of a run to a Rerun recording file (application id
/// `stereoservo`; no viewer is started). Timelines: `frame` (sequence, the frame
/// number) and `time` (duration, `t_s`). Entity paths are listed in `docs/logging.md`.
///
/// 2-D positions are shifted by +0.5 px from the crate's pixel-centre convention (pixel
/// (0, 0) centred at (0, 0)) to Rerun's (pixel (0, 0) covering [0, 1)²), so that points
/// and boxes sit on the pixels they describe.
///
/// In 3-D (rig frame `/rig`, mm, X right, Y down, Z forward), each camera is a
/// `Pinhole` (ku = kv = p5, principal points (p1, p2) and (p3, p4)) at
/// `/rig/{left,right}/image` under a `Transform3D` at `/rig/{left,right}` putting it at
/// X = ∓D/2 (D = p7/p5), from the latest valid calibration, or the nominal rig
/// ([`RrdOptions::nominal_rig`]) before one; they are logged again whenever that changes.
/// The images, centroids, boxes and masks are under the pinholes, so the 2-D and 3-D
/// views line up.
///
/// The estimate is drawn as two points: when the true target P is known, the estimated
/// P is put at the true P and the estimated Q at P − r̂_pq, so the gap between
/// `/rig/estimate/q` and `/rig/truth/q` is the error of r̂_pq; without the truth, the
/// estimated P is put on the Z axis at the calibrated depth Zp = p7/p6 (at the origin
/// before any valid calibration) and Q at P − r̂_pq. The marks as the drawn cameras see
/// them are `/rig/measured/{p,q}` (triangulated from the centroids). Every command (rig
/// frame) is an arrow: from the estimated Q when there is one, else from the measured Q,
/// else from the point of the Z axis at the target depth (calibrated or nominal).
pub struct RrdSink {
    path: PathBuf,
    rec: Option<RecordingStream>,
    vision: VisionConfig,
    target_truth: Option<[f64; 3]>,
    options: RrdOptions,
    zp_mm: Option<f64>,
    /// The latest valid p seen.
    latest_valid_p: Option<ParamVector>,
    /// The first frame with a valid calibration in force.
    first_valid_frame: Option<u64>,
    /// The size of the images, once a frame had them.
    image_size_px: Option<[u32; 2]>,
    /// The cameras as last logged.
    drawn: Option<DrawnRig>,
}

fn rr_err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

impl RrdSink {
    /// Creates the recording file (refusing one that exists) with the default options
    /// (images every frame, PNG).
    /// `vision` is the segmentation configuration (for the masks); `target_truth` is the
    /// true target position P in the rig frame, mm (`Truth::target_rig_mm`), when known.
    pub fn create(path: &Path, vision: &VisionConfig, target_truth: Option<[f64; 3]>) -> Result<Self, SinkError> {
        Self::create_with_options(path, vision, target_truth, RrdOptions::default())
    }

    /// [`create`](Self::create) with options.
    pub fn create_with_options(
        path: &Path,
        vision: &VisionConfig,
        target_truth: Option<[f64; 3]>,
        options: RrdOptions,
    ) -> Result<Self, SinkError> {
        // The SDK's file sink truncates an existing file; refuse it, like every writer
        // of the crate.
        if path.exists() {
            return Err(SinkError::write(path, "cannot create: the file exists"));
        }
        // The default layout goes into the file ahead of the data (`rrd_layout`).
        let mut builder = rerun::RecordingStreamBuilder::new("stereoservo")
            .send_properties(false)
            .with_blueprint(default_blueprint(target_truth.is_some()));
        if let Some(name) = &options.recording_name {
            // The name goes in the recording's properties (the viewer shows it).
            builder = builder
                .recording_id(recording_id_of(name))
                .recording_name(name.as_str())
                .send_properties(true);
        }
        let rec = builder.save(path).map_err(|e| SinkError::write(path, e))?;
        let sink = RrdSink {
            path: path.to_path_buf(),
            rec: Some(rec),
            vision: vision.clone(),
            target_truth,
            options,
            zp_mm: None,
            latest_valid_p: None,
            first_valid_frame: None,
            image_size_px: None,
            drawn: None,
        };
        sink.log_static().map_err(|e| SinkError::write(path, e))?;
        Ok(sink)
    }

    fn rec(&self) -> Result<&RecordingStream, String> {
        self.rec
            .as_ref()
            .ok_or_else(|| "recording already finished".to_string())
    }

    fn log_static(&self) -> Result<(), String> {
        let rec = self.rec()?;
        rec.log_static(
            "/rig",
            &rerun::AnnotationContext::new([
                (
                    BACKGROUND_CLASS,
                    "no mark",
                    rerun::Rgba32::from_unmultiplied_rgba(0, 0, 0, 0),
                ),
                (TARGET_CLASS, "target P", rgba(TRUTH_P_RGB, MASK_ALPHA)),
                (END_EFFECTOR_CLASS, "end-effector Q", rgba(TRUTH_Q_RGB, MASK_ALPHA)),
            ]),
        )
        .map_err(rr_err)?;
        rec.log_static("/rig", &rerun::ViewCoordinates::RDF()).map_err(rr_err)?;
        if let Some(t) = self.target_truth {
            rec.log_static(
                "/rig/truth/p",
                &rerun::Points3D::new([to_f32(t)])
                    .with_labels(["P"])
                    .with_colors([color(TRUTH_P_RGB)])
                    .with_radii([4.0]),
            )
            .map_err(rr_err)?;
        }
        rec.log_static("/legend", &rerun::TextDocument::from_markdown(LEGEND_3D))
            .map_err(rr_err)?;
        Ok(())
    }

    fn log_images(&self, side: Side, img: &RgbImage) -> Result<(), String> {
        let rec = self.rec()?;
        let base = format!("/rig/{}/image", side.name());
        match self.options.image_encoding {
            RrdImageEncoding::Png => rec
                .log(
                    base.as_str(),
                    &rerun::EncodedImage::from_file_contents(encode_png_fast(img).map_err(|e| e.to_string())?)
                        .with_media_type(rerun::MediaType::PNG),
                )
                .map_err(rr_err)?,
            RrdImageEncoding::Raw => rec
                .log(
                    base.as_str(),
                    &rerun::Image::from_rgb24(img.as_raw().clone(), [img.width(), img.height()]),
                )
                .map_err(rr_err)?,
        }
        // One mask of both marks (class 1 target, 2 end-effector, the end-effector where
        // a pixel is in both colour classes): half the data of one mask per mark.
        let target = class_mask(img, &self.vision.target);
        let end_effector = class_mask(img, &self.vision.end_effector);
        let (w, h) = target.dimensions();
        let ids: Vec<u8> = target
            .as_raw()
            .iter()
            .zip(end_effector.as_raw())
            .map(|(&t, &e)| match (t != 0, e != 0) {
                (_, true) => END_EFFECTOR_CLASS as u8,
                (true, false) => TARGET_CLASS as u8,
                (false, false) => BACKGROUND_CLASS as u8,
            })
            .collect();
        rec.log(
            format!("{base}/markers/mask"),
            &rerun::SegmentationImage::new(
                ids,
                rerun::datatypes::ImageFormat::segmentation([w, h], rerun::datatypes::ChannelDatatype::U8),
            )
            // The classes' own alpha (MASK_ALPHA, 0 for no mark) sets how much shows.
            .with_opacity(1.0),
        )
        .map_err(rr_err)?;
        Ok(())
    }

    /// A mark in one image: the centroid labelled with the mark's letter only and the
    /// bounding box, unlabelled; its numbers (pixel position in the crate's convention,
    /// area, roundness, confidence) are in the frame's `/frame` text.
    fn log_blob(&self, side: Side, name: &str, label: &str, class: u16, blob: &Blob) -> Result<(), String> {
        let rec = self.rec()?;
        let base = format!("/rig/{}/image/markers/{name}", side.name());
        let c = [(blob.centroid.u + 0.5) as f32, (blob.centroid.v + 0.5) as f32];
        let rgb = if class == TARGET_CLASS {
            TRUTH_P_RGB
        } else {
            TRUTH_Q_RGB
        };
        let point = rerun::Points2D::new([c])
            .with_labels([label])
            .with_colors([color(rgb)])
            .with_radii([3.0]);
        rec.log(base.as_str(), &point).map_err(rr_err)?;
        let min = [blob.min_x as f32, blob.min_y as f32];
        let size = [
            (blob.max_x + 1 - blob.min_x) as f32,
            (blob.max_y + 1 - blob.min_y) as f32,
        ];
        rec.log(
            format!("{base}/box"),
            // No class id: the class's name would be drawn as the box's label.
            &rerun::Boxes2D::from_mins_and_sizes([min], [size]).with_colors([color(rgb)]),
        )
        .map_err(rr_err)
    }

    fn scalar(&self, path: &str, value: f64) -> Result<(), String> {
        if !value.is_finite() {
            return Ok(());
        }
        self.rec()?.log(path, &rerun::Scalars::single(value)).map_err(rr_err)
    }

    /// What the sink keeps across frames: the latest valid calibration, the first frame
    /// with one, the image size.
    fn note_frame(&mut self, o: &FrameOutcome) {
        if let Some(p) = o.calibration.as_deref().and_then(|c| c.valid_p()) {
            self.zp_mm = Some(p.target_depth_mm()).filter(|z| z.is_finite());
            self.latest_valid_p = Some(*p);
            self.first_valid_frame.get_or_insert(o.frame);
        }
        if let Some([left, _]) = &o.images {
            self.image_size_px = Some([left.width(), left.height()]);
        }
    }

    /// The cameras (transform and pinhole of each), when they differ from those last
    /// logged; nothing before the image size is known.
    fn log_cameras(&mut self) -> Result<(), String> {
        let Some(size) = self.image_size_px else {
            return Ok(());
        };
        let rig = self
            .latest_valid_p
            .and_then(|p| DrawnRig::calibrated(&p, size))
            .unwrap_or_else(|| DrawnRig::nominal(&self.options.nominal_rig, size));
        if self.drawn == Some(rig) {
            return Ok(());
        }
        let rec = self.rec()?;
        let colour = if rig.calibrated {
            rerun::Color::from_rgb(80, 220, 120)
        } else {
            rerun::Color::from_rgb(160, 160, 160)
        };
        let focal = rig.focal_px as f32;
        for (side, [cu, cv]) in Side::BOTH.into_iter().zip(rig.principal_px) {
            rec.log(
                format!("/rig/{}", side.name()),
                &rerun::Transform3D::from_translation([rig.camera_x_mm(side) as f32, 0.0, 0.0]),
            )
            .map_err(rr_err)?;
            rec.log(
                format!("/rig/{}/image", side.name()),
                &rerun::Pinhole::from_focal_length_and_resolution([focal, focal], [size[0] as f32, size[1] as f32])
                    .with_principal_point([(cu + 0.5) as f32, (cv + 0.5) as f32])
                    .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
                    .with_image_plane_distance(IMAGE_PLANE_DISTANCE_MM)
                    .with_color(colour),
            )
            .map_err(rr_err)?;
        }
        if self.drawn.is_none() {
            // The first cameras go into the file ahead of the 2-D content under them: the
            // batcher writes each entity's rows as chunks in no set order, and a viewer
            // that meets a mark, box or mask before its pinhole (while the file loads)
            // has 2-D content in the 3-D space and marks the `/rig` view in error.
            rec.flush_blocking().map_err(rr_err)?;
        }
        self.drawn = Some(rig);
        Ok(())
    }

    fn frame_inner(&mut self, o: &FrameOutcome) -> Result<(), String> {
        self.note_frame(o);
        let rec = self.rec()?;
        rec.set_time_sequence(FRAME_TIMELINE, i64::try_from(o.frame).unwrap_or(i64::MAX));
        rec.set_duration_secs(TIME_TIMELINE, o.t_s);
        self.log_cameras()?;

        // Images and masks.
        let every = self.options.image_every;
        if let Some(images) = &o.images
            && every > 0
            && o.seq.is_multiple_of(every as u64)
        {
            for (side, img) in Side::BOTH.into_iter().zip(images.iter()) {
                self.log_images(side, img)?;
            }
        }
        // Blobs.
        if let Some(d) = &o.detections {
            self.log_blob(Side::Left, "target", "P", TARGET_CLASS, &d.target_left)?;
            self.log_blob(Side::Right, "target", "P", TARGET_CLASS, &d.target_right)?;
            self.log_blob(
                Side::Left,
                "end_effector",
                "Q",
                END_EFFECTOR_CLASS,
                &d.end_effector_left,
            )?;
            self.log_blob(
                Side::Right,
                "end_effector",
                "Q",
                END_EFFECTOR_CLASS,
                &d.end_effector_right,
            )?;
        }
        let rig = self.log_rig(o)?;
        self.log_frame_text(o, &rig)?;
        self.log_state(o)?;
        // Skipped frames.
        if let Some(reason) = &o.summary.skipped {
            self.rec()?
                .log(
                    "/log",
                    &rerun::TextLog::new(format!("frame {} skipped: {reason}", o.frame))
                        .with_level(rerun::TextLogLevel::WARN),
                )
                .map_err(rr_err)?;
        }
        if let Some(change) = o.decision.as_ref().and_then(|d| d.rig_change) {
            self.rec()?
                .log(
                    "/log",
                    &rerun::TextLog::new(super::rig_change_message(&change)).with_level(rerun::TextLogLevel::WARN),
                )
                .map_err(rr_err)?;
        }
        Ok(())
    }

    /// The rig in 3-D: the true Q, the measured and estimated P and Q, the command, the
    /// r_pq error; returns the frame's numbers for the `/frame` text. Only one point of
    /// each mark is labelled (P, Q): the truth where it is known, else the measured one;
    /// the rest tell apart by colour (the legend, [`LEGEND_3D`]).
    fn log_rig(&self, o: &FrameOutcome) -> Result<RigNumbers, String> {
        let rec = self.rec()?;
        let mut numbers = RigNumbers::default();
        if let Some(truth) = &o.truth {
            log_point(
                rec,
                "/rig/truth/q",
                truth.end_effector_rig_mm,
                Some("Q"),
                TRUTH_Q_RGB,
                4.0,
            )?;
        }
        // The marks as the drawn cameras see them.
        let measured = |left: &Blob, right: &Blob| {
            let px = |b: &Blob| [b.centroid.u, b.centroid.v];
            self.drawn.and_then(|rig| rig.triangulate(px(left), px(right)))
        };
        let mut q_measured = None;
        if let Some(d) = &o.detections {
            if let Some(p) = measured(&d.target_left, &d.target_right) {
                let label = self.target_truth.is_none().then_some("P");
                log_point(rec, "/rig/measured/p", p, label, MEASURED_P_RGB, 2.5)?;
            }
            q_measured = measured(&d.end_effector_left, &d.end_effector_right);
            if let Some(q) = q_measured {
                let label = o.truth.is_none().then_some("Q");
                log_point(rec, "/rig/measured/q", q, label, MEASURED_Q_RGB, 2.5)?;
            }
        }
        let decision = o.decision.as_ref();
        let mut q_estimated = None;
        if let Some(r) = decision.and_then(|d| d.r_pq_rig_mm) {
            let p_est = match self.target_truth {
                Some(t) => t,
                None => [0.0, 0.0, self.zp_mm.unwrap_or(0.0)],
            };
            let q_est = [p_est[0] - r.x, p_est[1] - r.y, p_est[2] - r.z];
            q_estimated = Some(q_est);
            log_point(rec, "/rig/estimate/p", p_est, None, ESTIMATE_P_RGB, 3.0)?;
            log_point(rec, "/rig/estimate/q", q_est, None, ESTIMATE_Q_RGB, 3.0)?;
            numbers.r_pq = Some([r.x, r.y, r.z]);
            if let Some(true_r) = true_r_pq(o, self.target_truth) {
                let e = [r.x - true_r[0], r.y - true_r[1], r.z - true_r[2]];
                let error = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
                numbers.r_pq_true = Some(true_r);
                numbers.r_pq_error_mm = Some(error);
                self.scalar("/rig/r_pq_error_mm", error)?;
            }
        }
        if let Some(u) = decision.and_then(|d| d.command_rig_mm) {
            // Every command is drawn: from the estimated Q, else the measured Q, else the
            // Z axis at the target depth.
            let zp = self.zp_mm.unwrap_or(self.options.nominal_rig.target_depth_mm);
            let (origin, from) = match (q_estimated, q_measured) {
                (Some(q), _) => (q, "estimated Q"),
                (None, Some(q)) => (q, "measured Q"),
                (None, None) => ([0.0, 0.0, zp], "the Z axis at the target depth"),
            };
            rec.log(
                "/rig/command",
                &rerun::Arrows3D::from_vectors([[u.x as f32, u.y as f32, u.z as f32]])
                    .with_origins([to_f32(origin)])
                    .with_colors([color(COMMAND_RGB)]),
            )
            .map_err(rr_err)?;
            numbers.command = Some(([u.x, u.y, u.z], from));
        }
        Ok(numbers)
    }

    /// The frame's numbers as a markdown document at `/frame`: the four marks (pixel
    /// position in the crate's convention, area, roundness, confidence), the estimated
    /// and true r_pq, the command and the mode.
    fn log_frame_text(&self, o: &FrameOutcome, rig: &RigNumbers) -> Result<(), String> {
        use std::fmt::Write as _;
        let mut t = format!("**frame {}**, t = {:.3} s, mode {:?}", o.frame, o.t_s, o.summary.mode);
        if let Some(reason) = &o.summary.skipped {
            let _ = write!(t, ", skipped: {reason}");
        }
        t.push_str("\n\n");
        if let Some(d) = &o.detections {
            t.push_str("| mark | u, v (px) | area (px) | roundness | confidence |\n|---|---|---|---|---|\n");
            for (name, b) in [
                ("P left", &d.target_left),
                ("P right", &d.target_right),
                ("Q left", &d.end_effector_left),
                ("Q right", &d.end_effector_right),
            ] {
                let _ = writeln!(
                    t,
                    "| {name} | {:.2}, {:.2} | {} | {:.2} | {:.2} |",
                    b.centroid.u, b.centroid.v, b.area_px, b.roundness, b.confidence
                );
            }
            t.push('\n');
        }
        let v = |x: [f64; 3]| format!("({:.1}, {:.1}, {:.1})", x[0], x[1], x[2]);
        if let Some(r) = rig.r_pq {
            let _ = write!(t, "r̂_pq = {} mm", v(r));
            if let (Some(tr), Some(e)) = (rig.r_pq_true, rig.r_pq_error_mm) {
                let _ = write!(t, "; true {} mm; error {e:.2} mm", v(tr));
            }
            t.push_str("\n\n");
        }
        if let Some((u, from)) = rig.command {
            let _ = writeln!(t, "command ({:.2}, {:.2}, {:.2}) mm from {from}", u[0], u[1], u[2]);
        }
        self.rec()?
            .log("/frame", &rerun::TextDocument::from_markdown(t))
            .map_err(rr_err)
    }

    /// The calibration and the controller's state as scalar series.
    fn log_state(&self, o: &FrameOutcome) -> Result<(), String> {
        let decision = o.decision.as_ref();
        // Calibration.
        if let Some(cal) = o.calibration.as_deref() {
            if let Some(p) = cal.p {
                for (i, v) in p.0.iter().enumerate() {
                    self.scalar(&format!("/calibration/p{}", i + 1), *v)?;
                }
            }
            if let Some(p) = cal.p {
                self.scalar("/calibration/zp_mm", p.target_depth_mm())?;
            }
            self.scalar("/calibration/residual_px", cal.rms_residual_px)?;
            self.scalar("/calibration/rel_sigma_zp", cal.rel_sigma_zp)?;
            self.scalar("/calibration/valid", if cal.is_valid() { 1.0 } else { 0.0 })?;
        } else {
            self.scalar("/calibration/valid", 0.0)?;
        }
        // Control.
        if let Some(d) = decision {
            for (axis, on) in ["x", "y", "z"].into_iter().zip(d.t_p) {
                self.scalar(&format!("/control/t_p/{axis}"), if on { 1.0 } else { 0.0 })?;
            }
        }
        let mode = match o.summary.mode {
            Mode::None => 0.0,
            Mode::Ibvs => 1.0,
            Mode::Pbvs => 2.0,
        };
        self.scalar("/control/mode", mode)
    }

    fn close(&mut self) -> Result<(), String> {
        let rec = self
            .rec
            .take()
            .ok_or_else(|| "recording already finished".to_string())?;
        rec.flush_blocking().map_err(rr_err)?;
        // Writes the footer and closes the file (the file sink finalises on shutdown).
        rec.finalize_deferred_sinks();
        drop(rec);
        Ok(())
    }
}

/// The frame's numbers of the 3-D rig, for the `/frame` text.
#[derive(Debug, Default)]
struct RigNumbers {
    /// Estimated r_pq, mm.
    r_pq: Option<[f64; 3]>,
    /// True r_pq, mm, and the error of the estimate against it.
    r_pq_true: Option<[f64; 3]>,
    r_pq_error_mm: Option<f64>,
    /// The command (rig frame, mm) and where its arrow starts.
    command: Option<([f64; 3], &'static str)>,
}

fn to_f32(v: [f64; 3]) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

fn color(rgb: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(rgb[0], rgb[1], rgb[2])
}

fn rgba(rgb: [u8; 3], alpha: u8) -> rerun::Rgba32 {
    rerun::Rgba32::from_unmultiplied_rgba(rgb[0], rgb[1], rgb[2], alpha)
}

/// One point of the rig, mm, labelled or not.
fn log_point(
    rec: &RecordingStream,
    path: &str,
    x_mm: [f64; 3],
    label: Option<&str>,
    rgb: [u8; 3],
    radius_mm: f32,
) -> Result<(), String> {
    let mut point = rerun::Points3D::new([to_f32(x_mm)])
        .with_colors([color(rgb)])
        .with_radii([radius_mm]);
    if let Some(label) = label {
        point = point.with_labels([label]);
    }
    rec.log(path, &point).map_err(rr_err)
}

impl FrameSink for RrdSink {
    fn name(&self) -> &str {
        "rerun log"
    }

    fn frame(&mut self, outcome: &FrameOutcome) -> Result<(), SinkError> {
        self.frame_inner(outcome)
            .map_err(|e| SinkError::write(&self.path, format!("frame {}: {e}", outcome.frame)))
    }

    fn finish(&mut self, summary: &Summary) -> Result<(), SinkError> {
        self.finish_inner(summary).map_err(|e| SinkError::write(&self.path, e))
    }
}

impl RrdSink {
    fn finish_inner(&mut self, summary: &Summary) -> Result<(), String> {
        let rec = self.rec()?;
        rec.reset_time();
        let calibration = match (&summary.calibration.p, summary.calibration.at_frame) {
            (Some(p), Some(at)) => {
                let first = self
                    .first_valid_frame
                    .map_or_else(String::new, |f| format!("first valid at frame {f}; "));
                format!("{first}latest valid estimate made at frame {at}: p = {p:?}")
            }
            _ => "never valid".to_string(),
        };
        let text = format!(
            "run finished: {} frames, {} used; calibration {calibration}",
            summary.frames_total, summary.frames_used
        );
        rec.log_static("/summary", &rerun::TextDocument::new(text))
            .map_err(rr_err)?;
        self.close()
    }
}
