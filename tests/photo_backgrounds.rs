//! The rendered closed loop over real photographs with same-hue distractors (large
//! red-orange regions touching the border, non-round ones, small round-ish yellow and red
//! ones): every frame evaluated against the renderer's truth.

use stereoservo::config::AppConfig;
use stereoservo::control::ControllerKind;
use stereoservo::evaluate::evaluate;
use stereoservo::rig::Side;
use stereoservo::sim::closed_loop::{RenderScenario, RenderedRunOptions, run_rendered};
use stereoservo::sim::render::StereoRenderer;
use stereoservo::vision::{VisionConfig, class_mask};

/// The condition: the markers stay this far clear of same-hue regions, px.
const CLEARANCE_PX: f64 = 8.0;

/// Checks from the render whether every frame's markers are `CLEARANCE_PX` clear of the
/// background's pixels of their own colour class. Returns the same-hue pixel counts
/// (red, yellow) of the left background (the distractors) and the first violation.
fn check_clearance(
    scn: &RenderScenario,
    seed: u64,
    run: &stereoservo::sim::closed_loop::RenderedRun,
) -> ([usize; 2], Option<String>) {
    let renderer = StereoRenderer::new(&scn.scene.rig, scn.render.clone(), seed).expect("renderer");
    let vision = VisionConfig::default();
    let cfg = &scn.render;
    let mut counts = [0; 2];
    let mut violation = None;
    for side in [Side::Left, Side::Right] {
        let bg = renderer.background(side);
        let ku = scn.scene.rig.camera(side).ku;
        let masks = [class_mask(&bg, &vision.end_effector), class_mask(&bg, &vision.target)];
        if side == Side::Left {
            counts = masks.each_ref().map(|m| m.pixels().filter(|p| p.0[0] != 0).count());
        }
        for f in &run.truth.frames {
            let marks = [
                (
                    f.end_effector_px,
                    cfg.end_effector.radius_mm,
                    f.end_effector_rig_mm[2],
                    &masks[0],
                ),
                (f.target_px, cfg.target.radius_mm, run.truth.target_rig_mm[2], &masks[1]),
            ];
            for (px, radius_mm, z_mm, mask) in marks {
                let [u, v] = if side == Side::Left { px.left } else { px.right };
                // the silhouette of an off-axis sphere is up to ~8 % wider than ku R / Z
                let reach = 1.08 * ku * radius_mm / z_mm + 1.0 + CLEARANCE_PX;
                let (x0, x1) = ((u - reach).floor().max(0.0) as u32, (u + reach).ceil() as u32);
                let (y0, y1) = ((v - reach).floor().max(0.0) as u32, (v + reach).ceil() as u32);
                for y in y0..=y1.min(mask.height() - 1) {
                    for x in x0..=x1.min(mask.width() - 1) {
                        let near = (x as f64 - u).hypot(y as f64 - v) <= reach;
                        if near && mask.get_pixel(x, y).0[0] != 0 && violation.is_none() {
                            violation = Some(format!(
                                "frame {}: a same-hue pixel ({x}, {y}) within {CLEARANCE_PX} px of a marker at ({u:.0}, {v:.0}) in the {} view",
                                f.frame,
                                side.name()
                            ));
                        }
                    }
                }
            }
        }
    }
    (counts, violation)
}

/// Records a failed check (every photograph is run and reported before the test fails).
macro_rules! check {
    ($failures:ident, $cond:expr, $($fmt:tt)+) => {
        let ok: bool = $cond;
        if !ok {
            $failures.push(format!($($fmt)+));
        }
    };
}

/// A blob other than the marker lies at least the clearance plus a radius from it; the
/// marker's own centroid is within a pixel even on the worst frame.
const WRONG_BLOB_PX: f64 = 2.0;

/// The accuracy bars on real-photograph backgrounds: centroid error median,
/// px; worst relative error of p1..p7; r_pq error median over every frame, mm.
const CENTROID_MEDIAN_PX: f64 = 0.2;
const P_RELATIVE: f64 = 0.01;
const R_PQ_MEDIAN_MM: f64 = 2.0;

#[test]
fn photo_backgrounds_with_same_hue_distractors() {
    // On every frame the markers are found, and they are the markers (no good frame
    // skipped, no frame with a centroid more than WRONG_BLOB_PX off), the calibration
    // becomes valid and the loop converges; and the accuracy bars hold: centroid
    // median ≤ 0.2 px, p within 1 %, r_pq median ≤ 2 mm. Measured (seed 0): astronaut P
    // 0.025 / Q 0.017 px, p within 0.91 % (p7; p1..p4 0.6–0.9 %, as on the plain paper
    // scene's 0.5–0.8 %: the straight approach leaves the principal points weakly
    // determined), r_pq 0.58 mm; chelsea P 0.031 / Q 0.054 px, p within 0.98 % (p2),
    // r_pq 0.95 mm. The bundled `rocket` is left out: its placement leaves a lamp within
    // 8 px of the path.
    let mut failures: Vec<String> = Vec::new();
    // `rocket`'s placement leaves a lamp within 8 px of the path, so the clearance
    // does not hold there: its clearance is reported, not asserted, and every other bar is.
    for (name, clear) in [("astronaut", true), ("chelsea", true), ("rocket", false)] {
        let seed = 0;
        let scn = RenderScenario::by_name(&format!("photo-{name}")).expect("scenario");
        let opts = RenderedRunOptions {
            seed,
            ..RenderedRunOptions::default()
        };
        let run = run_rendered(
            &scn,
            AppConfig::default().stages(),
            ControllerKind::Mixed,
            &opts,
            Vec::new(),
        )
        .expect("rendered run");
        let ([red, yellow], violation) = check_clearance(&scn, seed, &run);
        let s = &run.report.summary;
        let e = evaluate(s, &run.truth, scn.r_star_rig_mm);
        let c = &e.centroids;
        let params: Vec<String> = e
            .params
            .iter()
            .flatten()
            .map(|p| format!("{} {:+.2} %", p.param, 100.0 * p.relative_error.unwrap_or(0.0)))
            .collect();
        eprintln!(
            "{name}: frames {}/{} used, unexplained skips {}, centroid P median {:?} max {:?}, Q median {:?} max {:?}, \
             r_pq median {:?} p95 {:?}, steps {}, final {:.2} mm, same-hue px: red {red} yellow {yellow}, {params:?}",
            e.frames_used,
            e.frames_total,
            e.skips.unexplained,
            c.target.median,
            c.target.max,
            c.end_effector.median,
            c.end_effector.max,
            e.r_pq.norm_mm.median,
            e.r_pq.norm_mm.p95,
            run.simulation.steps,
            run.simulation.final_true_error_mm
        );
        // The condition holds on this run (else the test would be easier or
        // impossible without saying so), and distractors of at least the mark's area
        // (≈ 1000 px) are in view.
        if clear {
            check!(failures, violation.is_none(), "{name}: {violation:?}");
        } else {
            eprintln!("{name}: clearance not asserted: {violation:?}");
        }
        check!(
            failures,
            red + yellow >= 1000,
            "{name}: only {red} red and {yellow} yellow pixels"
        );
        check!(
            failures,
            e.skips.unexplained == 0,
            "{name}: good frames skipped: {:?}",
            e.skips.frames
        );
        check!(
            failures,
            e.frames_used == e.frames_total,
            "{name}: {} of {} frames used",
            e.frames_used,
            e.frames_total
        );
        for (m, st) in [("P", &c.target), ("Q", &c.end_effector)] {
            let max = st.max.unwrap_or(f64::INFINITY);
            check!(
                failures,
                max <= WRONG_BLOB_PX,
                "{name}: centroid error of {m} up to {max} px"
            );
        }
        check!(failures, e.calibration_valid, "{name}: calibration not valid");
        for (m, st) in [("P", &c.target), ("Q", &c.end_effector)] {
            let median = st.median.unwrap_or(f64::INFINITY);
            check!(
                failures,
                median <= CENTROID_MEDIAN_PX,
                "{name}: centroid error median of {m} {median} px"
            );
        }
        for p in e.params.iter().flatten() {
            let rel = p.relative_error.map_or(f64::INFINITY, f64::abs);
            check!(
                failures,
                rel <= P_RELATIVE,
                "{name}: {} off by {:.2} %",
                p.param,
                100.0 * rel
            );
        }
        let r_pq = e.r_pq.norm_mm.median.unwrap_or(f64::INFINITY);
        check!(failures, r_pq <= R_PQ_MEDIAN_MM, "{name}: r_pq error median {r_pq} mm");
        check!(failures, run.simulation.converged, "{name}: {:?}", run.simulation);
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
