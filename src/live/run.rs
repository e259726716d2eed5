//! `stereoservo run`: the live pipeline wired up — the session, the subscribers feeding
//! the [`Inbox`], the watchdog, the pipeline with the [`LiveSource`], the final hold.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Matrix3;
use zenoh::Wait;

use crate::config::{LiveConfig, StageConfigs};
use crate::control::ControllerKind;
use crate::live::messages::{RobotMsgType, decode_image, decode_robot};
use crate::live::publisher::{CommandPublisher, FrameClock, PublishError, run_watchdog};
use crate::live::safety::SafetyLimits;
use crate::live::source::{EndReason, Inbox, LiveSource, POLL, StopRules};
use crate::live::transport::{TransportError, ZenohOptions};
use crate::pipeline::{AsFastAsPossible, FrameSink, PipelineError, RunOptions, RunReport, run_pipeline};
use crate::recording::Limits;
use crate::rig::Side;
use crate::summary::{LatencyMs, LiveSummary};

/// The keys a run subscribes to.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveKeys {
    /// Left images.
    pub left: String,
    /// Right images.
    pub right: String,
    /// Robot pose.
    pub robot: String,
    /// The pose's message type.
    pub robot_type: RobotMsgType,
}

/// Everything `run` needs.
pub struct LiveRunOptions {
    /// The session.
    pub zenoh: ZenohOptions,
    /// What to subscribe to.
    pub keys: LiveKeys,
    /// Frame rate, Hz: pairing and reading freshness within half a frame.
    pub fps: f64,
    /// The stated hand-eye rotation; `None` when it is unknown.
    pub rig_from_robot: Option<Matrix3<f64>>,
    /// The stages (vision already set for the marker colours).
    pub stages: StageConfigs,
    /// Safety limits and times (`--watchdog-ms`, `--lost-after` already applied).
    pub live: LiveConfig,
    /// The longest run, s.
    pub max_seconds: Option<f64>,
    /// The run ends at this arrival (1: the first; a task that takes the robot away and
    /// back between approaches, as the bumped scenarios, needs more).
    pub approaches: usize,
    /// Set by SIGINT / SIGTERM.
    pub stop: Arc<AtomicBool>,
}

/// A finished live run.
pub struct LiveRun {
    /// The pipeline's report; its summary carries the `live` object.
    pub report: RunReport,
    /// Why it ended.
    pub ended: EndReason,
}

/// Why a live run could not run.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The session (exit 2 for a bad configuration).
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A subscriber could not be declared.
    #[error("cannot subscribe to {key}: {why}")]
    Subscribe {
        /// Which key.
        key: String,
        /// Why.
        why: String,
    },
    /// Publishing failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// The pipeline failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}

type Subscriber = zenoh::pubsub::Subscriber<()>;

/// Image messages that may wait for their reader, per side; a newer one pushes the
/// oldest out (counted with the frames dropped by back-pressure).
const IMAGE_QUEUE: usize = 2;

fn subscribe(
    session: &zenoh::Session,
    key: &str,
    on_sample: impl Fn(zenoh::sample::Sample) + Send + Sync + 'static,
) -> Result<Subscriber, LiveError> {
    session
        .declare_subscriber(key.to_string())
        .callback(on_sample)
        .wait()
        .map_err(|e| LiveError::Subscribe {
            key: key.to_string(),
            why: e.to_string(),
        })
}

/// The subscribers and the two image readers behind them.
struct Subscribers {
    subs: Vec<Subscriber>,
    readers: Vec<std::thread::JoinHandle<()>>,
    stop: Arc<AtomicBool>,
}

impl Subscribers {
    /// Undeclares the subscribers and ends the readers (each within one [`POLL`]).
    fn close(self) {
        drop(self.subs);
        self.stop.store(true, Ordering::Relaxed);
        for r in self.readers {
            let _ = r.join();
        }
    }
}

/// One side's reader: takes the image messages off Zenoh's receiving thread (which only
/// hands each payload over) and decodes their CDR into the inbox, so the two sides are
/// read at once and the transport is free for the next fragments.
fn image_reader(
    side: Side,
    key: String,
    rx: crossbeam_channel::Receiver<zenoh::bytes::ZBytes>,
    inbox: Arc<Inbox>,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        loop {
            match rx.recv_timeout(POLL) {
                Ok(payload) => match decode_image(side, &key, &payload.to_bytes()) {
                    Ok((stamp_ns, image)) => inbox.push_image(side, stamp_ns, image),
                    Err(issue) => inbox.bad_message(issue.to_string()),
                },
                Err(crossbeam_channel::RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => {}
                Err(_) => break,
            }
        }
    })
}

fn subscribers(session: &zenoh::Session, keys: &LiveKeys, inbox: &Arc<Inbox>) -> Result<Subscribers, LiveError> {
    let stop = Arc::new(AtomicBool::new(false));
    let mut out = Subscribers {
        subs: Vec::new(),
        readers: Vec::new(),
        stop: stop.clone(),
    };
    for (side, key) in [(Side::Left, &keys.left), (Side::Right, &keys.right)] {
        let (tx, rx) = crossbeam_channel::bounded::<zenoh::bytes::ZBytes>(IMAGE_QUEUE);
        out.readers
            .push(image_reader(side, key.clone(), rx.clone(), inbox.clone(), stop.clone()));
        let inbox = inbox.clone();
        let sub = subscribe(session, key, move |sample| {
            let mut payload = sample.payload().clone();
            // Full: the oldest waiting message goes, as for pairs (latency cannot grow).
            while let Err(crossbeam_channel::TrySendError::Full(back)) = tx.try_send(payload) {
                payload = back;
                if rx.try_recv().is_ok() {
                    inbox.image_dropped();
                }
            }
        });
        match sub {
            Ok(sub) => out.subs.push(sub),
            Err(e) => {
                out.close();
                return Err(e);
            }
        }
    }
    let (inbox, k, kind) = (inbox.clone(), keys.robot.clone(), keys.robot_type);
    let sub = subscribe(session, &keys.robot, move |sample| {
        match decode_robot(kind, &sample.payload().to_bytes()) {
            Ok(reading) => inbox.push_reading(reading),
            Err(why) => inbox.bad_message(format!("robot pose on {k}: {why}")),
        }
    });
    match sub {
        Ok(sub) => out.subs.push(sub),
        Err(e) => {
            out.close();
            return Err(e);
        }
    }
    Ok(out)
}

/// Runs the live pipeline until the last approach's arrival, a lost source, `max_seconds` or a signal; in
/// every case publishes a final hold and returns the summary with its `live` object.
pub fn run_live(opts: LiveRunOptions, sinks: Vec<Box<dyn FrameSink>>) -> Result<LiveRun, LiveError> {
    let started = Instant::now();
    let session = opts.zenoh.open()?;
    let publisher = Arc::new(Mutex::new(CommandPublisher::declare(&session)?));
    let clock = Arc::new(FrameClock::default());
    let half_frame_ns = (0.5e9 / opts.fps.max(1e-3)).round() as i64;
    let inbox = Arc::new(Inbox::new(half_frame_ns, clock.clone()));
    let subs = subscribers(&session, &opts.keys, &inbox)?;
    let rules = StopRules {
        stop: opts.stop.clone(),
        started,
        max_duration: opts.max_seconds.map(Duration::from_secs_f64),
        lost_after: Duration::from_secs_f64(opts.live.lost_after_s),
        approaches: opts.approaches,
    };
    let watchdog_stop = Arc::new(AtomicBool::new(false));
    let watchdog = {
        let (p, c, s) = (publisher.clone(), clock.clone(), watchdog_stop.clone());
        let period = Duration::from_secs_f64(opts.live.watchdog_ms / 1e3);
        std::thread::spawn(move || run_watchdog(&p, &c, period, &s))
    };
    // The pipeline starts before the first frame (its threads are up when it comes): the
    // image size is provisional until the first pair is decoded.
    let limits = SafetyLimits::from_config(&opts.live);
    let mut source = LiveSource::new(inbox.clone(), publisher.clone(), limits, rules);
    let run_opts = RunOptions {
        stages: opts.stages,
        controller: ControllerKind::Mixed,
        rig_from_robot: opts.rig_from_robot,
        image_size_px: (640, 480),
        limits: Limits::default(),
        clock: Box::new(AsFastAsPossible),
        progress: None,
    };
    let result = run_pipeline(&mut source, run_opts, sinks);
    watchdog_stop.store(true, Ordering::Relaxed);
    let watchdog_result = watchdog.join();
    let ended = source.ended.unwrap_or(EndReason::LostSource);
    let final_hold = {
        let mut p = publisher.lock().unwrap_or_else(|e| e.into_inner());
        let hold = p.hold_now(&format!("run ended: {}", ended.name()));
        p.publish(&hold)
    };
    subs.close();
    // Closing flushes what was published (the final hold) before the process ends.
    let _ = session.close().wait();
    let mut report = result?;
    final_hold?;
    if let Ok(r) = watchdog_result {
        r?;
    }
    let p = publisher.lock().unwrap_or_else(|e| e.into_inner());
    let counts = inbox.counts();
    // The transport's share of the path: frame stamp → both images here, out of their CDR.
    report
        .stages
        .insert(0, crate::pipeline::StageStats::of("receive", &counts.received_ms));
    if let Some(bad) = &counts.last_bad {
        report.notes.push(format!(
            "{} messages could not be read, the last: {bad}",
            counts.bad_messages
        ));
    }
    report.summary.live = Some(LiveSummary {
        latency_ms: LatencyMs {
            p50: Some(crate::stats::percentile(&p.latencies_ms, 0.5)).filter(|v| v.is_finite()),
            p99: Some(crate::stats::percentile(&p.latencies_ms, 0.99)).filter(|v| v.is_finite()),
        },
        pairs_dropped: counts.pairs_dropped,
        frames_dropped: counts.frames_dropped,
        watchdog_holds: p.watchdog_holds,
        holds: p.holds,
        commands: p.commands,
        stale_readings: source.stale_readings,
        bad_messages: counts.bad_messages,
        clamped: source.clamped,
        ended: ended.name().to_string(),
        wall_s: started.elapsed().as_secs_f64(),
    });
    Ok(LiveRun { report, ended })
}
