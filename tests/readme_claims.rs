//! Every claim of steps and millimetres of the README's "Results", held on at least five
//! seeds: Table III and the depth experiment (point simulator, the tables' own 20 seeds,
//! to the printed digit), and the rendered closed loop of every scenario on seeds 0–4
//! (the rendered table, photo backgrounds, lens distortion, 4:2:0 JPEG, the bumped rig).
//!
//! Where the README states a figure over 10 seeds (its rendered table: steps, median and
//! maximum of the final true error), seeds 0–4 are a subset: every run must take the
//! stated steps and end at most at the stated maximum (to its rounding, 0.005 mm); the
//! bars (≤ 12 steps per approach, ≤ 2 mm) are asserted beside them. Where it
//! states a range over seeds 0–4 (distortion, 4:2:0), each seed must lie in it (to its
//! rounding). One test per scenario, so the harness runs them two at a time; about
//! 2½ minutes in debug on two cores.

use stereoservo::calibration::CalibrationConfig;
use stereoservo::config::AppConfig;
use stereoservo::control::Controller;
use stereoservo::evaluate::{Evaluation, evaluate};
use stereoservo::experiments::{
    DepthExperiment, depth_experiment, format_depth_experiment, format_table_iii, run_controller, table_iii,
};
use stereoservo::sim::closed_loop::{RenderScenario, RenderedRun};
use stereoservo::sim::point::{Scenario, SimConfig};

const README: &str = include_str!("../README.md");

/// Seeds of the rendered runs.
const SEEDS: std::ops::Range<u64> = 0..5;

/// Half a unit of the README's last printed digit of millimetres (two decimals).
const ROUNDING_MM: f64 = 0.005;

/// The bars for a rendered pre-grasp approach.
const MAX_STEPS_PER_APPROACH: usize = 12;
const MAX_FINAL_ERROR_MM: f64 = 2.0;

/// The rows of `table` (Markdown, header and rule first) that the README does not carry
/// verbatim.
fn rows_not_in_readme(table: &str) -> Vec<String> {
    table
        .lines()
        .skip(2)
        .filter(|row| !README.lines().any(|l| l == *row))
        .map(str::to_string)
        .collect()
}

/// Table III as the README prints it: `experiments --seeds 20`, the paper's scene, noise
/// 0, 0.5 and 1 px; every row (converged, steps median and max, final error median and
/// p90, PBVS from step) to the printed digit.
#[test]
fn table_iii_is_what_the_readme_prints() {
    let rows = table_iii(&Scenario::paper(), &SimConfig::default(), &[0.0, 0.5, 1.0], 20);
    let table = format_table_iii(&rows);
    eprintln!("{table}");
    let moved = rows_not_in_readme(&table);
    assert!(
        moved.is_empty(),
        "Table III rows the README does not print:\n{}",
        moved.join("\n")
    );
}

/// The README's note under Table III: at 0.5 px, "seeds 0 and 17 stop after 9 steps
/// instead of 10 / 11, … with final errors 2.7 → 4.4 and 1.0 → 3.7 mm" (the mixed
/// controller with the toe-in estimate).
#[test]
fn table_iii_note_on_seeds_0_and_17() {
    for (seed, steps, final_mm) in [(0, 9, 4.4), (17, 9, 3.7)] {
        let r = run_controller(
            Controller::Mixed,
            &Scenario::paper(),
            &SimConfig {
                noise_px: 0.5,
                seed,
                ..SimConfig::default()
            },
        );
        assert_eq!(r.steps, steps, "seed {seed}: steps");
        assert!(
            (r.final_true_error_mm - final_mm).abs() <= 0.05,
            "seed {seed}: final {} mm (README {final_mm})",
            r.final_true_error_mm
        );
    }
}

/// The depth experiment of section VI-A as the README prints it (20 seeds, 0.5 px, 10
/// frames per position), every row to the printed digit; and the prose's claim beside
/// it: "5–7 mm RMS at 0.5 px", far below the paper's < 30 mm.
#[test]
fn depth_experiment_is_what_the_readme_prints() {
    let rows = depth_experiment(&DepthExperiment::default(), &CalibrationConfig::default(), 20);
    let table = format_depth_experiment(&rows);
    eprintln!("{table}");
    let moved = rows_not_in_readme(&table);
    assert!(
        moved.is_empty(),
        "depth rows the README does not print:\n{}",
        moved.join("\n")
    );
    for r in &rows {
        assert!(
            (4.5..7.0).contains(&r.rms_error_single_mm),
            "Zq {}: {} mm RMS",
            r.zq_mm,
            r.rms_error_single_mm
        );
    }
}

#[path = "support/rendered.rs"]
mod support;

/// The README's rendered table: steps of every run, and the median and maximum of the
/// final true error over seeds 0–9, mm.
struct RenderedClaim {
    steps: usize,
    median_mm: f64,
    max_mm: f64,
}

fn rendered_claim(name: &str) -> RenderedClaim {
    let (steps, median_mm, max_mm) = match name {
        "paper" => (12, 1.05, 1.08),
        "second-rig" => (12, 1.07, 1.17),
        "distortion" => (12, 1.28, 1.40),
        "cluttered-jpeg" => (12, 1.32, 1.84),
        "photo" => (12, 1.01, 1.04),
        "photo-chelsea" => (12, 1.43, 1.46),
        "photo-rocket" => (12, 1.14, 1.17),
        "bumped-rig" => (21, 1.41, 1.47),
        _ => panic!("no README row for {name}"),
    };
    RenderedClaim {
        steps,
        median_mm,
        max_mm,
    }
}

/// Runs `name` on every seed and checks the rendered table's claims and the README's bars
/// on each; returns the runs with their evaluation against truth (every frame).
fn rendered_scenario(name: &str) -> Vec<(RenderedRun, Evaluation)> {
    let claim = rendered_claim(name);
    let scn = RenderScenario::by_name(name).expect("scenario");
    let mut runs = Vec::new();
    for seed in SEEDS {
        let r = support::run_mixed(name, seed, None);
        let s = &r.simulation;
        let ev = evaluate(&r.report.summary, &r.truth, scn.r_star_rig_mm);
        eprintln!(
            "{name} seed {seed}: {} steps, final {:.3} mm, PBVS from {:?}, frames {}/{}, r_pq median {:?} p95 {:?}, \
             centroid median P {:?} Q {:?}, k1 {:?}, worst p {:?}, rig changes {}",
            s.steps,
            s.final_true_error_mm,
            s.pbvs_from_step,
            r.report.summary.frames_used,
            r.report.summary.frames_total,
            ev.r_pq.norm_mm.median,
            ev.r_pq.norm_mm.p95,
            ev.centroids.target.median,
            ev.centroids.end_effector.median,
            r.report.summary.calibration.k1,
            worst_p(&ev),
            r.report.summary.rig_changes.len()
        );
        assert!(s.converged, "{name} seed {seed}: {s:?}");
        assert_eq!(
            s.steps, claim.steps,
            "{name} seed {seed}: steps (README: {})",
            claim.steps
        );
        assert!(
            s.final_true_error_mm <= MAX_FINAL_ERROR_MM,
            "{name} seed {seed}: final {} mm over the 2 mm bar",
            s.final_true_error_mm
        );
        assert!(
            s.final_true_error_mm <= claim.max_mm + ROUNDING_MM,
            "{name} seed {seed}: final {} mm over the README's maximum {} mm",
            s.final_true_error_mm,
            claim.max_mm
        );
        assert_eq!(
            r.report.summary.frames_used, r.report.summary.frames_total,
            "{name} seed {seed}: no frame may be lost"
        );
        runs.push((r, ev));
    }
    // The median of 5 seeds of 10 cannot be bounded by the median of the 10; it is
    // printed beside the README's for a reader.
    let mut finals: Vec<f64> = runs.iter().map(|(r, _)| r.simulation.final_true_error_mm).collect();
    finals.sort_by(f64::total_cmp);
    eprintln!(
        "{name}: final error median over seeds 0–4 {:.3} mm (README over 0–9: {})",
        finals[finals.len() / 2],
        claim.median_mm
    );
    runs
}

/// Largest relative error of p1..p7 of the final calibration against truth.
fn worst_p(ev: &Evaluation) -> Option<f64> {
    ev.params.as_ref().map(|ps| {
        ps.iter()
            .filter_map(|p| p.relative_error)
            .map(f64::abs)
            .fold(0.0, f64::max)
    })
}

/// A single approach: within the 12-step bar, no rig change declared (the README's
/// "0 of 35 runs" false detections), PBVS from step 3 once the rig is calibrated.
fn single_approach(name: &str, pbvs_from: usize) -> Vec<(RenderedRun, Evaluation)> {
    let runs = rendered_scenario(name);
    for (seed, (r, _)) in SEEDS.zip(&runs) {
        assert!(r.simulation.steps <= MAX_STEPS_PER_APPROACH, "{name} seed {seed}");
        assert!(
            r.report.summary.rig_changes.is_empty(),
            "{name} seed {seed}: the rig never moved: {:?}",
            r.report.summary.rig_changes
        );
        assert_eq!(
            r.simulation.pbvs_from_step,
            Some(pbvs_from),
            "{name} seed {seed}: PBVS from"
        );
    }
    runs
}

#[test]
fn rendered_paper() {
    single_approach("paper", 3);
}

#[test]
fn rendered_second_rig() {
    single_approach("second-rig", 3);
}

/// The README's lens-distortion section, rendered `distortion` seeds 0–4: k1
/// −0.156…−0.158 (within 10 % of −0.15, every seed), r_pq median
/// 0.63–0.79 mm and p95 0.68–1.11 mm over every frame (the README said 0.68–0.95 until
/// this test: seed 0's p95 is 1.11 mm, `evaluate` says so too).
#[test]
fn rendered_distortion() {
    for (seed, (r, ev)) in SEEDS.zip(single_approach("distortion", 3)) {
        let k1 = r.report.summary.calibration.k1.expect("k1 in the summary");
        assert!(
            (k1 + 0.15).abs() <= 0.015,
            "seed {seed}: k1 {k1} not within 10 % of −0.15"
        );
        assert!(
            (-0.1585..=-0.1555).contains(&k1),
            "seed {seed}: k1 {k1} (README −0.156…−0.158)"
        );
        let (median, p95) = (
            ev.r_pq.norm_mm.median.expect("r_pq"),
            ev.r_pq.norm_mm.p95.expect("r_pq"),
        );
        assert!(
            (0.63 - ROUNDING_MM..=0.79 + ROUNDING_MM).contains(&median),
            "seed {seed}: r_pq median {median} mm (README 0.63–0.79)"
        );
        assert!(
            (0.68 - ROUNDING_MM..=1.11 + ROUNDING_MM).contains(&p95),
            "seed {seed}: r_pq p95 {p95} mm (README 0.68–1.11)"
        );
    }
}

/// The README's 4:2:0 section, `cluttered-jpeg` seeds 0–4 (since the weak arcs' ellipse
/// fill): r_pq median 0.78 / 0.63 / 0.71 / 0.31 / 0.53 mm over every frame, under the 2 mm
/// bar; centroid medians under the 0.15 px bar (README: P 0.038–0.045 px, Q 0.073–0.085 px).
#[test]
fn rendered_cluttered_jpeg() {
    use stereoservo::sim::render::{ChromaSampling, ImageEncoding};
    assert_eq!(
        RenderScenario::by_name("cluttered-jpeg")
            .expect("scenario")
            .render
            .encoding,
        ImageEncoding::Jpeg {
            quality: 85,
            chroma: ChromaSampling::Half
        },
        "cluttered-jpeg writes 4:2:0 q85, what cameras write"
    );
    let readme_rpq = [0.78, 0.63, 0.71, 0.31, 0.53];
    for ((seed, (_, ev)), claimed) in SEEDS.zip(single_approach("cluttered-jpeg", 3)).zip(readme_rpq) {
        let rpq = ev.r_pq.norm_mm.median.expect("r_pq");
        assert!(rpq <= 2.0, "seed {seed}: r_pq median {rpq} mm");
        assert!(
            (rpq - claimed).abs() <= ROUNDING_MM,
            "seed {seed}: r_pq median {rpq} mm (README {claimed})"
        );
        let (p, q) = (
            ev.centroids.target.median.expect("P"),
            ev.centroids.end_effector.median.expect("Q"),
        );
        assert!(p <= 0.15 && q <= 0.15, "seed {seed}: centroid medians P {p} Q {q} px");
        assert!(
            (0.038 - 0.0005..=0.045 + 0.0005).contains(&p) && (0.073 - 0.0005..=0.085 + 0.0005).contains(&q),
            "seed {seed}: centroid medians P {p} Q {q} px (README P 0.038–0.045, Q 0.073–0.085)"
        );
    }
}

/// Photo backgrounds: the README's bars of the photo section (centroid median ≤ 0.2 px, p
/// within 1 %, r_pq median ≤ 2 mm) on seeds 0–4, beside the rendered table's claims;
/// `tests/photo_backgrounds.rs` checks seed 0 frame by frame (clearance, skips).
fn photo(name: &str, pbvs_from: usize) {
    for (seed, (_, ev)) in SEEDS.zip(single_approach(name, pbvs_from)) {
        let (p, q) = (
            ev.centroids.target.median.expect("P"),
            ev.centroids.end_effector.median.expect("Q"),
        );
        assert!(
            p <= 0.2 && q <= 0.2,
            "{name} seed {seed}: centroid medians P {p} Q {q} px"
        );
        let wp = worst_p(&ev).expect("a calibration");
        assert!(wp <= 0.01, "{name} seed {seed}: p off by {:.2} %", 100.0 * wp);
        let rpq = ev.r_pq.norm_mm.median.expect("r_pq");
        assert!(rpq <= 2.0, "{name} seed {seed}: r_pq median {rpq} mm");
    }
}

#[test]
fn rendered_photo_astronaut() {
    photo("photo", 4);
}

#[test]
fn rendered_photo_chelsea() {
    photo("photo-chelsea", 3);
}

#[test]
fn rendered_photo_rocket() {
    photo("photo-rocket", 3);
}

/// The bumped rig, seeds 0–4: both approaches and the retreat in the README's 21 steps,
/// ending within 2 mm; one change declared, within three stations of the bump; p6 of
/// the final calibration within 1 % of the moved rig's; r_pq median ≤ 2 mm over the
/// second half of the second approach (the README's table, which measured seeds 0 and
/// 3; `tests/rig_change.rs` adds the replay and the stale-calibration check on seed 3).
#[test]
fn rendered_bumped_rig() {
    let frames_per_step = AppConfig::default().control.frames_per_step as u64;
    for (seed, (r, _)) in SEEDS.zip(rendered_scenario("bumped-rig")) {
        let summary = &r.report.summary;
        let bump = support::bump_frame(&r.truth);
        assert_eq!(summary.rig_changes.len(), 1, "seed {seed}: {:?}", summary.rig_changes);
        let change = summary.rig_changes[0].frame;
        assert!(
            change >= bump && change < bump + 3 * frames_per_step,
            "seed {seed}: bump at frame {bump}, detected at {change}"
        );
        // The second approach: commands from the detection on, one per station.
        let second_steps = summary.frames.iter().filter(|f| f.frame >= change).count() as u64 / frames_per_step;
        assert!(
            second_steps as usize <= MAX_STEPS_PER_APPROACH,
            "seed {seed}: second approach {second_steps} steps"
        );
        let p = summary.calibration.p.expect("a valid calibration at the end");
        let true_p = r.truth.frames.last().and_then(|f| f.p).expect("per-frame p");
        let p6 = (p[5] / true_p[5] - 1.0).abs();
        assert!(p6 <= 0.01, "seed {seed}: p6 off by {:.2} %", 100.0 * p6);
        let second: Vec<_> = summary.frames.iter().filter(|f| f.frame >= change).collect();
        let mut errors: Vec<f64> = second[second.len() / 2..]
            .iter()
            .map(|f| {
                let truth = r.truth.frames.iter().find(|t| t.frame == f.frame).expect("truth");
                let r_true = truth.r_pq_rig_mm(r.truth.target_rig_mm);
                let est = f.r_pq_rig_mm.expect("r_pq in the second half");
                (0..3).map(|k| (est[k] - r_true[k]).powi(2)).sum::<f64>().sqrt()
            })
            .collect();
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        eprintln!(
            "bumped-rig seed {seed}: bump {bump} detected {change}, second approach {second_steps} steps, p6 {:.2} %, r_pq median {median:.2} mm",
            100.0 * p6
        );
        assert!(median <= 2.0, "seed {seed}: r_pq median {median} mm");
        // What the README measured on seeds 0 and 3: confirmed one station after the
        // bump's own frame, p6 0.04 % / 0.06 %, r_pq median 0.59 / 0.61 mm.
        assert_eq!(
            change,
            bump + frames_per_step,
            "seed {seed}: the README says one station after the bump's own frame"
        );
        if let Some((p6_readme, median_readme)) = match seed {
            0 => Some((0.04, 0.59)),
            3 => Some((0.06, 0.61)),
            _ => None,
        } {
            assert!(
                (100.0 * p6 - p6_readme).abs() <= 0.005 && (median - median_readme).abs() <= ROUNDING_MM,
                "seed {seed}: p6 {:.3} %, r_pq median {median:.3} mm (README {p6_readme} %, {median_readme} mm)",
                100.0 * p6
            );
        }
    }
}
