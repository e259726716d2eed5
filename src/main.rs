//! The `stereoservo` command line. All logic lives in the library.

#[cfg(feature = "live")]
mod live_args;
mod process_args;
mod study_args;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use stereoservo::batch::{
    BatchOptions, BatchReport, Manifest, OutcomeKind, RecordingOutcome, Shard, Thresholds, run_batch,
};
use stereoservo::config::AppConfig;
use stereoservo::control::Controller;
use stereoservo::logging::{McapLogOptions, McapLogSink, RrdOptions, recording_name_of};
use stereoservo::pipeline::{FrameSink, ProcessError, process_recording, vision_for_recording};
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario, RenderedRunOptions, run_rendered};
use stereoservo::sim::point::{Scenario, SimConfig, simulate};
use stereoservo::vision::VisionConfig;

const PROCESS_EXAMPLE: &str = "Example:\n  stereoservo process fixtures/paper --summary out/summary.json\n  stereoservo process run.mcap --config cfg.toml --realtime\n  stereoservo process fixtures/ros2-bag --rig-from-robot 0,-1,0,0,0,-1,1,0,0";

#[derive(Parser)]
#[command(
    name = "stereoservo",
    version,
    about = "Online self-calibration of a stereo rig and mixed IBVS/PBVS control of a robot's approach (Shen et al., IEEE TIM 2010)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Process a recorded approach run (a recording folder, an .mcap file or a rosbag2 folder).
    #[command(after_help = PROCESS_EXAMPLE)]
    Process(process_args::ProcessArgs),
    /// Run one closed-loop approach in simulation.
    #[command(
        after_help = "Examples:\n  stereoservo simulate --controller mixed --noise-px 1.0 --seed 7\n  stereoservo simulate --render --scenario distortion --record out/run"
    )]
    Simulate {
        /// Which controller: mixed, ibvs, ibvs-literal, pbvs-true.
        #[arg(long, value_parser = parse_controller, default_value = "mixed")]
        controller: Controller,
        /// Pixel noise of the point simulator, px.
        #[arg(long, default_value_t = 0.0)]
        noise_px: f64,
        /// Actuation noise per axis per step, mm.
        #[arg(long, default_value_t = 0.0)]
        actuation_noise_mm: f64,
        /// Seed of the noise (and of the renderer).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The longest run, in commands.
        #[arg(long, default_value_t = 60)]
        max_steps: usize,
        /// Render every frame and run it through the real vision pipeline.
        #[arg(long)]
        render: bool,
        /// Rendered scenario: paper, second-rig, distortion, cluttered-jpeg, photo (photo-astronaut, photo-chelsea, photo-rocket), bumped-rig, rough-hand-eye, rough-hand-eye-10, rough-hand-eye-x, unknown-hand-eye, pal, same-hue-room, same-hue-jpeg, same-hue-workspace; filmed in motion: transit, transit-lag1, transit-lag2, transit-interlaced, transit-blur, pal-transit, pal-transit-lag2, pal-transit-progressive; the rig moved: bumped-rig-100, bumped-rig-turned, bumped-rig-still, bumped-mid-approach, bumped-early.
        #[arg(long, default_value = "paper", requires = "render")]
        scenario: String,
        /// Record the rendered run as a recording (folder, or .mcap file).
        #[arg(long, requires = "render")]
        record: Option<PathBuf>,
        /// Write the summary JSON here.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Configuration file.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Save every intermediate of the rendered run as a Rerun recording (.rrd) here.
        #[arg(long, requires = "render")]
        rrd: Option<PathBuf>,
        /// Save every intermediate of the rendered run as ROS 2 messages in an MCAP file here.
        #[arg(long, requires = "render")]
        mcap: Option<PathBuf>,
    },
    /// Reproduce the paper's experiments (Table III, section VI-A) in simulation.
    Experiments(study_args::ExperimentsArgs),
    /// Score a summary against a synthetic recording's truth.json.
    #[command(after_help = study_args::EVALUATE_EXAMPLES)]
    Evaluate(study_args::EvaluateArgs),
    /// Convert a recording between the folder and the MCAP form.
    #[command(
        after_help = "Examples:\n  stereoservo convert fixtures/paper out/paper.mcap\n  stereoservo convert out/paper.mcap out/paper-again"
    )]
    Convert {
        /// Input recording (folder or .mcap).
        input: PathBuf,
        /// Output (an .mcap path makes the MCAP form, anything else a folder).
        output: PathBuf,
    },
    /// Process many recordings listed in a manifest, or one shard of them.
    #[command(after_help = BATCH_HELP)]
    Batch {
        /// The manifest: CSV with the header name,recording,config, or JSON lines.
        manifest: PathBuf,
        /// Results go here: OUT/<name>/summary.json, result.json, or error.txt.
        #[arg(long)]
        out: PathBuf,
        /// Take shard I of N (entries with index = I mod N); else from the environment.
        #[arg(long)]
        shard: Option<String>,
        /// The number of shards, with JOB_COMPLETION_INDEX (else STEREOSERVO_SHARD_COUNT).
        #[arg(long)]
        shard_count: Option<usize>,
        /// Recordings in parallel (default: the available cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Redo recordings that have a summary already.
        #[arg(long)]
        force: bool,
        /// Configuration of the entries whose config column is empty.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Decode and segmentation threads of each recording's pipeline (default 1: the
        /// parallelism is across recordings; 0 keeps each configuration's [pipeline]).
        #[arg(long, default_value_t = 1)]
        workers_per_recording: usize,
    },
    /// The live pipeline over Zenoh: frames and the robot's pose in, commands out (docs/live.md).
    #[cfg(feature = "live")]
    #[command(
        after_help = "Exit: 0 arrived, 3 ended otherwise (lost source, --max-seconds, a signal), 2 bad arguments.\nExample:\n  stereoservo run --zenoh-listen tcp/127.0.0.1:7447 --rig-from-robot 0,-1,0,0,0,-1,1,0,0 --summary out/live.json"
    )]
    Run(Box<live_args::RunArgs>),
    /// The rendered simulator as a robot and a stereo rig on Zenoh (the other side of `run`).
    #[cfg(feature = "live")]
    #[command(
        after_help = "Example:\n  stereoservo plant --zenoh-connect tcp/127.0.0.1:7447 --scenario paper --report out/plant.json"
    )]
    Plant(Box<live_args::PlantArgs>),
    /// One table over a batch's results; with --baseline, the regressions (exit 1).
    #[command(after_help = REPORT_HELP)]
    Report {
        /// The batch's output directory.
        dir: PathBuf,
        /// Compare with this earlier output directory.
        #[arg(long)]
        baseline: Option<PathBuf>,
        /// Also write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Also write the Markdown report here.
        #[arg(long)]
        markdown: Option<PathBuf>,
    },
}

const BATCH_HELP: &str = "Shard: --shard I/N; else JOB_COMPLETION_INDEX with --shard-count N or STEREOSERVO_SHARD_COUNT \
(Kubernetes Indexed Job); else SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN of SLURM_ARRAY_TASK_COUNT (Slurm array); \
else the whole manifest.\nExit: 0 all done, 1 some failed (see OUT/<name>/error.txt), 2 bad manifest or arguments.\n\
Example:\n  stereoservo batch sets/regression.csv --out results/v2 --jobs 2";

const REPORT_HELP: &str = "Exit: 0, or 1 when some recording regressed against --baseline, 2 on unreadable results.\n\
Example:\n  stereoservo report results/v2 --baseline results/v1 --markdown report.md";

fn parse_controller(name: &str) -> Result<Controller, String> {
    Controller::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = Controller::TABLE_III.iter().map(|c| c.name()).collect();
        format!("unknown controller {name:?}: one of {}", names.join(", "))
    })
}

/// A failure with its exit code: 2 for bad arguments or unreadable input, 1 otherwise.
struct Failure {
    code: u8,
    error: anyhow::Error,
}

fn usage(error: anyhow::Error) -> Failure {
    Failure { code: 2, error }
}

fn internal(error: anyhow::Error) -> Failure {
    Failure { code: 1, error }
}

fn load_config(path: Option<&Path>) -> Result<AppConfig, Failure> {
    match path {
        Some(p) => AppConfig::read(p).map_err(|e| usage(e.into())),
        None => Ok(AppConfig::default()),
    }
}

/// A progress bar on stderr (a spinner without a total), only when stderr is a terminal.
fn progress_handle(total: Option<usize>) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    Some(match total {
        Some(n) => indicatif::ProgressBar::new(n as u64),
        None => indicatif::ProgressBar::new_spinner(),
    })
}

fn progress_bar(total: Option<usize>) -> Option<Box<dyn Fn(u64) + Send + Sync>> {
    let bar = progress_handle(total)?;
    Some(Box::new(move |done| bar.set_position(done)))
}

fn write_summary(summary: &stereoservo::summary::Summary, path: Option<&Path>) -> Result<(), Failure> {
    if let Some(p) = path {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))
                .map_err(internal)?;
        }
        summary.write(p).map_err(|e| internal(e.into()))?;
        eprintln!("summary written to {}", p.display());
    }
    Ok(())
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Process(args) => process(args),
        Command::Simulate {
            controller,
            noise_px,
            actuation_noise_mm,
            seed,
            max_steps,
            render,
            scenario,
            record,
            summary,
            config,
            rrd,
            mcap,
        } => {
            if !(noise_px >= 0.0 && noise_px.is_finite()) {
                return Err(usage(anyhow::anyhow!(
                    "--noise-px must be a finite number >= 0, got {noise_px}"
                )));
            }
            let run = SimRun {
                controller,
                noise_px,
                actuation_noise_mm,
                seed,
                max_steps,
                config: load_config(config.as_deref())?,
            };
            if render {
                simulate_rendered(
                    run,
                    &scenario,
                    record.as_deref(),
                    summary.as_deref(),
                    Logs { rrd, mcap },
                )
            } else {
                simulate_points(run, summary.as_deref())
            }
        }
        Command::Experiments(args) => study_args::experiments(&args),
        Command::Evaluate(args) => study_args::evaluate(&args),
        Command::Convert { input, output } => convert(&input, &output),
        Command::Batch {
            manifest,
            out,
            shard,
            shard_count,
            jobs,
            force,
            config,
            workers_per_recording,
        } => {
            let shard = Shard::resolve(shard.as_deref(), shard_count, |k| std::env::var(k).ok())
                .map_err(|e| usage(e.into()))?;
            let pipeline = (workers_per_recording > 0).then(|| stereoservo::PipelineSettings {
                decode_workers: workers_per_recording,
                segment_workers: workers_per_recording,
                ..Default::default()
            });
            let opts = BatchOptions {
                out,
                shard,
                jobs: jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
                force,
                config: load_config(config.as_deref())?,
                pipeline,
                on_done: None,
            };
            batch(&manifest, opts)
        }
        Command::Report {
            dir,
            baseline,
            json,
            markdown,
        } => report(&dir, baseline.as_deref(), json.as_deref(), markdown.as_deref()),
        #[cfg(feature = "live")]
        Command::Run(args) => live_args::run(*args),
        #[cfg(feature = "live")]
        Command::Plant(args) => live_args::plant(*args),
    }
}

/// The log files asked for.
struct Logs {
    rrd: Option<PathBuf>,
    mcap: Option<PathBuf>,
}

fn process(args: process_args::ProcessArgs) -> Result<(), Failure> {
    let config = load_config(args.config.as_deref())?;
    let (recording, summary, realtime) = (args.recording.as_path(), args.summary.as_deref(), args.realtime);
    let logs = Logs {
        rrd: args.rrd.clone(),
        mcap: args.mcap.clone(),
    };
    // The command line over the [recording] table, field by field.
    let bag = config.recording.overridden_by(&args.bag.options());
    bag.validate().map_err(|e| usage(anyhow::anyhow!(e)))?;
    let mut stages = config.stages();
    stages.recording = bag.clone();
    let exit_code = |e: ProcessError| match e {
        ProcessError::Recording(_) | ProcessError::Markers { .. } => usage(e.into()),
        ProcessError::Pipeline(e) => internal(e.into()),
    };
    // Opened here only for what the log writers need (the target's truth, the marker
    // classes of the recording's colours), and only when a log is asked for; an
    // unreadable recording is reported by the run below.
    let wants_log = logs.rrd.is_some() || logs.mcap.is_some();
    let opened = wants_log
        .then(|| stereoservo::recording::open_recording_with(recording, &bag).ok())
        .flatten();
    let target_truth = opened
        .as_ref()
        .and_then(|r| stereoservo::recording::RecordingSource::truth(r).map(|t| t.target_rig_mm));
    let vision = match &opened {
        Some(r) => vision_for_recording(&config.vision, r).map_err(exit_code)?,
        None => config.vision.clone(),
    };
    let rrd = RrdOptions::for_recording(recording, config.control.nominal);
    let meta = opened.as_ref().map(stereoservo::recording::RecordingSource::meta);
    let sinks = log_sinks(&logs, &vision, McapLogOptions::for_recording(meta, target_truth), rrd)?;
    let report = process_recording(recording, stages, realtime, sinks, progress_bar(None)).map_err(exit_code)?;
    let s = &report.summary;
    for n in &report.notes {
        eprintln!("note: {n}");
    }
    if let Some(t) = &report.truncated {
        eprintln!("warning: recording truncated: {t}");
    }
    println!("{}", report.stage_table());
    if realtime {
        println!("real time: {} frames missed their deadline", report.missed_deadlines);
    }
    println!(
        "frames: {} total, {} used, {} skipped",
        s.frames_total,
        s.frames_used,
        s.frames_total - s.frames_used
    );
    match (&s.calibration.p, s.calibration.at_frame) {
        (Some(p), Some(at)) => println!(
            "calibration: valid at frame {at}: p = [{:.2}, {:.2}, {:.2}, {:.2}, {:.2}, {:.3}, {:.1}] (Zp = {:.1} mm)",
            p[0],
            p[1],
            p[2],
            p[3],
            p[4],
            p[5],
            p[6],
            p[6] / p[5]
        ),
        _ => println!("calibration: not valid (the motion so far could not calibrate the rig)"),
    }
    if let Some(last) = s.frames.iter().rev().find_map(|f| f.r_pq_rig_mm) {
        println!("last r_pq (rig, mm): [{:.1}, {:.1}, {:.1}]", last[0], last[1], last[2]);
    }
    write_summary(s, summary)
}

/// The settings of a simulated run common to both simulators.
struct SimRun {
    controller: Controller,
    noise_px: f64,
    actuation_noise_mm: f64,
    seed: u64,
    max_steps: usize,
    config: AppConfig,
}

fn simulate_rendered(
    run: SimRun,
    scenario: &str,
    record: Option<&Path>,
    summary: Option<&Path>,
    logs: Logs,
) -> Result<(), Failure> {
    let Some(scn) = RenderScenario::by_name(scenario) else {
        return Err(usage(anyhow::anyhow!(
            "--scenario {scenario:?}: unknown scenario; one of {}",
            stereoservo::sim::accepted_scenario_names().join(", ")
        )));
    };
    let scn = scn.with_render(run.config.render.clone());
    let mut stages = run.config.stages();
    let kind = run
        .controller
        .configure(scn.scene.rig.p_vector(scn.scene.target_rig_mm().z), &mut stages.control);
    let opts = RenderedRunOptions {
        seed: run.seed,
        max_steps: run.max_steps,
        actuation_noise_mm: run.actuation_noise_mm,
        record: record.map(RecordTo::from_path),
    };
    let t = scn.scene.target_rig_mm();
    // Named as the recording it writes, so that its log groups with those of `process`.
    let name = record.map_or_else(|| format!("simulate {scenario} seed {}", run.seed), recording_name_of);
    let rrd = RrdOptions::named(name, stages.control.nominal);
    let mcap = McapLogOptions {
        rig_from_robot: scn.scene.stated_rig_from_robot,
        ..McapLogOptions::for_recording(None, Some([t.x, t.y, t.z]))
    };
    let sinks = log_sinks(&logs, &run.config.vision, mcap, rrd)?;
    let result = run_rendered(&scn, stages, kind, &opts, sinks).map_err(|e| match e {
        // A recording that cannot be created (exists already, no permission) is the user's to fix.
        stereoservo::sim::closed_loop::ClosedLoopError::Record(e) => usage(e.into()),
        // So is a render configuration that cannot be used (a photograph that does not decode).
        e @ stereoservo::sim::closed_loop::ClosedLoopError::Render(_) => usage(e.into()),
        other => internal(other.into()),
    })?;
    println!("{}", result.report.stage_table());
    println!("rendering: {:.1} pairs/s", result.render_pairs_per_s);
    print_sim(&result.simulation);
    if let Some(p) = &result.recorded {
        eprintln!("recording written to {}", p.display());
    }
    write_summary(&result.report.summary, summary)
}

fn simulate_points(run: SimRun, summary: Option<&Path>) -> Result<(), Failure> {
    let scn = Scenario::paper();
    let mut control = run.config.control;
    let kind = run
        .controller
        .configure(scn.rig.p_vector(scn.target_rig_mm().z), &mut control);
    let cfg = SimConfig {
        noise_px: run.noise_px,
        actuation_noise_mm: run.actuation_noise_mm,
        max_steps: run.max_steps,
        seed: run.seed,
        control,
        calibration: run.config.calibration,
        biased_station: None,
    };
    let r = simulate(&scn, kind, &cfg);
    let s = r.summary();
    if let Some(sim) = &s.simulation {
        print_sim(sim);
    }
    write_summary(&s, summary)
}

fn batch(manifest: &Path, mut opts: BatchOptions) -> Result<(), Failure> {
    if opts.jobs == 0 {
        return Err(usage(anyhow::anyhow!("--jobs must be at least 1")));
    }
    let manifest = Manifest::read(manifest).map_err(|e| usage(e.into()))?;
    let total = manifest.entries.iter().filter(|e| opts.shard.takes(e.index)).count();
    let ended = std::sync::atomic::AtomicUsize::new(0);
    opts.on_done = Some(Box::new(move |o: &RecordingOutcome| {
        let k = ended.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        match &o.kind {
            OutcomeKind::Done => eprintln!("[{k}/{total}] {}: done in {:.2} s", o.name, o.wall_s),
            OutcomeKind::Skipped => eprintln!("[{k}/{total}] {}: skipped (has a summary)", o.name),
            OutcomeKind::Failed(e) => eprintln!("[{k}/{total}] {}: failed: {e}", o.name),
        }
    }));
    let outcome = run_batch(&manifest, &opts).map_err(|e| usage(e.into()))?;
    println!(
        "shard {}: {} recordings, {} done, {} skipped, {} failed in {:.2} s (jobs {})",
        outcome.shard,
        outcome.outcomes.len(),
        outcome.done(),
        outcome.skipped(),
        outcome.failed(),
        outcome.wall_s,
        opts.jobs
    );
    match outcome.exit_code() {
        0 => Ok(()),
        code => Err(Failure {
            code,
            error: anyhow::anyhow!(
                "{} of {} recordings failed (their error.txt under {})",
                outcome.failed(),
                outcome.outcomes.len(),
                opts.out.display()
            ),
        }),
    }
}

fn report(dir: &Path, baseline: Option<&Path>, json: Option<&Path>, markdown: Option<&Path>) -> Result<(), Failure> {
    let mut report = BatchReport::read(dir).map_err(|e| usage(e.into()))?;
    if let Some(b) = baseline {
        let base = BatchReport::read(b).map_err(|e| usage(e.into()))?;
        report = report.with_baseline(&base, Thresholds::default());
    }
    let text = report.to_markdown();
    println!("{text}");
    let write = |path: &Path, text: &str| {
        std::fs::write(path, text)
            .with_context(|| format!("cannot write {}", path.display()))
            .map_err(internal)
    };
    if let Some(path) = json {
        write(path, &report.to_json())?;
    }
    if let Some(path) = markdown {
        write(path, &text)?;
    }
    match report.regressions {
        0 => Ok(()),
        n => Err(internal(anyhow::anyhow!(
            "{n} of {} recordings regressed against {}",
            report.verdicts.as_ref().map_or(0, Vec::len),
            baseline.map_or_else(String::new, |b| b.display().to_string())
        ))),
    }
}

fn convert(input: &Path, output: &Path) -> Result<(), Failure> {
    if input == output {
        return Err(usage(anyhow::anyhow!(
            "input and output are the same path: {}",
            input.display()
        )));
    }
    let report = stereoservo::recording::convert(input, output).map_err(|e| usage(e.into()))?;
    println!(
        "{} frames written to {} ({} robot readings)",
        report.frames_written,
        output.display(),
        report.robot_readings
    );
    for s in &report.skipped {
        eprintln!("skipped: {s}");
    }
    if let Some(t) = &report.truncated {
        eprintln!("warning: input truncated: {t}");
    }
    Ok(())
}

/// The log writers asked for on the command line.
fn log_sinks(
    logs: &Logs,
    vision: &VisionConfig,
    mcap_log: McapLogOptions,
    rrd_options: RrdOptions,
) -> Result<Vec<Box<dyn FrameSink>>, Failure> {
    let (rrd, mcap, target_truth) = (logs.rrd.as_deref(), logs.mcap.as_deref(), mcap_log.target_truth);
    let mut sinks: Vec<Box<dyn FrameSink>> = Vec::new();
    let dirs = [rrd, mcap].into_iter().flatten().filter_map(Path::parent);
    for dir in dirs.filter(|d| !d.as_os_str().is_empty()) {
        let made = std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()));
        made.map_err(usage)?;
    }
    if let Some(path) = rrd {
        let sink = stereoservo::logging::RrdSink::create_with_options(path, vision, target_truth, rrd_options)
            .map_err(|e| usage(e.into()))?;
        sinks.push(Box::new(sink));
    }
    if let Some(path) = mcap {
        let sink = McapLogSink::create_with_options(path, mcap_log).map_err(|e| usage(e.into()))?;
        sinks.push(Box::new(sink));
    }
    Ok(sinks)
}

fn parse_vec3(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y, z] = parts.as_slice() else {
        return Err(format!(
            "expected X,Y,Z (three numbers separated by commas), got {text:?}"
        ));
    };
    let num = |s: &str| {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{s:?} is not a finite number"))
    };
    Ok([num(x)?, num(y)?, num(z)?])
}

fn print_sim(sim: &stereoservo::summary::SimulationSummary) {
    println!("steps: {}", sim.steps);
    println!("converged: {}", sim.converged);
    println!("final true error: {:.2} mm", sim.final_true_error_mm);
    match sim.pbvs_from_step {
        Some(s) => println!("PBVS took over at step {s}"),
        None => println!("PBVS never took over"),
    }
}

fn main() -> ExitCode {
    restore_sigpipe();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure { code, error }) => {
            eprintln!("error: {}", format!("{error:#}").replace('\n', " "));
            ExitCode::from(code)
        }
    }
}

/// Gives SIGPIPE its default action back (Rust ignores it, so a write to a closed pipe is
/// an error that `println!` turns into a panic): `stereoservo … | head` then ends quietly
/// when `head` has read enough, as other Unix tools do.
#[cfg(unix)]
fn restore_sigpipe() {
    // SAFETY: signal(2) with SIG_DFL installs no handler; it runs before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(not(unix))]
fn restore_sigpipe() {}
