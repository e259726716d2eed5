//! The arguments and handlers of `stereoservo run` and `stereoservo plant` (feature
//! `live`; part of the binary, not of the library). docs/live.md describes both.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use stereoservo::live::messages::{self, RobotMsgType};
use stereoservo::live::source::EndReason;
use stereoservo::live::{LiveError, LiveKeys, LiveRunOptions, PlantOptions, ZenohOptions, run_live, run_plant};
use stereoservo::logging::{McapLogOptions, RrdOptions};
use stereoservo::recording::{RecordingOptions, StatedRigFromRobot};
use stereoservo::sim::accepted_scenario_names;
use stereoservo::sim::closed_loop::RenderScenario;

use crate::{Failure, Logs, internal, load_config, log_sinks, usage, write_summary};

/// The Zenoh session's flags.
#[derive(clap::Args)]
#[command(next_help_heading = "Zenoh session (peer mode, multicast scouting off)")]
pub(crate) struct ZenohArgs {
    /// Listen on this endpoint, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    zenoh_listen: Vec<String>,
    /// Connect to this endpoint, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    zenoh_connect: Vec<String>,
    /// A Zenoh JSON5 configuration file, read first (the flags override it).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    fn options(&self) -> ZenohOptions {
        ZenohOptions {
            listen: self.zenoh_listen.clone(),
            connect: self.zenoh_connect.clone(),
            config_file: self.zenoh_config.clone(),
        }
    }
}

/// The key expressions of the frames and the pose.
#[derive(clap::Args)]
#[command(next_help_heading = "Key expressions (ROS 2 topics without the leading slash)")]
pub(crate) struct TopicArgs {
    /// Left images; a key ending in /compressed is sensor_msgs/msg/CompressedImage,
    /// otherwise sensor_msgs/msg/Image [default: stereo/left/image_raw/compressed].
    #[arg(long)]
    left_topic: Option<String>,
    /// Right images [default: stereo/right/image_raw/compressed].
    #[arg(long)]
    right_topic: Option<String>,
    /// The end-effector's pose, metres, robot base frame [default: arm/tool_pose].
    #[arg(long)]
    robot_topic: Option<String>,
    /// The pose's type: pose (geometry_msgs/msg/PoseStamped) or point (PointStamped).
    #[arg(long, default_value = "pose", value_parser = parse_robot_type)]
    robot_type: RobotMsgType,
}

fn parse_robot_type(s: &str) -> Result<RobotMsgType, String> {
    match s {
        "pose" => Ok(RobotMsgType::Pose),
        "point" => Ok(RobotMsgType::Point),
        _ => Err(format!("{s:?}: pose or point")),
    }
}

impl TopicArgs {
    /// The keys: the flags, then `[recording]`, then the defaults.
    fn keys(&self, recording: &RecordingOptions) -> LiveKeys {
        let key = |flag: &Option<String>, table: &Option<String>, default: &str| {
            flag.as_ref()
                .or(table.as_ref())
                .map_or_else(|| default.to_string(), |t| messages::key_of_topic(t))
        };
        LiveKeys {
            left: key(&self.left_topic, &recording.left_topic, messages::LEFT_KEY),
            right: key(&self.right_topic, &recording.right_topic, messages::RIGHT_KEY),
            robot: key(&self.robot_topic, &recording.robot_topic, messages::ROBOT_KEY),
            robot_type: self.robot_type,
        }
    }
}

/// `run`'s arguments.
#[derive(clap::Args)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    topics: TopicArgs,
    /// Hand-eye rotation v_rig = R · v_robot, nine numbers row-major, or "unknown" (found
    /// from the robot's motion) [default: `[recording] rig_from_robot`, else unknown].
    #[arg(long, value_parser = crate::process_args::parse_rotation, allow_hyphen_values = true)]
    rig_from_robot: Option<StatedRigFromRobot>,
    /// Colour of the target P [default: yellow].
    #[arg(long)]
    target_colour: Option<String>,
    /// Colour of the end-effector mark Q [default: red].
    #[arg(long)]
    end_effector_colour: Option<String>,
    /// Frame rate, Hz: left and right pair, and a robot reading is fresh, within half a frame.
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    /// Configuration file (TOML: the stages, [recording], [live]).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the summary JSON here (with its `live` object), however the run ends.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Save every intermediate as a Rerun recording (.rrd) here.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Save every intermediate as ROS 2 messages in an MCAP file here.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// End at the N-th arrival: after each but the last the run goes on, and an arrival
    /// counts again once a move has been commanded since (the robot taken away and
    /// servoed back; 2 for `plant`'s bumped scenarios).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1000))]
    approaches: u64,
    /// End after this many seconds (also while waiting for the first frame) [default: no limit].
    #[arg(long)]
    max_seconds: Option<f64>,
    /// Once frames have come, end when none has come for this long, s [default: [live] lost_after_s, 2].
    #[arg(long)]
    lost_after: Option<f64>,
    /// Publish a hold when no frame has come for this long, ms [default: [live] watchdog_ms, 200].
    #[arg(long)]
    watchdog_ms: Option<f64>,
}

/// `plant`'s arguments.
#[derive(clap::Args)]
pub(crate) struct PlantArgs {
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    topics: TopicArgs,
    /// Rendered scenario: any of `simulate --render`'s (a bumped one plays its retreat and
    /// the rig's move after the first arrival: `run --approaches 2`).
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Seed of the renderer and the actuation noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frames per second, real time.
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    /// Gaussian actuation noise per axis per step, mm.
    #[arg(long, default_value_t = 0.0)]
    actuation_noise_mm: f64,
    /// The longest move one target may cause, mm.
    #[arg(long, default_value_t = 100.0)]
    max_step_mm: f64,
    /// End after this many seconds [default: no limit].
    #[arg(long)]
    max_seconds: Option<f64>,
    /// Render frames FROM..FROM+COUNT without the end-effector's mark, as FROM:COUNT.
    #[arg(long, value_parser = parse_range)]
    hide_mark: Option<(u64, u64)>,
    /// Film each move on its way: N frames between two stations [default: the scenario's].
    #[arg(long)]
    transit_frames: Option<usize>,
    /// Publish with each frame the pose of the frame N before [default: the scenario's].
    #[arg(long)]
    reading_lag_frames: Option<usize>,
    /// Interlaced frames: a move in transit filmed on two fields 20 ms apart [default:
    /// the scenario's].
    #[arg(long)]
    interlaced: bool,
    /// The shutter's time per frame (per field when interlaced), ms: a move in transit is
    /// smeared over it (motion blur) [default: the scenario's].
    #[arg(long)]
    shutter_ms: Option<f64>,
    /// Configuration file ([render] replaces the scenario's look).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the truth report (JSON) here, however the plant ends.
    #[arg(long)]
    report: Option<PathBuf>,
}

fn parse_range(s: &str) -> Result<(u64, u64), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("{s:?}: expected FROM:COUNT, e.g. 60:10"))?;
    let num = |t: &str| {
        t.trim()
            .parse::<u64>()
            .map_err(|_| format!("{t:?} in {s:?} is not a whole number"))
    };
    Ok((num(a)?, num(b)?))
}

fn positive(name: &str, v: Option<f64>) -> Result<(), Failure> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0) => {
            Err(usage(anyhow::anyhow!("{name} must be a finite number > 0, got {x}")))
        }
        _ => Ok(()),
    }
}

/// SIGINT and SIGTERM set the returned flag (the run then ends cleanly).
fn stop_flag() -> Result<Arc<AtomicBool>, Failure> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())
            .context("cannot install the signal handler")
            .map_err(internal)?;
    }
    Ok(stop)
}

fn live_failure(e: LiveError) -> Failure {
    match e {
        LiveError::Transport(stereoservo::live::transport::TransportError::Config(_)) => usage(e.into()),
        other => internal(other.into()),
    }
}

/// `stereoservo run`: exit 0 on arrival, 3 otherwise (summary written in both cases).
pub(crate) fn run(args: RunArgs) -> Result<(), Failure> {
    positive("--fps", Some(args.fps))?;
    positive("--max-seconds", args.max_seconds)?;
    positive("--lost-after", args.lost_after)?;
    positive("--watchdog-ms", args.watchdog_ms)?;
    let config = load_config(args.config.as_deref())?;
    let flags = RecordingOptions {
        rig_from_robot: args.rig_from_robot,
        target_colour: args.target_colour.clone(),
        end_effector_colour: args.end_effector_colour.clone(),
        ..RecordingOptions::default()
    };
    let recording = config.recording.overridden_by(&flags);
    recording.validate().map_err(|e| usage(anyhow::anyhow!(e)))?;
    let colour = |c: &Option<String>, d: &str| c.clone().unwrap_or_else(|| d.to_string());
    let (target, ee) = (
        colour(&recording.target_colour, "yellow"),
        colour(&recording.end_effector_colour, "red"),
    );
    let mut stages = config.stages();
    stages.vision = config
        .vision
        .for_marker_colours(&target, &ee)
        .map_err(|e| usage(anyhow::anyhow!("marker colours: {e}")))?;
    // A live run has no recording.json: a rotation nobody stated is unknown (found from
    // the robot's first motions), not the identity.
    let rig_from_robot = recording.rig_from_robot_or(None);
    let mut live = config.live.clone();
    live.lost_after_s = args.lost_after.unwrap_or(live.lost_after_s);
    live.watchdog_ms = args.watchdog_ms.unwrap_or(live.watchdog_ms);
    let logs = Logs {
        rrd: args.rrd.clone(),
        mcap: args.mcap.clone(),
    };
    let mcap_log = McapLogOptions {
        rig_from_robot,
        ..McapLogOptions::for_recording(None, None)
    };
    let rrd = RrdOptions::named("live", config.control.nominal);
    let sinks = log_sinks(&logs, &stages.vision, mcap_log, rrd)?;
    let opts = LiveRunOptions {
        zenoh: args.zenoh.options(),
        keys: args.topics.keys(&recording),
        fps: args.fps,
        rig_from_robot,
        stages,
        live,
        max_seconds: args.max_seconds,
        approaches: args.approaches as usize,
        stop: stop_flag()?,
    };
    let run = run_live(opts, sinks).map_err(live_failure)?;
    let r = &run.report;
    for n in &r.notes {
        eprintln!("note: {n}");
    }
    println!("{}", r.stage_table());
    if let Some(l) = &r.summary.live {
        let ms = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |x| format!("{x:.3}"));
        println!(
            "live: frame stamp to command published p50 {} ms, p99 {} ms; {} commands, {} holds ({} by the watchdog); {} pairs dropped unmatched, {} frames dropped (back-pressure), {} stale readings",
            ms(l.latency_ms.p50),
            ms(l.latency_ms.p99),
            l.commands,
            l.holds,
            l.watchdog_holds,
            l.pairs_dropped,
            l.frames_dropped,
            l.stale_readings
        );
    }
    println!("ended: {}", run.ended.name());
    write_summary(&r.summary, args.summary.as_deref())?;
    match run.ended {
        EndReason::Arrived => Ok(()),
        other => Err(Failure {
            code: 3,
            error: anyhow::anyhow!("the run ended without arrival ({})", other.name()),
        }),
    }
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), Failure> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create {}", dir.display()))
            .map_err(internal)?;
    }
    let text = serde_json::to_string_pretty(value)
        .context("cannot serialise the report")
        .map_err(internal)?;
    std::fs::write(path, text + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
        .map_err(internal)
}

/// `stereoservo plant`: exit 0 when the controller reported arrival, 3 otherwise (the
/// report is written in both cases).
pub(crate) fn plant(args: PlantArgs) -> Result<(), Failure> {
    positive("--fps", Some(args.fps))?;
    positive("--max-seconds", args.max_seconds)?;
    positive("--max-step-mm", Some(args.max_step_mm))?;
    if !(args.actuation_noise_mm >= 0.0 && args.actuation_noise_mm.is_finite()) {
        return Err(usage(anyhow::anyhow!(
            "--actuation-noise-mm must be a finite number >= 0, got {}",
            args.actuation_noise_mm
        )));
    }
    let config = load_config(args.config.as_deref())?;
    let scenario = RenderScenario::by_name(&args.scenario)
        .ok_or_else(|| {
            let names = accepted_scenario_names();
            usage(anyhow::anyhow!(
                "--scenario {:?}: unknown scenario for the plant; one of {}",
                args.scenario,
                names.join(", ")
            ))
        })?
        .with_render(config.render.clone());
    let transit_frames = args.transit_frames.unwrap_or(scenario.transit_frames);
    let scenario_interlaced = scenario.interlaced;
    let reading_lag_frames = args.reading_lag_frames.unwrap_or(scenario.reading_lag_frames);
    // A lag beyond a second of frames is no controller's.
    if reading_lag_frames > 25 || transit_frames > 25 {
        return Err(usage(anyhow::anyhow!(
            "--transit-frames {transit_frames}, --reading-lag-frames {reading_lag_frames}: at most 25 each"
        )));
    }
    let shutter_s = match args.shutter_ms {
        Some(ms) if !(ms.is_finite() && (0.0..=1000.0 / args.fps).contains(&ms)) => {
            return Err(usage(anyhow::anyhow!(
                "--shutter-ms must be within 0 and a frame period ({:.1} ms), got {ms}",
                1000.0 / args.fps
            )));
        }
        Some(ms) => ms / 1e3,
        None => scenario.shutter_s,
    };
    let opts = PlantOptions {
        zenoh: args.zenoh.options(),
        keys: args.topics.keys(&config.recording),
        scenario,
        scenario_name: args.scenario.clone(),
        seed: args.seed,
        fps: args.fps,
        actuation_noise_mm: args.actuation_noise_mm,
        max_step_mm: args.max_step_mm,
        max_seconds: args.max_seconds,
        hide_mark: args.hide_mark,
        transit_frames,
        reading_lag_frames,
        interlaced: args.interlaced || scenario_interlaced,
        shutter_s,
        retreat_hold_frames: config.control.frames_per_step,
        stop: stop_flag()?,
    };
    let report = run_plant(&opts).map_err(|e| match e {
        stereoservo::live::plant::PlantError::Transport(stereoservo::live::transport::TransportError::Config(_))
        | stereoservo::live::plant::PlantError::Render(_) => usage(e.into()),
        other => internal(other.into()),
    })?;
    println!(
        "plant: {} steps, final true error {:.2} mm, {} commands received, {} holds, ended: {}",
        report.steps, report.final_true_error_mm, report.commands_received, report.holds, report.ended
    );
    if let Some(p) = &args.report {
        write_json(p, &report)?;
        eprintln!("report written to {}", p.display());
    }
    match report.arrived {
        true => Ok(()),
        false => Err(Failure {
            code: 3,
            error: anyhow::anyhow!("the plant ended without the controller's arrival ({})", report.ended),
        }),
    }
}
