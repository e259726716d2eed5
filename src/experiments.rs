//! The paper's experiments of section VI, reproduced in simulation: Table III (steps and
//! final error of PBVS with a known calibration, IBVS and the mixed method) and the depth
//! experiment of section VI-A (Fig. 6: the relative depth estimated with the
//! self-calibrated rig while the mark moves from 600 to 1800 mm towards a target at
//! 1900 mm).

use nalgebra::{Matrix3, Vector3};

use crate::calibration::{
    CalibrationConfig, ParameterPrior, RelativePositionEstimator, Station, UsableCalibration, WindowData, calibrate,
    estimate_relative_position,
};
use crate::control::{Controller, ControllerKind};
use crate::model::MarkerPixels;
use crate::rig::StereoRig;
use crate::sim::point::{Scenario, SimConfig, SimResult, simulate};
use crate::sim::rng::SimRng;
use crate::stats::{median, percentile};

/// Runs the controller `choice` on `scn` with settings `cfg`.
pub fn run_controller(choice: Controller, scn: &Scenario, cfg: &SimConfig) -> SimResult {
    let mut cfg = cfg.clone();
    let kind = choice.configure(scn.rig.p_vector(scn.target_rig_mm().z), &mut cfg.control);
    simulate(scn, kind, &cfg)
}

/// One row of Table III: a controller at one noise level, over several seeds.
#[derive(Debug, Clone)]
pub struct TableRow {
    /// The controller.
    pub controller: Controller,
    /// Pixel noise, px.
    pub noise_px: f64,
    /// Seeds run.
    pub runs: usize,
    /// Runs that declared arrival.
    pub converged: usize,
    /// Median of the steps.
    pub median_steps: f64,
    /// Largest number of steps.
    pub max_steps: usize,
    /// Median final true error, mm.
    pub median_error_mm: f64,
    /// 90th percentile of the final true error, mm.
    pub p90_error_mm: f64,
    /// Median step at which PBVS took over (mixed), when it did.
    pub median_pbvs_from: Option<f64>,
}

/// Runs one row of Table III over `seeds`.
pub fn table_row(
    controller: Controller,
    scn: &Scenario,
    base: &SimConfig,
    noise_px: f64,
    seeds: std::ops::Range<u64>,
) -> TableRow {
    table_row_ticking(controller, scn, base, noise_px, seeds, &|| {})
}

/// [`table_row`], calling `tick` after each run.
fn table_row_ticking(
    controller: Controller,
    scn: &Scenario,
    base: &SimConfig,
    noise_px: f64,
    seeds: std::ops::Range<u64>,
    tick: &dyn Fn(),
) -> TableRow {
    let results: Vec<SimResult> = seeds
        .map(|seed| {
            let r = run_controller(
                controller,
                scn,
                &SimConfig {
                    noise_px,
                    seed,
                    ..base.clone()
                },
            );
            tick();
            r
        })
        .collect();
    let steps: Vec<f64> = results.iter().map(|r| r.steps as f64).collect();
    let errs: Vec<f64> = results.iter().map(|r| r.final_true_error_mm).collect();
    let pbvs: Vec<f64> = results
        .iter()
        .filter_map(|r| r.pbvs_from_step.map(|s| s as f64))
        .collect();
    TableRow {
        controller,
        noise_px,
        runs: results.len(),
        converged: results.iter().filter(|r| r.converged).count(),
        median_steps: median(&steps),
        max_steps: results.iter().map(|r| r.steps).max().unwrap_or(0),
        median_error_mm: median(&errs),
        p90_error_mm: percentile(&errs, 0.9),
        median_pbvs_from: (!pbvs.is_empty()).then(|| median(&pbvs)),
    }
}

/// Table III over the noise levels `noises` and `seeds` seeds.
pub fn table_iii(scn: &Scenario, base: &SimConfig, noises: &[f64], seeds: u64) -> Vec<TableRow> {
    table_iii_with_progress(scn, base, noises, seeds, &|| {})
}

/// [`table_iii`], calling `tick` after each simulated run: `noises.len()` ×
/// [`Controller::TABLE_III`]`.len()` × `seeds` times in all.
pub fn table_iii_with_progress(
    scn: &Scenario,
    base: &SimConfig,
    noises: &[f64],
    seeds: u64,
    tick: &dyn Fn(),
) -> Vec<TableRow> {
    let mut rows = Vec::new();
    for &noise in noises {
        for c in Controller::TABLE_III {
            rows.push(table_row_ticking(c, scn, base, noise, 0..seeds, tick));
        }
    }
    rows
}

/// Table III as Markdown.
pub fn format_table_iii(rows: &[TableRow]) -> String {
    let mut out = String::from(
        "| controller | noise (px) | converged | steps (median) | steps (max) | final error median (mm) | final error p90 (mm) | PBVS from step (median) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out += &format!(
            "| {} | {:.1} | {}/{} | {:.1} | {} | {:.2} | {:.2} | {} |\n",
            r.controller.label(),
            r.noise_px,
            r.converged,
            r.runs,
            r.median_steps,
            r.max_steps,
            r.median_error_mm,
            r.p90_error_mm,
            r.median_pbvs_from.map_or("-".to_string(), |s| format!("{s:.1}"))
        );
    }
    out
}

/// Settings of the depth experiment of section VI-A.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthExperiment {
    /// The rig.
    pub rig: StereoRig,
    /// The target (a fixed mark), rig frame, mm.
    pub target_rig_mm: Vector3<f64>,
    /// Lateral position of the moving mark, rig frame (X, Y), mm.
    pub mark_xy_mm: [f64; 2],
    /// Depths of the mark, mm (600 to 1800 every 100 in the paper).
    pub depths_mm: Vec<f64>,
    /// Frames averaged at each depth (the mark is held still while it is read).
    pub frames_per_position: usize,
    /// Pixel noise, px.
    pub noise_px: f64,
}

impl Default for DepthExperiment {
    fn default() -> Self {
        Self {
            rig: Scenario::paper().rig,
            target_rig_mm: Vector3::new(30.0, 20.0, 1900.0),
            mark_xy_mm: [0.0, 0.0],
            depths_mm: (6..=18).map(|k| k as f64 * 100.0).collect(),
            frames_per_position: 10,
            noise_px: 0.5,
        }
    }
}

/// The depth experiment's result at one depth of the mark.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthRow {
    /// True Zq, mm.
    pub zq_mm: f64,
    /// True dZ = Zp − Zq, mm.
    pub true_dz_mm: f64,
    /// RMS error of dZ from eq. (30) on that position alone, mm, over the seeds.
    pub rms_error_single_mm: f64,
    /// RMS error of dZ from the window estimator, mm.
    pub rms_error_window_mm: f64,
    /// Mean error of dZ from eq. (30) (bias), mm.
    pub mean_error_single_mm: f64,
    /// Eq. (37)'s figure for one pixel, mm: Zq Zp / (ku Xq) with Xq = D/2.
    pub eq37_mm_per_px: f64,
    /// One pixel of disparity: Zq² / (D'ku), mm.
    pub disparity_mm_per_px: f64,
}

/// Runs the depth experiment over `seeds` seeds: at each seed the mark visits every depth,
/// the rig is self-calibrated from all positions, and dZ is estimated at each.
pub fn depth_experiment(exp: &DepthExperiment, cfg: &CalibrationConfig, seeds: u64) -> Vec<DepthRow> {
    depth_experiment_with_progress(exp, cfg, seeds, &|| {})
}

/// [`depth_experiment`], calling `tick` after each seed (`seeds` times in all).
pub fn depth_experiment_with_progress(
    exp: &DepthExperiment,
    cfg: &CalibrationConfig,
    seeds: u64,
    tick: &dyn Fn(),
) -> Vec<DepthRow> {
    let n = exp.depths_mm.len();
    let mut err_single = vec![Vec::new(); n];
    let mut err_window = vec![Vec::new(); n];
    let id = Matrix3::identity();
    let prior = ParameterPrior::from_config(cfg, 640, 480);
    for seed in 0..seeds {
        // A seed's work ends at any of the `continue`s below: its tick comes first.
        tick();
        let mut rng = SimRng::stream(seed, 11);
        let Some(target_px) = exp.rig.project(&exp.target_rig_mm) else {
            continue;
        };
        let mut stations = Vec::with_capacity(n);
        for &z in &exp.depths_mm {
            let q = Vector3::new(exp.mark_xy_mm[0], exp.mark_xy_mm[1], z);
            let Some(q_px) = exp.rig.project(&q) else { continue };
            let mut noisy = || MarkerPixels {
                target: crate::model::StereoPixels::from_array(
                    target_px.as_array().map(|x| x + rng.gaussian(exp.noise_px)),
                ),
                end_effector: crate::model::StereoPixels::from_array(
                    q_px.as_array().map(|x| x + rng.gaussian(exp.noise_px)),
                ),
            };
            let mut st = Station::new(q, &id, &noisy());
            for _ in 1..exp.frames_per_position {
                st.add(&noisy());
            }
            stations.push(st);
        }
        let est = calibrate(&stations, cfg, prior.as_ref());
        let Some(p) = est.p else { continue };
        let cal = UsableCalibration {
            p,
            noise_px: est.pixel_noise_px,
            rel_sigma: est.rel_sigma_zp,
            covariance: None,
        };
        let data = WindowData::from_stations(&stations);
        for j in 0..data.len() {
            let true_dz = exp.target_rig_mm.z - exp.depths_mm[j];
            for (estimator, errs) in [
                (RelativePositionEstimator::SingleFrame, &mut err_single),
                (RelativePositionEstimator::Window, &mut err_window),
            ] {
                if let Some(r) = estimate_relative_position(&data, j, estimator, &cal) {
                    errs[j].push(r.r_pq_rig_mm.z - true_dz);
                }
            }
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let zp = exp.target_rig_mm.z;
    let d_ku = exp.rig.equivalent_baseline_mm() * exp.rig.left.ku;
    (0..n)
        .map(|j| {
            let zq = exp.depths_mm[j];
            DepthRow {
                zq_mm: zq,
                true_dz_mm: zp - zq,
                rms_error_single_mm: rms(&err_single[j]),
                rms_error_window_mm: rms(&err_window[j]),
                mean_error_single_mm: err_single[j].iter().sum::<f64>() / err_single[j].len().max(1) as f64,
                eq37_mm_per_px: zq * zp / (exp.rig.left.ku * exp.rig.baseline_mm / 2.0),
                disparity_mm_per_px: zq * zq / d_ku,
            }
        })
        .collect()
}

/// The depth experiment as Markdown.
pub fn format_depth_experiment(rows: &[DepthRow]) -> String {
    let mut out = String::from(
        "| Zq (mm) | true dZ (mm) | dZ RMS error, eq. (30) (mm) | dZ mean error, eq. (30) (mm) | dZ RMS error, window (mm) | eq. (37) per px (mm) | Zq²/(D'ku) per px (mm) |\n|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out += &format!(
            "| {:.0} | {:.0} | {:.2} | {:+.2} | {:.2} | {:.2} | {:.2} |\n",
            r.zq_mm,
            r.true_dz_mm,
            r.rms_error_single_mm,
            r.mean_error_single_mm,
            r.rms_error_window_mm,
            r.eq37_mm_per_px,
            r.disparity_mm_per_px
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq37_figure_matches_the_paper() {
        let rows = depth_experiment(
            &DepthExperiment {
                depths_mm: vec![600.0, 1000.0, 1300.0, 1800.0],
                ..Default::default()
            },
            &CalibrationConfig::default(),
            1,
        );
        let r = rows.iter().find(|r| r.zq_mm == 1300.0).unwrap();
        assert!((r.eq37_mm_per_px - 32.93).abs() < 0.01);
        assert!((r.disparity_mm_per_px - 11.27).abs() < 0.01);
    }

    /// The progress of `experiments` (its bar on stderr) counts every run, and the rows
    /// are those of the functions without progress. Before: no way to tell progress (80 s
    /// without a sign at --seeds 20).
    #[test]
    fn progress_ticks_once_per_run_and_leaves_the_rows_alone() {
        let ticks = std::cell::Cell::new(0usize);
        let tick = || ticks.set(ticks.get() + 1);
        let (scn, base, noises, seeds) = (Scenario::paper(), SimConfig::default(), [0.0, 1.0], 2);
        let rows = table_iii_with_progress(&scn, &base, &noises, seeds, &tick);
        assert_eq!(ticks.get(), noises.len() * Controller::TABLE_III.len() * seeds as usize);
        let plain = table_iii(&scn, &base, &noises, seeds);
        assert_eq!(format_table_iii(&rows), format_table_iii(&plain));
        ticks.set(0);
        let exp = DepthExperiment {
            depths_mm: vec![600.0, 1000.0, 1300.0, 1800.0],
            ..Default::default()
        };
        let cfg = CalibrationConfig::default();
        let rows = depth_experiment_with_progress(&exp, &cfg, 3, &tick);
        assert_eq!(ticks.get(), 3);
        assert_eq!(rows, depth_experiment(&exp, &cfg, 3));
    }
}

/// One row of the rendered-loop table: a scenario over several seeds.
#[derive(Debug, Clone)]
pub struct RenderedRow {
    /// Scenario name.
    pub scenario: String,
    /// Seeds run.
    pub runs: usize,
    /// Runs that declared arrival.
    pub converged: usize,
    /// Median steps.
    pub median_steps: f64,
    /// Median final true error, mm.
    pub median_error_mm: f64,
    /// Largest final true error, mm.
    pub max_error_mm: f64,
    /// Median step at which PBVS took over.
    pub median_pbvs_from: Option<f64>,
    /// Frames skipped over all runs.
    pub skipped: usize,
    /// Rendered pairs per second (render time only), median over runs.
    pub render_pairs_per_s: f64,
}

/// Runs the rendered closed loop on `scenarios` over `seeds` seeds with the mixed controller.
pub fn rendered_table(
    scenarios: &[&str],
    seeds: u64,
) -> Result<Vec<RenderedRow>, crate::sim::closed_loop::ClosedLoopError> {
    rendered_table_with_progress(scenarios, seeds, &|| {})
}

/// [`rendered_table`], calling `tick` after each run (`scenarios.len()` × `seeds` times
/// for known scenarios).
pub fn rendered_table_with_progress(
    scenarios: &[&str],
    seeds: u64,
    tick: &dyn Fn(),
) -> Result<Vec<RenderedRow>, crate::sim::closed_loop::ClosedLoopError> {
    use crate::sim::closed_loop::{RenderScenario, RenderedRunOptions, run_rendered};
    let mut rows = Vec::new();
    for &name in scenarios {
        let Some(scn) = RenderScenario::by_name(name) else {
            continue;
        };
        let mut runs = Vec::new();
        for seed in 0..seeds {
            let opts = RenderedRunOptions {
                seed,
                ..RenderedRunOptions::default()
            };
            runs.push(run_rendered(
                &scn,
                crate::config::AppConfig::default().stages(),
                ControllerKind::Mixed,
                &opts,
                Vec::new(),
            )?);
            tick();
        }
        let steps: Vec<f64> = runs.iter().map(|r| r.simulation.steps as f64).collect();
        let errs: Vec<f64> = runs.iter().map(|r| r.simulation.final_true_error_mm).collect();
        let pbvs: Vec<f64> = runs
            .iter()
            .filter_map(|r| r.simulation.pbvs_from_step.map(|s| s as f64))
            .collect();
        let fps: Vec<f64> = runs.iter().map(|r| r.render_pairs_per_s).collect();
        rows.push(RenderedRow {
            scenario: name.to_string(),
            runs: runs.len(),
            converged: runs.iter().filter(|r| r.simulation.converged).count(),
            median_steps: median(&steps),
            median_error_mm: median(&errs),
            max_error_mm: errs.iter().copied().fold(0.0, f64::max),
            median_pbvs_from: (!pbvs.is_empty()).then(|| median(&pbvs)),
            skipped: runs
                .iter()
                .map(|r| r.report.summary.frames_total - r.report.summary.frames_used)
                .sum(),
            render_pairs_per_s: median(&fps),
        });
    }
    Ok(rows)
}

/// The rendered-loop table as Markdown.
pub fn format_rendered_table(rows: &[RenderedRow]) -> String {
    let mut out = String::from(
        "| scenario | converged | steps (median) | final error median (mm) | final error max (mm) | PBVS from step (median) | frames skipped | rendered pairs/s |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out += &format!(
            "| {} | {}/{} | {:.1} | {:.2} | {:.2} | {} | {} | {:.0} |\n",
            r.scenario,
            r.converged,
            r.runs,
            r.median_steps,
            r.median_error_mm,
            r.max_error_mm,
            r.median_pbvs_from.map_or("-".to_string(), |s| format!("{s:.1}")),
            r.skipped,
            r.render_pairs_per_s
        );
    }
    out
}
