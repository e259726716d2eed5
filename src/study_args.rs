//! The arguments and handlers of `stereoservo experiments` and `stereoservo evaluate`, the
//! paper's section VI (part of the binary, `src/main.rs`, not of the library).

use std::path::{Path, PathBuf};

use anyhow::Context;
use stereoservo::config::AppConfig;
use stereoservo::control::Controller;
use stereoservo::experiments::{DepthExperiment, format_depth_experiment, format_table_iii};
use stereoservo::sim::closed_loop::SCENARIO_NAMES;
use stereoservo::sim::point::{Scenario, SimConfig};

use crate::{Failure, internal, load_config, parse_vec3, progress_handle, usage};

/// `evaluate`'s examples.
pub(crate) const EVALUATE_EXAMPLES: &str = "Examples:\n  stereoservo evaluate out/summary.json fixtures/paper --plots out/plots\n  stereoservo evaluate s.json fixtures/distortion --config fixtures/pre-grasp.toml";

/// `experiments`'s arguments.
#[derive(clap::Args)]
pub(crate) struct ExperimentsArgs {
    /// Seeds per configuration.
    #[arg(long, default_value_t = 20)]
    seeds: u64,
    /// Also run the rendered closed loop on every scenario, with this many seeds each.
    #[arg(long)]
    rendered_seeds: Option<u64>,
}

/// `evaluate`'s arguments.
#[derive(clap::Args)]
pub(crate) struct EvaluateArgs {
    /// The summary JSON written by `process --summary` or `simulate --summary`.
    summary: PathBuf,
    /// The recording it was made from (must hold truth.json).
    recording: PathBuf,
    /// The desired relative position r*, rig frame, mm, as X,Y,Z (the rendered
    /// scenarios use 0,110,0) [default: --config's, else 0,0,0].
    #[arg(long, value_parser = parse_vec3)]
    r_star: Option<[f64; 3]>,
    /// The configuration the run used: r* is its [control] r_star_rig_mm
    /// (fixtures/pre-grasp.toml for the rendered scenarios and their recordings).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write figures in the manner of the paper (Fig. 6, Fig. 8) as PNGs here.
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Also write the evaluation as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// `stereoservo experiments`.
pub(crate) fn experiments(args: &ExperimentsArgs) -> Result<(), Failure> {
    let (seeds, rendered_seeds) = (args.seeds, args.rendered_seeds);
    if seeds == 0 {
        return Err(usage(anyhow::anyhow!("--seeds must be at least 1")));
    }
    let scn = Scenario::paper();
    let noises = [0.0, 0.5, 1.0];
    let rendered = rendered_seeds.filter(|&n| n > 0);
    // One step per simulated run (Table III's, the depth experiment's seeds, the rendered
    // runs'); stdout is printed as before, the bar hidden while it is.
    let runs = (noises.len() * Controller::TABLE_III.len()) as u64 * seeds
        + seeds
        + rendered.unwrap_or(0) * SCENARIO_NAMES.len() as u64;
    let bar = progress_handle(Some(usize::try_from(runs).unwrap_or(usize::MAX)));
    let tick = || {
        if let Some(b) = &bar {
            b.inc(1);
        }
    };
    let say = |text: String| match &bar {
        Some(b) => b.suspend(|| println!("{text}")),
        None => println!("{text}"),
    };
    say(format!(
        "## Table III (simulated, paper setup, {seeds} seeds per row)\n"
    ));
    let table = stereoservo::experiments::table_iii_with_progress(&scn, &SimConfig::default(), &noises, seeds, &tick);
    say(format_table_iii(&table));
    say(format!(
        "## Depth experiment of section VI-A (sigma = 0.5 px, 10 frames per position, {seeds} seeds)\n"
    ));
    let calibration = AppConfig::default().calibration;
    let rows = stereoservo::experiments::depth_experiment_with_progress(
        &DepthExperiment::default(),
        &calibration,
        seeds,
        &tick,
    );
    say(format_depth_experiment(&rows));
    if let Some(n) = rendered {
        say(format!(
            "## Rendered closed loop (mixed controller, pre-grasp goal r* = (0, 110, 0) mm, {n} seeds)\n"
        ));
        let rows = stereoservo::experiments::rendered_table_with_progress(&SCENARIO_NAMES, n, &tick)
            .map_err(|e| internal(e.into()))?;
        say(stereoservo::experiments::format_rendered_table(&rows));
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(())
}

/// The goal r* of `evaluate`: `--r-star`, else the `--config`'s, else (`None`) 0, the
/// default configuration's.
fn goal_of(r_star: Option<[f64; 3]>, config: Option<&Path>) -> Result<Option<[f64; 3]>, Failure> {
    let config = config.map(|c| load_config(Some(c))).transpose()?;
    Ok(r_star.or(config.map(|c| c.control.r_star_rig_mm)))
}

/// `stereoservo evaluate`.
pub(crate) fn evaluate(args: &EvaluateArgs) -> Result<(), Failure> {
    let goal = goal_of(args.r_star, args.config.as_deref())?;
    let r_star = goal.unwrap_or([0.0; 3]);
    let (summary, recording) = (args.summary.as_path(), args.recording.as_path());
    let (plots, json) = (args.plots.as_deref(), args.json.as_deref());
    let (ev, summary, truth) =
        stereoservo::evaluate::evaluate_files(summary, recording, r_star).map_err(|e| usage(e.into()))?;
    if goal.is_none() {
        // Said since a run with another goal would be scored against the wrong one (after
        // the checks, so that a refusal stays one line).
        eprintln!(
            "note: r* = 0,0,0 mm (the default configuration's goal): for a run with another goal give its --config or --r-star"
        );
    }
    println!("{}", ev.to_markdown());
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&ev).map_err(|e| internal(e.into()))?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))
            .map_err(internal)?;
    }
    if let Some(dir) = plots {
        let files = stereoservo::evaluate::write_plots_with_goal(&summary, &truth, dir, Some(r_star))
            .map_err(|e| internal(e.into()))?;
        for f in files {
            eprintln!("figure written to {}", f.display());
        }
    }
    Ok(())
}
