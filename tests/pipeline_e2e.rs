//! The front end end to end: recordings in, threaded pipeline, summary out.

use std::path::{Path, PathBuf};

use stereoservo::config::AppConfig;
use stereoservo::pipeline::{RunReport, SinkError, process_recording};
use stereoservo::recording::{Truth, convert};
use stereoservo::summary::Summary;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
}

fn process(path: &Path, config: AppConfig) -> RunReport {
    process_recording(path, config.stages(), false, Vec::new(), None).expect("process")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn bundled_recording_calibrates_to_within_one_percent_and_measures_r_pq_to_2_mm() {
    let rec = fixture("paper");
    let report = process(&rec, AppConfig::default());
    let s = &report.summary;
    let truth = Truth::read(&rec.join("truth.json")).unwrap();
    assert!(s.calibration.valid);
    let p = s.calibration.p.unwrap();
    for (k, (est, tru)) in p.iter().zip(truth.p.iter()).enumerate() {
        let rel = (est - tru).abs() / tru.abs();
        assert!(rel < 0.01, "p{} = {est} vs true {tru} ({:.2} %)", k + 1, rel * 100.0);
    }
    let t = truth.target_rig_mm;
    let errors: Vec<f64> = s
        .frames
        .iter()
        .filter_map(|f| {
            let r = f.r_pq_rig_mm?;
            let tf = truth.frames.iter().find(|t| t.frame == f.frame)?;
            let q = tf.end_effector_rig_mm;
            Some(
                ((r[0] - (t[0] - q[0])).powi(2) + (r[1] - (t[1] - q[1])).powi(2) + (r[2] - (t[2] - q[2])).powi(2))
                    .sqrt(),
            )
        })
        .collect();
    assert!(errors.len() > 20, "{} frames with an estimate", errors.len());
    let m = median(errors);
    assert!(m < 2.0, "median r_pq error {m} mm");
    assert_eq!(s.frames_used, s.frames_total);
}

/// The bundled lens recording (`fixtures/distortion`: k1 = −0.15, noise-free frames, the
/// marks in one quadrant, the pre-grasp configuration), every frame evaluated against its
/// truth: the bars, k1 within 10 %, p within 3 %, r_pq median ≤ 3 mm and p95 ≤
/// 8 mm, and the estimate in force over most of the run (before, k1 was refused as too
/// uncertain at the floored noise and the toe-in took it up, or the centroids of the
/// shaded red mark were unmixed on luma as if its chroma were subsampled).
#[test]
fn bundled_lens_recording_estimates_k1_within_10_percent_and_r_pq_over_every_frame() {
    let rec = fixture("distortion");
    let cfg = AppConfig::read(&fixture("pre-grasp.toml")).expect("config");
    let s = process(&rec, cfg).summary;
    let truth = Truth::read(&rec.join("truth.json")).unwrap();
    let true_k1 = truth.rig.k1.expect("k1 in truth");
    let k1 = s.calibration.k1.expect("k1 reported");
    assert!((k1 - true_k1).abs() <= 0.1 * true_k1.abs(), "k1 {k1} vs {true_k1}");
    let e = stereoservo::evaluate::evaluate(&s, &truth, [0.0; 3]);
    for p in e.params.iter().flatten() {
        let rel = p.relative_error.unwrap_or(f64::INFINITY).abs();
        assert!(rel <= 0.03, "{} off by {:.2} %", p.param, rel * 100.0);
    }
    let n = &e.r_pq.norm_mm;
    assert!(
        n.count * 2 > s.frames_total,
        "r_pq on {} of {} frames",
        n.count,
        s.frames_total
    );
    assert!(n.median.is_some_and(|m| m <= 3.0), "r_pq median {:?} mm", n.median);
    assert!(n.p95.is_some_and(|m| m <= 8.0), "r_pq p95 {:?} mm", n.p95);
}

#[test]
fn summary_is_byte_identical_whatever_the_threads() {
    let rec = fixture("bad-input");
    let mut one = AppConfig::default();
    one.pipeline.decode_workers = 1;
    one.pipeline.segment_workers = 1;
    one.pipeline.channel_capacity = 1;
    let mut many = AppConfig::default();
    many.pipeline.decode_workers = 3;
    many.pipeline.segment_workers = 4;
    many.pipeline.channel_capacity = 16;
    let a = process(&rec, one).summary.to_json();
    let b = process(&rec, many.clone()).summary.to_json();
    let c = process(&rec, many).summary.to_json();
    assert_eq!(a, b);
    assert_eq!(b, c);
}

/// The in-flight budget bounds the decoded images in flight (one pair at a time when a
/// pair is larger than the budget), and what the run computes does not depend on it.
#[test]
fn the_images_in_flight_stay_within_their_budget_and_the_summary_does_not_change() {
    let rec = fixture("paper"); // 640×480
    let pair_mb = (2 * 3 * 640 * 480) as f64 / f64::from(1 << 20); // 1.76 MB
    let free = process(&rec, AppConfig::default());
    let mut tight = AppConfig::default();
    tight.pipeline.in_flight_mb = 1;
    let one_at_a_time = process(&rec, tight);
    assert_eq!(one_at_a_time.summary.to_json(), free.summary.to_json());
    assert!(
        (one_at_a_time.in_flight_peak_mb - pair_mb).abs() < 1e-9,
        "one pair in flight at a time: peak {} MB",
        one_at_a_time.in_flight_peak_mb
    );
    // The default (64 MB) lets the source read ahead while a pair is decided, within its
    // budget and the channels' capacity.
    assert!(
        free.in_flight_peak_mb > pair_mb && free.in_flight_peak_mb <= 64.0,
        "default: peak {} MB",
        free.in_flight_peak_mb
    );
}

#[test]
fn both_forms_of_a_recording_give_the_same_summary() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("paper.mcap");
    convert(&fixture("paper"), &mcap).unwrap();
    let a = process(&fixture("paper"), AppConfig::default()).summary;
    let b = process(&mcap, AppConfig::default()).summary;
    assert_eq!(a.frames_total, b.frames_total);
    assert_eq!(a.to_json(), b.to_json());
    // And back to a folder.
    let back = dir.path().join("back");
    convert(&mcap, &back).unwrap();
    assert_eq!(process(&back, AppConfig::default()).summary.to_json(), a.to_json());
}

#[test]
fn each_kind_of_bad_input_is_skipped_with_its_reason_and_the_rest_is_unaffected() {
    let bad = process(&fixture("bad-input"), AppConfig::default()).summary;
    let reason = |frame: u64| {
        bad.frames
            .iter()
            .find(|f| f.frame == frame)
            .and_then(|f| f.skipped.clone())
    };
    let expect = [
        (3, "truncated or corrupt"),
        (5, "missing file"),
        (7, "no robot reading"),
        (9, "refused"),
        (11, "target not found"),
        (13, "exceeds limit"),
    ];
    for (frame, text) in expect {
        let r = reason(frame).unwrap_or_else(|| panic!("frame {frame} not skipped"));
        assert!(r.contains(text), "frame {frame}: {r:?} does not say {text:?}");
    }
    assert_eq!(bad.frames_total, 40);
    assert_eq!(bad.frames_used, 34);
    // The good frames see the same pixels as in the intact recording.
    let good = process(&fixture("paper"), AppConfig::default()).summary;
    for f in bad.frames.iter().filter(|f| f.skipped.is_none()) {
        let g = good.frames.iter().find(|g| g.frame == f.frame).unwrap();
        assert_eq!(f.target_px, g.target_px, "frame {}", f.frame);
        assert_eq!(f.end_effector_px, g.end_effector_px, "frame {}", f.frame);
    }
}

#[test]
fn a_truncated_mcap_processes_everything_before_the_cut_and_reports_it() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("paper.mcap");
    convert(&fixture("paper"), &mcap).unwrap();
    let bytes = std::fs::read(&mcap).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let report = process(&cut, AppConfig::default());
    assert!(report.truncated.is_some(), "the cut must be reported");
    let full = process(&mcap, AppConfig::default()).summary;
    let n = report.summary.frames_total;
    assert!(
        n > 20 && n < full.frames_total,
        "{n} frames before the cut of {}",
        full.frames_total
    );
    // Frames before the cut that have both images are the same as in the full file.
    for f in report.summary.frames.iter().filter(|f| f.skipped.is_none()) {
        let g = full.frames.iter().find(|g| g.frame == f.frame).unwrap();
        assert_eq!(f.target_px, g.target_px);
    }
}

#[test]
fn summary_file_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.json");
    let s = process(&fixture("bad-input"), AppConfig::default()).summary;
    s.write(&path).unwrap();
    let back = Summary::read(&path).unwrap();
    assert!(back == s, "the summary read back differs from the one written");
}

/// A log writer that fails at a given frame.
struct FailingSink {
    at: u64,
}

impl stereoservo::pipeline::FrameSink for FailingSink {
    fn name(&self) -> &str {
        "failing sink"
    }
    fn frame(&mut self, outcome: &stereoservo::pipeline::FrameOutcome) -> Result<(), SinkError> {
        if outcome.seq == self.at {
            Err(SinkError::write(Path::new("log.mcap"), "disk full"))
        } else {
            Ok(())
        }
    }
    fn finish(&mut self, _: &Summary) -> Result<(), SinkError> {
        Ok(())
    }
}

#[test]
fn a_failing_stage_ends_the_run_with_an_error_naming_it_and_no_partial_summary() {
    let result = process_recording(
        &fixture("paper"),
        AppConfig::default().stages(),
        false,
        vec![Box::new(FailingSink { at: 5 })],
        None,
    );
    let err = result.expect_err("the run must fail");
    let msg = err.to_string();
    assert!(
        msg.contains("sink") && msg.contains("failing sink") && msg.contains("disk full"),
        "{msg}"
    );
    assert!(!msg.contains('\n'));
    // Every stage thread was joined (scoped threads): returning at all shows none hangs.
}

/// The same with one pair in flight at a time: the source waits for each pair's ticket,
/// so the run ends only if the failed frame's ticket is given back as the sink stage
/// stops (or the budget is closed).
#[test]
fn a_failing_log_writer_ends_the_run_even_when_the_budget_is_held() {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut cfg = AppConfig::default();
        cfg.pipeline.in_flight_mb = 1;
        let result = process_recording(
            &fixture("paper"),
            cfg.stages(),
            false,
            vec![Box::new(FailingSink { at: 5 })],
            None,
        );
        let _ = tx.send(result.err().map(|e| e.to_string()));
    });
    // A bounded wait: a hang fails the test instead of stalling the suite.
    let msg = rx
        .recv_timeout(std::time::Duration::from_secs(120))
        .expect("the run ended");
    assert!(msg.is_some_and(|m| m.contains("disk full")));
}

/// A log writer with a bug: it panics at a given frame.
struct PanickingSink {
    at: u64,
}

impl stereoservo::pipeline::FrameSink for PanickingSink {
    fn name(&self) -> &str {
        "panicking sink"
    }
    fn frame(&mut self, outcome: &stereoservo::pipeline::FrameOutcome) -> Result<(), SinkError> {
        assert!(outcome.seq != self.at, "bug in the sink at frame {}", self.at);
        Ok(())
    }
    fn finish(&mut self, _: &Summary) -> Result<(), SinkError> {
        Ok(())
    }
}

#[test]
fn a_panicking_stage_ends_the_run_with_an_error_naming_it_not_a_short_summary() {
    let result = process_recording(
        &fixture("paper"),
        AppConfig::default().stages(),
        false,
        vec![Box::new(PanickingSink { at: 7 })],
        None,
    );
    let msg = result.expect_err("the run must fail, not end short").to_string();
    assert!(
        msg.contains("stage sink panicked") && msg.contains("bug in the sink at frame 7"),
        "{msg}"
    );
    assert!(!msg.contains('\n'));
}

/// Renders the paper fixture's frames again from its truth (the rendered scenario's rig,
/// the same end-effector positions and robot readings, no noise), the target sphere in
/// `target_rgb` and the end-effector sphere in `end_effector_rgb`, into a recording at
/// `dir` whose `markers` name `colours` (target, end-effector).
fn render_paper_in(dir: &Path, target_rgb: [u8; 3], end_effector_rgb: [u8; 3], colours: (&str, &str)) {
    use nalgebra::Vector3;
    use stereoservo::recording::{DirectoryWriter, FrameRow, RecordingSource, open_recording, read_frames_csv};
    use stereoservo::sim::closed_loop::RenderScenario;
    use stereoservo::sim::render::StereoRenderer;
    let paper = fixture("paper");
    let truth = Truth::read(&paper.join("truth.json")).unwrap();
    let mut meta = open_recording(&paper).unwrap().meta().clone();
    meta.markers.target = colours.0.into();
    meta.markers.end_effector = colours.1.into();
    let scn = RenderScenario::by_name("paper").unwrap();
    let mut render = scn.render.clone();
    render.noise_sigma = 0.0;
    render.background.texture_sigma = 0.0;
    render.target.rgb = target_rgb;
    render.end_effector.rgb = end_effector_rgb;
    let mut renderer = StereoRenderer::new(&scn.scene.rig, render, 0).unwrap();
    let mut out = DirectoryWriter::create(dir, &meta).unwrap();
    let target = Vector3::from(truth.target_rig_mm);
    for row in read_frames_csv(&paper.join("frames.csv")).unwrap() {
        let FrameRow::Frame(row) = row else {
            panic!("the fixture's rows all read")
        };
        let tf = truth.frames.iter().find(|f| f.frame == row.frame).unwrap();
        let pair = renderer.render_pair(target, Vector3::from(tf.end_effector_rig_mm), row.frame);
        out.write_frame_rgb(row.frame, row.t_s, row.robot_mm, &pair.left, &pair.right)
            .unwrap();
    }
    out.finish(None).unwrap();
}

#[test]
fn a_recording_with_the_marker_colours_swapped_measures_the_same_r_pq() {
    let dir = tempfile::tempdir().unwrap();
    let (yellow, red) = ([230, 200, 40], [210, 35, 30]);
    let normal = dir.path().join("normal");
    render_paper_in(&normal, yellow, red, ("yellow", "red"));
    let swapped = dir.path().join("swapped");
    render_paper_in(&swapped, red, yellow, ("red", "yellow"));
    let a = process(&normal, AppConfig::default()).summary;
    let b = process(&swapped, AppConfig::default()).summary;
    assert!(a.calibration.valid && b.calibration.valid);
    let r = |s: &Summary| -> Vec<(u64, [f64; 3])> {
        s.frames
            .iter()
            .filter_map(|f| Some((f.frame, f.r_pq_rig_mm?)))
            .collect()
    };
    let (ra, rb) = (r(&a), r(&b));
    assert!(ra.len() > 20, "{} frames with r_pq", ra.len());
    assert_eq!(
        ra.iter().map(|x| x.0).collect::<Vec<_>>(),
        rb.iter().map(|x| x.0).collect::<Vec<_>>()
    );
    let mut worst = 0.0f64;
    for ((frame, p), (_, q)) in ra.iter().zip(&rb) {
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        let dot = p[0] * q[0] + p[1] * q[1] + p[2] * q[2];
        assert!(dot > 0.0, "frame {frame}: {p:?} vs {q:?}");
        worst = worst.max(d);
    }
    // Measured: 0.07 mm (the two colours shade and anti-alias a little differently).
    assert!(worst < 0.5, "worst r_pq difference {worst} mm");
    // The MCAP form carries the colours in its metadata record.
    let mcap = dir.path().join("swapped.mcap");
    convert(&swapped, &mcap).unwrap();
    assert_eq!(process(&mcap, AppConfig::default()).summary.to_json(), b.to_json());
}

#[test]
fn an_unsupported_marker_colour_is_refused_naming_the_file_key_and_value() {
    use stereoservo::pipeline::ProcessError;
    use stereoservo::recording::{McapWriter, RecordingMeta};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("purple.mcap");
    let mut meta = RecordingMeta::new(640, 480);
    meta.markers.target = "purple".into();
    McapWriter::create(&path, &meta).unwrap().finish(None).unwrap();
    let Err(e) = process_recording(&path, AppConfig::default().stages(), false, Vec::new(), None) else {
        panic!("a purple target must be refused")
    };
    assert!(matches!(e, ProcessError::Markers { .. }), "{e}");
    assert_eq!(
        e.to_string(),
        format!(
            "{}: metadata \"stereo-recording\": markers.target \"purple\" is not a supported marker colour \
             (supported: red, yellow, green, blue)",
            path.display()
        )
    );
}
