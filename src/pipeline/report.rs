//! What a run reports besides its summary: per-stage timing, throughput and latency.

use serde::Serialize;

use crate::stats::percentile;
use crate::summary::Summary;

/// Per-stage timing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageStats {
    /// Stage name.
    pub name: &'static str,
    /// Frames through the stage.
    pub frames: usize,
    /// Median time per frame, ms.
    pub p50_ms: f64,
    /// 99th percentile of the time per frame, ms.
    pub p99_ms: f64,
}

impl StageStats {
    /// The statistics of a stage's per-frame times, ms.
    pub fn of(name: &'static str, times_ms: &[f64]) -> Self {
        Self {
            name,
            frames: times_ms.len(),
            p50_ms: percentile(times_ms, 0.5),
            p99_ms: percentile(times_ms, 0.99),
        }
    }
}

/// What a run reports besides the summary.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// The summary.
    pub summary: Summary,
    /// Per-stage timing.
    pub stages: Vec<StageStats>,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Pairs per second over the whole run.
    pub pairs_per_s: f64,
    /// Latency from a decoded pair to its decision: p50 and p99, ms.
    pub latency_ms: (f64, f64),
    /// Frames whose decision came later than their real-time deadline (with `realtime`).
    pub missed_deadlines: usize,
    /// The most image bytes in flight at once, MB (bounded by `[pipeline] in_flight_mb`,
    /// or one pair when a pair is larger).
    pub in_flight_peak_mb: f64,
    /// Notes from the source.
    pub notes: Vec<String>,
    /// Where the recording was cut, if it was.
    pub truncated: Option<String>,
}

impl RunReport {
    /// The per-stage table as text.
    pub fn stage_table(&self) -> String {
        let mut s = format!("{:<10} {:>7} {:>10} {:>10}\n", "stage", "frames", "p50 ms", "p99 ms");
        for st in &self.stages {
            s += &format!(
                "{:<10} {:>7} {:>10.3} {:>10.3}\n",
                st.name, st.frames, st.p50_ms, st.p99_ms
            );
        }
        s += &format!(
            "{} pairs in {:.2} s: {:.1} pairs/s; decoded pair to decision p50 {:.3} ms, p99 {:.3} ms; \
             images in flight ≤ {:.1} MB",
            self.summary.frames_total,
            self.wall_s,
            self.pairs_per_s,
            self.latency_ms.0,
            self.latency_ms.1,
            self.in_flight_peak_mb
        );
        s
    }
}
