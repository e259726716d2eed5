//! The Markdown report of an [`Evaluation`]: a header line, then one section each for
//! the calibration, the centroid error, the r_pq error, the skipped frames and the
//! control.

use std::fmt::Write as _;

use super::{BORDER_MARGIN_PX, Evaluation, RpqErrors, SkipReport, Stats};

/// Skipped frames listed one per row at most.
const SKIP_ROWS: usize = 100;

fn opt(x: Option<f64>, digits: usize) -> String {
    match x {
        Some(v) => format!("{v:.digits$}"),
        None => "–".to_string(),
    }
}

fn stats_row(name: &str, s: &Stats, digits: usize) -> String {
    format!(
        "| {name} | {} | {} | {} | {} |\n",
        s.count,
        opt(s.median, digits),
        opt(s.p95, digits),
        opt(s.max, digits)
    )
}

fn frame_list(frames: &[u64]) -> String {
    const SHOWN: usize = 50;
    let mut s = frames
        .iter()
        .take(SHOWN)
        .map(|f| f.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    if frames.len() > SHOWN {
        let _ = write!(s, ", … ({} more)", frames.len() - SHOWN);
    }
    s
}

impl Evaluation {
    /// The evaluation as a Markdown report.
    pub fn to_markdown(&self) -> String {
        let mut md = String::new();
        self.write_header(&mut md);
        self.write_calibration(&mut md);
        self.write_centroids(&mut md);
        write_r_pq(&mut md, &self.r_pq);
        self.write_hand_eye(&mut md);
        write_skips(&mut md, &self.skips);
        self.write_control(&mut md);
        md
    }

    fn write_header(&self, md: &mut String) {
        let _ = writeln!(md, "# Evaluation against ground truth\n");
        let _ = writeln!(
            md,
            "Frames: {} total, {} used, {} without truth. Image {}×{} px ({}). r* = [{:.1}, {:.1}, {:.1}] mm.\n",
            self.frames_total,
            self.frames_used,
            self.frames_without_truth,
            self.image_size_px[0],
            self.image_size_px[1],
            if self.image_size_known {
                "from the recording"
            } else {
                "inferred from the principal point"
            },
            self.r_star_rig_mm[0],
            self.r_star_rig_mm[1],
            self.r_star_rig_mm[2],
        );
    }

    fn write_calibration(&self, md: &mut String) {
        let _ = writeln!(md, "## Calibration\n");
        let Some(ps) = &self.params else {
            let _ = writeln!(md, "No valid calibration: parameter errors not available.\n");
            return;
        };
        let _ = writeln!(
            md,
            "Latest valid estimate at frame {}.\n",
            self.calibration_at_frame.map_or("?".to_string(), |f| f.to_string())
        );
        md.push_str("| param | meaning | true | estimate | error | relative |\n|---|---|---|---|---|---|\n");
        for p in ps {
            let _ = writeln!(
                md,
                "| {} | {} | {:.4} | {:.4} | {:+.4} | {} |",
                p.param,
                p.name,
                p.truth,
                p.estimate,
                p.error,
                p.relative_error
                    .map_or("–".to_string(), |r| format!("{:+.3} %", 100.0 * r)),
            );
        }
        md.push('\n');
    }

    /// The hand-eye rotation's error and the robot-frame r_pq errors, when there are
    /// any (nothing is written otherwise).
    fn write_hand_eye(&self, md: &mut String) {
        if self.rig_from_robot_error_deg.is_none() && self.r_pq_robot.is_none() {
            return;
        }
        let _ = writeln!(md, "## Hand-eye rotation and r_pq in the robot frame\n");
        if let Some(deg) = self.rig_from_robot_error_deg {
            let _ = writeln!(md, "Rotation error (angle of R_est · R_trueᵀ): {deg:.3}°.\n");
        }
        if let Some(r) = &self.r_pq_robot {
            md.push_str("r_pq error, robot frame, against the true r_pq turned by the true rotation (mm):\n\n");
            md.push_str("| quantity | n | median | p95 | max |\n|---|---|---|---|---|\n");
            md.push_str(&stats_row("‖error‖", &r.norm_mm, 2));
            for a in &r.axes {
                md.push_str(&stats_row(&format!("|error {}|", a.axis), &a.absolute, 2));
            }
            md.push('\n');
        }
    }

    fn write_centroids(&self, md: &mut String) {
        let _ = writeln!(md, "## Centroid error (px, both cameras pooled)\n");
        md.push_str("| marker | n | median | p95 | max |\n|---|---|---|---|---|\n");
        md.push_str(&stats_row("target", &self.centroids.target, 3));
        md.push_str(&stats_row("end-effector", &self.centroids.end_effector, 3));
        md.push('\n');
    }

    fn write_control(&self, md: &mut String) {
        let p = &self.pbvs;
        let _ = writeln!(md, "## Control\n");
        match (p.first_frame, p.from_step) {
            (Some(f), Some(st)) => {
                let _ = writeln!(
                    md,
                    "PBVS took over at frame {f}, step {st} ({} commands in all).",
                    p.commanded_frames
                );
            }
            _ => {
                let _ = writeln!(md, "PBVS never took over ({} commands in all).", p.commanded_frames);
            }
        }
        if let Some(sim) = &p.simulation {
            let _ = writeln!(
                md,
                "Simulation: {} steps, {}, final true error {:.2} mm, PBVS from step {}{}.",
                sim.steps,
                if sim.converged { "converged" } else { "did not converge" },
                sim.final_true_error_mm,
                sim.pbvs_from_step.map_or("–".to_string(), |s| s.to_string()),
                match p.agrees_with_simulation {
                    Some(false) => " (disagrees with the frames)",
                    _ => "",
                }
            );
        }
        if let Some(fe) = &self.final_error {
            let _ = writeln!(
                md,
                "At the last frame ({}): ‖true r_pq − r*‖ = {:.2} mm, ‖estimated r_pq − r*‖ = {} mm.",
                fe.frame,
                fe.true_error_mm,
                opt(fe.estimated_error_mm, 2)
            );
        }
    }
}

fn write_r_pq(md: &mut String, r: &RpqErrors) {
    let _ = writeln!(md, "## r_pq error (mm)\n");
    md.push_str("| quantity | n | median | p95 | max |\n|---|---|---|---|---|\n");
    md.push_str(&stats_row("‖error‖", &r.norm_mm, 2));
    for a in &r.axes {
        md.push_str(&stats_row(&format!("|error {}|", a.axis), &a.absolute, 2));
    }
    md.push('\n');
    md.push_str("Bias (mean signed error): ");
    md.push_str(
        &r.axes
            .iter()
            .map(|a| format!("{} {} mm", a.axis, opt(a.signed.mean, 2)))
            .collect::<Vec<_>>()
            .join(", "),
    );
    md.push_str("\n\n");
    if !r.by_depth.is_empty() {
        md.push_str("By true end-effector depth Zq:\n\n| Zq (mm) | n | median | p95 | max |\n|---|---|---|---|---|\n");
        for b in &r.by_depth {
            md.push_str(&stats_row(
                &format!("{:.0}–{:.0}", b.zq_from_mm, b.zq_to_mm),
                &b.error_mm,
                2,
            ));
        }
        md.push('\n');
    }
}

fn write_skips(md: &mut String, s: &SkipReport) {
    let _ = writeln!(md, "## Skipped frames\n");
    let _ = writeln!(
        md,
        "{} skipped: {} justified, {} unexplained (truth shows both markers ≥ {BORDER_MARGIN_PX} px inside the image).",
        s.count, s.justified, s.unexplained
    );
    if s.unexplained > 0 {
        let _ = writeln!(md, "Unexplained: {}.", frame_list(&s.unexplained_frames));
    }
    let _ = writeln!(
        md,
        "Missed skips (used although a marker was not fully visible): {}.",
        s.missed
    );
    if s.missed > 0 {
        let _ = writeln!(md, "Missed: {}.", frame_list(&s.missed_frames));
    }
    md.push('\n');
    if !s.frames.is_empty() {
        md.push_str("| frame | reason | truth | verdict |\n|---|---|---|---|\n");
        for f in s.frames.iter().take(SKIP_ROWS) {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} |",
                f.frame,
                f.reason.replace('|', "\\|").replace('\n', " "),
                f.truth_says,
                if f.justified { "justified" } else { "unexplained" }
            );
        }
        if s.frames.len() > SKIP_ROWS {
            let _ = writeln!(md, "| … | {} more | | |", s.frames.len() - SKIP_ROWS);
        }
        md.push('\n');
    }
}
