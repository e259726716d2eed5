//! A run against a baseline run, recording by recording (matched by name).
//!
//! A recording has **regressed** when any of these holds ([`Thresholds`], defaults):
//! - it failed (or is missing) in this run but not in the baseline; a recording that is
//!   new here and failed counts too;
//! - frames used dropped by more than 2 % of the baseline's frames total;
//! - the calibration was valid in the baseline and is not now;
//! - some p_i moved by more than 1 % of |p_i| of the baseline (both valid): the same
//!   recording should calibrate the same rig;
//! - the median r_pq error against truth (recordings with truth) grew by more than
//!   max(0.5 mm, 20 % of the baseline's), or the baseline had one and this run has none.
//!
//! Everything else is **ok** (improvements included); the differences are shown either
//! way. Wall time is shown, never judged: it depends on the machine's load.

use serde::Serialize;

use super::report::{ReportRow, Status};

/// The regression thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Thresholds {
    /// Largest drop of frames used, as a fraction of the baseline's frames total.
    pub frames_used_drop: f64,
    /// Largest change of any p_i, as a fraction of the baseline's |p_i|.
    pub p_relative_change: f64,
    /// Largest growth of the median r_pq error, mm …
    pub r_pq_growth_mm: f64,
    /// … or as a fraction of the baseline's, whichever is larger.
    pub r_pq_growth_relative: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            frames_used_drop: 0.02,
            p_relative_change: 0.01,
            r_pq_growth_mm: 0.5,
            r_pq_growth_relative: 0.2,
        }
    }
}

/// The verdict on one recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// The recording's name.
    pub name: String,
    /// `ok`, `regressed`, `new` (not in the baseline) or `missing` (only in the
    /// baseline).
    pub verdict: &'static str,
    /// Whether it counts as a regression.
    pub regressed: bool,
    /// Why, one reason per threshold crossed.
    pub reasons: Vec<String>,
    /// Frames used now − in the baseline.
    pub frames_used_change: Option<i64>,
    /// Largest |Δp_i| / |p_i| of the baseline.
    pub p_max_relative_change: Option<f64>,
    /// Median r_pq error now − in the baseline, mm.
    pub r_pq_median_change_mm: Option<f64>,
    /// Wall time now − in the baseline, s (not judged).
    pub wall_change_s: Option<f64>,
}

/// The verdicts, in name order, over the recordings of both runs.
pub fn compare(current: &[ReportRow], baseline: &[ReportRow], th: &Thresholds) -> Vec<Verdict> {
    let mut names: Vec<&str> = current.iter().chain(baseline).map(|r| r.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    let find = |rows: &'_ [ReportRow], n: &str| rows.iter().find(|r| r.name == n).cloned();
    names
        .into_iter()
        .map(|n| verdict(n, find(current, n).as_ref(), find(baseline, n).as_ref(), th))
        .collect()
}

fn verdict(name: &str, now: Option<&ReportRow>, base: Option<&ReportRow>, th: &Thresholds) -> Verdict {
    let mut v = Verdict {
        name: name.into(),
        verdict: "ok",
        regressed: false,
        reasons: Vec::new(),
        frames_used_change: None,
        p_max_relative_change: None,
        r_pq_median_change_mm: None,
        wall_change_s: None,
    };
    let ok = |r: &ReportRow| r.status == Status::Ok;
    match (now, base) {
        (None, Some(b)) => {
            v.verdict = "missing";
            v.regressed = ok(b);
            v.reasons.push("in the baseline, not in this run".into());
        }
        (Some(n), None) => {
            v.verdict = "new";
            if let Status::Failed(e) = &n.status {
                v.regressed = true;
                v.reasons.push(format!("failed ({e}); not in the baseline"));
            }
        }
        (Some(n), Some(b)) => judge(&mut v, n, b, th),
        (None, None) => {}
    }
    if v.regressed {
        v.verdict = "regressed";
    }
    v
}

fn judge(v: &mut Verdict, now: &ReportRow, base: &ReportRow, th: &Thresholds) {
    match (&now.status, &base.status) {
        (Status::Failed(e), Status::Ok) => {
            v.regressed = true;
            v.reasons.push(format!("failed: {e}"));
            return;
        }
        (Status::Failed(_), Status::Failed(_)) => {
            v.reasons.push("failed in both".into());
            return;
        }
        (Status::Ok, Status::Failed(_)) => v.reasons.push("fixed: failed in the baseline".into()),
        (Status::Ok, Status::Ok) => {}
    }
    let mut flag = |reason: String| {
        v.regressed = true;
        v.reasons.push(reason);
    };
    if let (Some(u), Some(bu), Some(bt)) = (now.frames_used, base.frames_used, base.frames_total) {
        let change = u as i64 - bu as i64;
        v.frames_used_change = Some(change);
        if (-change) as f64 > th.frames_used_drop * bt as f64 {
            flag(format!(
                "frames used {bu} → {u} (drop > {:.0} % of {bt})",
                th.frames_used_drop * 100.0
            ));
        }
    }
    if base.calibration_valid == Some(true) && now.calibration_valid != Some(true) {
        flag("calibration valid → not valid".into());
    }
    if let (Some(p), Some(bp)) = (now.p, base.p) {
        let rel = (0..7)
            .map(|i| (p[i] - bp[i]).abs() / bp[i].abs().max(f64::MIN_POSITIVE))
            .fold(0.0, f64::max);
        v.p_max_relative_change = Some(rel);
        if rel > th.p_relative_change {
            flag(format!(
                "p moved by {:.2} % (> {:.0} %)",
                rel * 100.0,
                th.p_relative_change * 100.0
            ));
        }
    }
    let median = |r: &ReportRow| r.truth.as_ref().and_then(|t| t.r_pq_error_median_mm);
    match (median(now), median(base)) {
        (Some(m), Some(bm)) => {
            v.r_pq_median_change_mm = Some(m - bm);
            let allowed = th.r_pq_growth_mm.max(th.r_pq_growth_relative * bm);
            if m - bm > allowed {
                flag(format!(
                    "median r_pq error {bm:.2} → {m:.2} mm (growth > {allowed:.2} mm)"
                ));
            }
        }
        (None, Some(bm)) => flag(format!("median r_pq error {bm:.2} mm → none (no estimate with truth)")),
        _ => {}
    }
    if let (Some(w), Some(bw)) = (now.wall_s, base.wall_s) {
        v.wall_change_s = Some(w - bw);
    }
}

/// The comparison section of the Markdown report.
pub(super) fn verdicts_markdown(verdicts: &[Verdict], baseline: &str, regressions: usize, t: &Thresholds) -> String {
    let mut s = format!("\n## Against the baseline {baseline}\n\n{regressions} regressed.\n\n");
    s += "| recording | verdict | Δ frames used | max Δp/p | Δ median r_pq error (mm) | Δ time (s) | why |\n";
    s += "|---|---|---|---|---|---|---|\n";
    let o = |x: Option<String>| x.unwrap_or_else(|| "–".into());
    for v in verdicts {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            v.name,
            v.verdict,
            o(v.frames_used_change.map(|c| format!("{c:+}"))),
            o(v.p_max_relative_change.map(|c| format!("{:.3} %", c * 100.0))),
            o(v.r_pq_median_change_mm.map(|c| format!("{c:+.2}"))),
            o(v.wall_change_s.map(|c| format!("{c:+.2}"))),
            v.reasons.join("; ").replace('|', "\\|"),
        );
    }
    s += &format!(
        "\nRegressed: failed or missing where the baseline did not; frames used down by > {:.0} % of the total; \
         calibration valid → not valid; any p_i moved by > {:.0} %; median r_pq error up by > max({} mm, {:.0} %). \
         Time is not judged.\n",
        t.frames_used_drop * 100.0,
        t.p_relative_change * 100.0,
        t.r_pq_growth_mm,
        t.r_pq_growth_relative * 100.0
    );
    s
}
