//! The report over a batch's output directory: one row per recording folder (a folder
//! with a `summary.json` or an `error.txt`), in name order, and, against a baseline
//! directory, a verdict per recording ([`super::compare`]).

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::compare::{Thresholds, Verdict, compare};
use super::{RESULT_FORMAT, RecordingResult, TruthScores, name_problem};
use crate::summary::Summary;

/// The format tag of `report --json`.
pub const REPORT_FORMAT: &str = "stereo-batch-report/1";

/// How a recording's run ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase", tag = "status", content = "error")]
pub enum Status {
    /// It has a summary.
    Ok,
    /// It has an `error.txt` (its line).
    Failed(String),
}

/// One recording of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportRow {
    /// The folder's name.
    pub name: String,
    /// Done or failed.
    #[serde(flatten)]
    pub status: Status,
    /// Frames in the recording.
    pub frames_total: Option<usize>,
    /// Frames the run used.
    pub frames_used: Option<usize>,
    /// Whether the calibration was valid at the end.
    pub calibration_valid: Option<bool>,
    /// The latest valid p.
    pub p: Option<[f64; 7]>,
    /// Frames with a command: the steps this run's controller issued.
    pub commands: Option<usize>,
    /// A closed-loop simulation's own steps and final error (summaries of `simulate`
    /// only; a replayed recording has none).
    pub simulation: Option<crate::summary::SimulationSummary>,
    /// Scores against the recording's truth, when it had one.
    pub truth: Option<TruthScores>,
    /// Wall time of the run, s.
    pub wall_s: Option<f64>,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BatchReport {
    /// Always `stereo-batch-report/1`.
    pub format: String,
    /// The directory reported on.
    pub dir: String,
    /// Its recordings.
    pub rows: Vec<ReportRow>,
    /// The baseline directory, when compared.
    pub baseline: Option<String>,
    /// The thresholds of the verdicts, when compared.
    pub thresholds: Option<Thresholds>,
    /// One verdict per recording of either directory, when compared.
    pub verdicts: Option<Vec<Verdict>>,
    /// How many verdicts are regressions.
    pub regressions: usize,
}

/// A directory that cannot be reported on (exit code 2).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The directory cannot be listed.
    #[error("{}: {error}", path.display())]
    Dir {
        /// The directory.
        path: PathBuf,
        /// Why (part of the message).
        error: std::io::Error,
    },
    /// No recording folder in it.
    #[error("{}: no results (no folder with a summary.json or an error.txt)", path.display())]
    Empty {
        /// The directory.
        path: PathBuf,
    },
    /// A file of a result cannot be read.
    #[error("{}: {message}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

impl BatchReport {
    /// Reads every result in `dir`.
    pub fn read(dir: &Path) -> Result<Self, ReportError> {
        let rows = read_rows(dir)?;
        Ok(Self {
            format: REPORT_FORMAT.into(),
            dir: dir.display().to_string(),
            rows,
            baseline: None,
            thresholds: None,
            verdicts: None,
            regressions: 0,
        })
    }

    /// Adds the verdicts against a baseline report.
    pub fn with_baseline(mut self, baseline: &BatchReport, thresholds: Thresholds) -> Self {
        let verdicts = compare(&self.rows, &baseline.rows, &thresholds);
        self.regressions = verdicts.iter().filter(|v| v.regressed).count();
        self.baseline = Some(baseline.dir.clone());
        self.thresholds = Some(thresholds);
        self.verdicts = Some(verdicts);
        self
    }

    /// The report as pretty JSON, with a final newline.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}")) + "\n"
    }

    /// The report as Markdown: the table, then the comparison when there is one.
    pub fn to_markdown(&self) -> String {
        let mut s = format!("# Batch report: {}\n\n", self.dir);
        let failed = self.rows.iter().filter(|r| r.status != Status::Ok).count();
        s += &format!("{} recordings, {} failed.\n\n", self.rows.len(), failed);
        s += "| recording | status | frames used | calibration | p | r_pq error median / p95 (mm) | commands | final true error (mm) | time (s) |\n";
        s += "|---|---|---|---|---|---|---|---|---|\n";
        for r in &self.rows {
            s += &row_markdown(r);
        }
        s += "\nr_pq error: ‖estimated − true r_pq‖ over the frames with an estimate and truth (recordings with truth only). \
              Commands: frames with a command in this run. Final true error: ‖true r_pq − r*‖ at the recording's last truth frame \
              (r* of the run's configuration), where the recorded robot ended up; a simulated run's own steps and final error \
              are in its summary's `simulation` and shown as `sim:` when present.\n";
        if let (Some(verdicts), Some(baseline), Some(t)) = (&self.verdicts, &self.baseline, &self.thresholds) {
            s += &super::compare::verdicts_markdown(verdicts, baseline, self.regressions, t);
        }
        s
    }
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "–".to_string(), |v| v.to_string())
}

fn row_markdown(r: &ReportRow) -> String {
    let status = match &r.status {
        Status::Ok => "ok".to_string(),
        Status::Failed(e) => format!("failed: {}", e.replace('|', "\\|")),
    };
    let frames = match (r.frames_used, r.frames_total) {
        (Some(u), Some(t)) => format!("{u} / {t}"),
        _ => "–".into(),
    };
    let calib = opt(r.calibration_valid.map(|v| if v { "valid" } else { "not valid" }));
    let p = r.p.map_or_else(
        || "–".to_string(),
        |p| {
            format!(
                "[{:.2}, {:.2}, {:.2}, {:.2}, {:.2}, {:.3}, {:.1}]",
                p[0], p[1], p[2], p[3], p[4], p[5], p[6]
            )
        },
    );
    let t = r.truth.as_ref();
    let rpq = match t.map(|t| (t.r_pq_error_median_mm, t.r_pq_error_p95_mm)) {
        Some((Some(m), Some(q))) => format!("{m:.2} / {q:.2}"),
        Some(_) => "no estimate".into(),
        None => "no truth".into(),
    };
    let mut commands = opt(r.commands);
    let mut final_err = opt(t.and_then(|t| t.final_true_error_mm).map(|e| format!("{e:.2}")));
    if let Some(sim) = &r.simulation {
        commands += &format!(" (sim: {} steps)", sim.steps);
        final_err += &format!(" (sim: {:.2})", sim.final_true_error_mm);
    }
    let time = opt(r.wall_s.map(|w| format!("{w:.2}")));
    format!(
        "| {} | {status} | {frames} | {calib} | {p} | {rpq} | {commands} | {final_err} | {time} |\n",
        r.name
    )
}

fn read_rows(dir: &Path) -> Result<Vec<ReportRow>, ReportError> {
    let listing = std::fs::read_dir(dir).map_err(|error| ReportError::Dir {
        path: dir.to_path_buf(),
        error,
    })?;
    let mut names = Vec::new();
    for entry in listing {
        let entry = entry.map_err(|error| ReportError::Dir {
            path: dir.to_path_buf(),
            error,
        })?;
        let Some(name) = entry.file_name().to_str().map(str::to_string) else {
            continue;
        };
        let sub = entry.path();
        let has = |f: &str| sub.join(f).is_file();
        if name_problem(&name).is_none() && sub.is_dir() && (has("summary.json") || has("error.txt")) {
            names.push(name);
        }
    }
    if names.is_empty() {
        return Err(ReportError::Empty {
            path: dir.to_path_buf(),
        });
    }
    names.sort();
    names.iter().map(|n| read_row(&dir.join(n), n)).collect()
}

fn read_row(sub: &Path, name: &str) -> Result<ReportRow, ReportError> {
    let summary_path = sub.join("summary.json");
    let mut row = ReportRow {
        name: name.into(),
        status: Status::Ok,
        frames_total: None,
        frames_used: None,
        calibration_valid: None,
        p: None,
        commands: None,
        simulation: None,
        truth: None,
        wall_s: None,
    };
    if !summary_path.is_file() {
        let path = sub.join("error.txt");
        let text = std::fs::read_to_string(&path).map_err(|e| ReportError::File {
            path: path.clone(),
            message: e.to_string(),
        })?;
        row.status = Status::Failed(text.lines().next().unwrap_or("").trim().to_string());
        return Ok(row);
    }
    let s = Summary::read(&summary_path).map_err(|e| ReportError::File {
        path: summary_path.clone(),
        message: e.to_string(),
    })?;
    row.frames_total = Some(s.frames_total);
    row.frames_used = Some(s.frames_used);
    row.calibration_valid = Some(s.calibration.valid);
    row.p = s.calibration.p;
    row.commands = Some(s.frames.iter().filter(|f| f.command_robot_mm.is_some()).count());
    row.simulation = s.simulation.clone();
    let result_path = sub.join("result.json");
    if result_path.is_file() {
        let result = read_result(&result_path)?;
        row.truth = result.truth;
        row.wall_s = Some(result.wall_s);
    }
    Ok(row)
}

fn read_result(path: &Path) -> Result<RecordingResult, ReportError> {
    let bad = |message: String| ReportError::File {
        path: path.to_path_buf(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let r: RecordingResult =
        serde_json::from_str(&text).map_err(|e| bad(format!("not a {RESULT_FORMAT} document: {e}")))?;
    if r.format != RESULT_FORMAT {
        return Err(bad(format!("format is {:?}, not {RESULT_FORMAT}", r.format)));
    }
    Ok(r)
}
