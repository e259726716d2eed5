//! `stereoservo plant`: the rendered simulator as a robot and a rig on the middleware.
//!
//! Every tick (`--fps`, real time) it renders the stereo pair from the arm's position
//! ([`crate::sim::render::StereoRenderer`], the scenario of `simulate --render`),
//! publishes the pose, then the left and the right image at once (two threads, as two
//! camera drivers), all stamped with the wall clock when the pair is ready to publish;
//! the grid starts with the first frame and a late tick moves it (no burst of catch-up
//! frames). Between ticks it reads the controller's messages. A target is executed at
//! the next tick (one `step`: the move clamped to `max_step_mm`, plus the actuation noise
//! of [`SimArm`]) when its increment is non-zero and it was computed from a frame rendered
//! after the last move (an older one is stale and ignored); otherwise the arm holds still.
//! With `--transit-frames N` each move is filmed on its way (N frames between the two
//! stations, as [`RenderScenario::transit_frames`], targets ignored meanwhile), and with
//! `--reading-lag-frames L` the pose published with a frame is that of the frame L
//! earlier (as [`RenderScenario::reading_lag_frames`]); with `--interlaced` (or an
//! interlaced scenario) a move in transit is filmed on two fields 20 ms apart (as
//! [`RenderScenario::interlaced`]).
//! A bumped scenario (`bumped-rig`, `-100`, `-turned`) is played as `simulate --render`
//! plays it ([`crate::live::bump`]): after the first arrival the arm backs away in
//! scripted moves, the rig moves with the last of them, and a second approach follows
//! (`run --approaches 2`).
//! It ends on a status with `arrived: true` (a bumped scenario's second approach: on a
//! frame filmed through the moved rig), on `--max-seconds`, or on a signal.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use serde::Serialize;
use zenoh::Wait;

use crate::live::bump::{BumpScript, Tick};
use crate::live::messages::{
    INCREMENT_KEY, RobotReading, STATUS_KEY, TARGET_KEY, decode_increment, decode_status, decode_target,
    encode_compressed_image, encode_raw_image, encode_robot, is_compressed_key, wall_clock_ns,
};
use crate::live::run::LiveKeys;
use crate::live::transport::{TransportError, ZenohOptions};
use crate::logging::camera_frame;
use crate::rig::Side;
use crate::sim::closed_loop::{RenderScenario, SimArm, filmed_exposures};
use crate::sim::render::{ImageEncoding, StereoRenderer};

/// What `plant` needs.
pub struct PlantOptions {
    /// The session.
    pub zenoh: ZenohOptions,
    /// Where to publish the frames and the pose.
    pub keys: LiveKeys,
    /// The scenario (as `simulate --render --scenario`).
    pub scenario: RenderScenario,
    /// Its name, for the report.
    pub scenario_name: String,
    /// Seed of the renderer and the actuation noise.
    pub seed: u64,
    /// Frames per second, real time.
    pub fps: f64,
    /// Actuation noise per axis per step, mm.
    pub actuation_noise_mm: f64,
    /// The longest move one target may cause, mm.
    pub max_step_mm: f64,
    /// The longest run, s.
    pub max_seconds: Option<f64>,
    /// Frames `[from, from + count)` are rendered without the end-effector's mark.
    pub hide_mark: Option<(u64, u64)>,
    /// Frames filmed while the arm moves, per move (0: it is at its new station on the
    /// next frame).
    pub transit_frames: usize,
    /// How many frames late the published pose is behind the images.
    pub reading_lag_frames: usize,
    /// Interlaced frames: a move in transit is filmed on two fields 20 ms apart.
    pub interlaced: bool,
    /// How long the shutter is open on each frame (field), s: a mark in transit is
    /// smeared over its path meanwhile (as [`RenderScenario::shutter_s`]).
    pub shutter_s: f64,
    /// A bumped scenario: frames held at each station of its retreat (the controller's
    /// `[control] frames_per_step`).
    pub retreat_hold_frames: usize,
    /// Set by SIGINT / SIGTERM.
    pub stop: Arc<AtomicBool>,
}

/// The plant's truth report (`--report plant.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantReport {
    /// The scenario.
    pub scenario: String,
    /// The seed.
    pub seed: u64,
    /// Targets executed (moves made).
    pub steps: usize,
    /// Of them, each approach's (one for every scenario but the bumped ones: two).
    pub approach_steps: Vec<usize>,
    /// Scripted moves of a bumped scenario's retreat (not in `steps`).
    pub retreat_moves: usize,
    /// |(P − Q) − r*| at the end, mm (truth; seen from the moved rig once it has moved).
    pub final_true_error_mm: f64,
    /// p1..p7 of the rig as it is at the end (truth: the moved rig's once it has moved).
    pub true_p: [f64; 7],
    /// Whether the controller reported arrival.
    pub arrived: bool,
    /// Target messages received.
    pub commands_received: u64,
    /// Statuses with mode `hold` received.
    pub holds: u64,
    /// Targets ignored because they were computed from a frame older than the last move.
    pub stale_commands_ignored: u64,
    /// Frames published.
    pub frames_published: u64,
    /// Frames rendered without the end-effector's mark.
    pub frames_hidden: u64,
    /// Why it ended: `arrived`, `max seconds`, `signal`.
    pub ended: String,
    /// Wall time, s.
    pub wall_s: f64,
}

/// Why the plant could not run.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// The session.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The renderer refused the scenario's look.
    #[error("renderer: {0}")]
    Render(String),
    /// Zenoh failed.
    #[error("{what}: {why}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Why.
        why: String,
    },
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> PlantError {
    let what = what.into();
    move |e| PlantError::Zenoh {
        what,
        why: e.to_string(),
    }
}

/// What the subscribers collected between two ticks.
#[derive(Default)]
struct Incoming {
    increments: Vec<(i64, Vector3<f64>)>,
    targets: Vec<(i64, Vector3<f64>)>,
    holds: u64,
    /// The stamp of the newest frame a status declared arrival on.
    arrived_ns: Option<i64>,
    targets_received: u64,
}

type Sub = zenoh::pubsub::Subscriber<()>;

fn subscribe(
    session: &zenoh::Session,
    key: &'static str,
    incoming: &Arc<Mutex<Incoming>>,
    on: fn(&mut Incoming, &[u8]),
) -> Result<Sub, PlantError> {
    let inc = incoming.clone();
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let mut g = inc.lock().unwrap_or_else(|p| p.into_inner());
            on(&mut g, &sample.payload().to_bytes());
        })
        .wait()
        .map_err(zerr(format!("cannot subscribe to {key}")))
}

fn on_increment(i: &mut Incoming, b: &[u8]) {
    if let Ok(v) = decode_increment(b) {
        i.increments.push(v);
    }
}

fn on_target(i: &mut Incoming, b: &[u8]) {
    if let Ok(v) = decode_target(b) {
        i.targets.push(v);
        i.targets_received += 1;
    }
}

fn on_status(i: &mut Incoming, b: &[u8]) {
    if let Ok(s) = decode_status(b) {
        i.holds += u64::from(s.mode == "hold");
        if s.arrived {
            i.arrived_ns = i.arrived_ns.max(Some(s.stamp_ns));
        }
    }
}

/// The arm and what it has done.
struct Robot {
    arm: SimArm,
    max_step_mm: f64,
    steps: usize,
    stale: u64,
    /// The stamp of the first frame rendered after the last move (a target computed from
    /// an earlier frame is stale).
    fresh_from_ns: i64,
    moved: bool,
    /// Frames filmed per move on its way.
    transit_frames: usize,
    /// The move under way: from, to (robot frame, mm), and its frames filmed so far.
    transit: Option<(Vector3<f64>, Vector3<f64>, usize)>,
    /// How many frames late the published pose is.
    reading_lag_frames: usize,
    /// The positions filmed on the last `reading_lag_frames + 1` frames, oldest first.
    filmed: VecDeque<Vector3<f64>>,
    /// Interlaced frames: a move in transit is filmed on two fields.
    interlaced: bool,
    /// The shutter's time over the frame period (a move in transit is smeared over it).
    shutter_frames: f64,
    /// A bumped scenario's script.
    script: Option<BumpScript>,
    /// Scripted moves made.
    retreat_moves: usize,
}

impl Robot {
    /// Executes the targets received since the last tick, in order. A target and its
    /// increment are two messages: one whose partner has not come yet (the pair straddles
    /// a tick, as under load) waits for the next tick instead of being taken for a hold
    /// and lost, which would leave the controller waiting for a move that never comes.
    fn execute(&mut self, incoming: &mut Incoming) {
        let increments = std::mem::take(&mut incoming.increments);
        let targets = std::mem::take(&mut incoming.targets);
        let increment_of = |stamp: i64| increments.iter().rev().find(|(s, _)| *s == stamp).map(|(_, u)| *u);
        for &(stamp, target) in &targets {
            let Some(increment) = increment_of(stamp) else {
                incoming.targets.push((stamp, target));
                continue;
            };
            if increment == Vector3::zeros() {
                continue; // a hold: stay still
            }
            if stamp < self.fresh_from_ns || self.transit.is_some() {
                // Stale, or the arm is still on its way (the controller commands from
                // settled frames only).
                self.stale += 1;
                continue;
            }
            let mut step = target - self.arm.robot_mm;
            let norm = step.norm();
            if !norm.is_finite() {
                continue;
            }
            if norm > self.max_step_mm {
                step *= self.max_step_mm / norm;
            }
            let from = self.arm.robot_mm;
            self.arm.execute(&step);
            if self.transit_frames > 0 {
                self.transit = Some((from, self.arm.robot_mm, 0));
            }
            self.steps += 1;
            self.moved = true;
        }
        // Increments whose target has not come yet wait too; the waiting lists stay short
        // (a partner lost for good must not make them grow).
        incoming.increments.extend(
            increments
                .into_iter()
                .filter(|(s, _)| !targets.iter().any(|(t, _)| t == s)),
        );
        for list in [&mut incoming.targets, &mut incoming.increments] {
            let excess = list.len().saturating_sub(MAX_WAITING);
            list.drain(..excess);
        }
    }
}

impl Robot {
    /// The arm at the scenario's start, as `opts` sets it up.
    fn new(opts: &PlantOptions) -> Self {
        let scn = &opts.scenario;
        Self {
            arm: SimArm::new(scn.scene.start_robot_mm, opts.seed, opts.actuation_noise_mm),
            max_step_mm: opts.max_step_mm,
            steps: 0,
            stale: 0,
            fresh_from_ns: i64::MIN,
            moved: false,
            transit_frames: opts.transit_frames,
            transit: None,
            reading_lag_frames: opts.reading_lag_frames,
            filmed: VecDeque::new(),
            interlaced: opts.interlaced,
            shutter_frames: opts.shutter_s * opts.fps,
            script: scn
                .bump
                .map(|b| BumpScript::new(b, scn.scene.rig_from_robot, opts.retreat_hold_frames)),
            retreat_moves: 0,
        }
    }

    /// The tick's part of the script: obeys the controller's targets, or makes the
    /// scripted move and drops the targets; `true` when the last approach has arrived.
    fn tick(&mut self, incoming: &mut Incoming) -> bool {
        let decision = match self.script.as_mut() {
            None if incoming.arrived_ns.is_some() => Tick::Done,
            None => Tick::Obey,
            Some(s) => s.tick(incoming.arrived_ns, self.steps, self.transit.is_some()),
        };
        match decision {
            Tick::Done => return true,
            Tick::Obey => {
                self.execute(incoming);
                if let Some(s) = self.script.as_mut() {
                    s.stepped(self.steps);
                }
            }
            Tick::Scripted(step) => {
                incoming.targets.clear();
                incoming.increments.clear();
                if let Some(step) = step {
                    let from = self.arm.robot_mm;
                    self.arm.robot_mm += step;
                    if self.transit_frames > 0 {
                        self.transit = Some((from, self.arm.robot_mm, 0));
                    }
                    self.retreat_moves += 1;
                    self.moved = true;
                }
            }
        }
        false
    }

    /// A point of the scene (rig frame before any move, mm) as the rig sees it now.
    fn seen(&self, x_rig_mm: Vector3<f64>) -> Vector3<f64> {
        match self.script.as_ref().and_then(BumpScript::moved) {
            Some(b) => b.moved_rig_point(&x_rig_mm),
            None => x_rig_mm,
        }
    }

    /// Renders the next frame (without the mark when `hide`) through the rig as it is
    /// now; with it, the pose to publish ([`Self::film`]).
    fn render_next(
        &mut self,
        renderer: &mut StereoRenderer,
        scn: &RenderScenario,
        hide: bool,
        frame: u64,
    ) -> (crate::sim::render::RenderedPair, Vector3<f64>) {
        let (at_mm, read_mm, exposures) = self.film();
        let target_rig = self.seen(scn.scene.target_rig_mm());
        if hide {
            // Far behind the cameras: not in either image.
            return (
                renderer.render_pair(target_rig, Vector3::new(0.0, 0.0, -1.0e5), frame),
                read_mm,
            );
        }
        let q_rig = self.seen(scn.scene.rig_from_robot_point(&at_mm));
        let exposures: Vec<Vec<Vector3<f64>>> = exposures
            .iter()
            .map(|e| e.iter().map(|p| self.seen(scn.scene.rig_from_robot_point(p))).collect())
            .collect();
        (renderer.render_filmed(target_rig, q_rig, &exposures, frame), read_mm)
    }

    /// Where the next frame films the arm ([`Self::filmed_mm`]) and the pose published
    /// with it: that of the frame `reading_lag_frames` before (the first's before then).
    /// While a move is in transit, with interlaced frames or a shutter open for a while,
    /// also what the frame's exposures film ([`filmed_exposures`]; empty otherwise).
    fn film(&mut self) -> (Vector3<f64>, Vector3<f64>, Vec<Vec<Vector3<f64>>>) {
        let fields = match self.transit {
            Some((from, to, filmed)) if self.interlaced || self.shutter_frames > 0.0 => filmed_exposures(
                from,
                to,
                filmed,
                self.transit_frames,
                self.interlaced,
                self.shutter_frames,
            ),
            _ => Vec::new(),
        };
        let at = self.filmed_mm();
        self.filmed.push_back(at);
        if self.filmed.len() > self.reading_lag_frames + 1 {
            self.filmed.pop_front();
        }
        (at, self.filmed.front().copied().unwrap_or(at), fields)
    }

    /// Where the next frame films the arm, robot frame, mm: on its way while a move is in
    /// transit (the k-th of N frames at k/(N + 1) of the way), else where it is; the move
    /// is over once its N frames are filmed.
    fn filmed_mm(&mut self) -> Vector3<f64> {
        let Some((from, to, filmed)) = self.transit else {
            return self.arm.robot_mm;
        };
        let s = (filmed + 1) as f64 / (self.transit_frames + 1) as f64;
        self.transit = (filmed + 1 < self.transit_frames).then_some((from, to, filmed + 1));
        from + (to - from) * s
    }
}

/// Most targets (and increments) kept waiting for their partner message.
const MAX_WAITING: usize = 16;

struct Outputs {
    pose: zenoh::pubsub::Publisher<'static>,
    left: zenoh::pubsub::Publisher<'static>,
    right: zenoh::pubsub::Publisher<'static>,
}

fn declare(session: &zenoh::Session, key: &str) -> Result<zenoh::pubsub::Publisher<'static>, PlantError> {
    session
        .declare_publisher(key.to_string())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(zerr(format!("cannot publish on {key}")))
}

/// One image ready to be stamped: PNG/JPEG bytes (a `/compressed` key) or the pixels.
enum ReadyImage {
    Compressed(&'static str, Vec<u8>),
    Raw(image::RgbImage),
}

impl ReadyImage {
    /// Encodes `img` as the key asks (the scenario's PNG or JPEG for a compressed key).
    fn new(renderer: &StereoRenderer, encoding: ImageEncoding, key: &str, img: image::RgbImage) -> Self {
        if !is_compressed_key(key) {
            return ReadyImage::Raw(img);
        }
        let format = match encoding {
            ImageEncoding::Png => "png",
            ImageEncoding::Jpeg { .. } => "jpeg",
        };
        ReadyImage::Compressed(format, renderer.encode(&img))
    }

    /// The CDR message stamped `stamp_ns`.
    fn message(self, side: Side, stamp_ns: i64) -> Result<Vec<u8>, PlantError> {
        let frame_id = camera_frame(side);
        let r = match self {
            ReadyImage::Compressed(format, bytes) => encode_compressed_image(stamp_ns, &frame_id, format, &bytes),
            ReadyImage::Raw(img) => encode_raw_image(stamp_ns, &frame_id, &img),
        };
        r.map_err(|e| PlantError::Zenoh {
            what: "encoding an image".into(),
            why: e.to_string(),
        })
    }
}

/// Runs the plant until the controller reports arrival, `max_seconds` or a signal.
pub fn run_plant(opts: &PlantOptions) -> Result<PlantReport, PlantError> {
    let started = Instant::now();
    let scn = &opts.scenario;
    let mut renderer = StereoRenderer::new(&scn.scene.rig, scn.render.clone(), opts.seed)
        .map_err(|e| PlantError::Render(e.to_string()))?;
    let session = opts.zenoh.open()?;
    let out = Outputs {
        pose: declare(&session, &opts.keys.robot)?,
        left: declare(&session, &opts.keys.left)?,
        right: declare(&session, &opts.keys.right)?,
    };
    let incoming = Arc::new(Mutex::new(Incoming::default()));
    let subs = [
        subscribe(&session, INCREMENT_KEY, &incoming, on_increment)?,
        subscribe(&session, TARGET_KEY, &incoming, on_target)?,
        subscribe(&session, STATUS_KEY, &incoming, on_status)?,
    ];
    let mut robot = Robot::new(opts);
    let period = Duration::from_secs_f64(1.0 / opts.fps.max(1e-3));
    let max = opts.max_seconds.map(Duration::from_secs_f64);
    let (mut frame, mut hidden) = (0u64, 0u64);
    // The real-time grid starts with the first frame, once the session is up (not when
    // the process started: that would publish the first frames in a burst).
    let mut tick = Instant::now();
    let ended = loop {
        {
            let mut g = incoming.lock().unwrap_or_else(|p| p.into_inner());
            if robot.tick(&mut g) {
                break "arrived";
            }
        }
        if opts.stop.load(Ordering::Relaxed) {
            break "signal";
        }
        if max.is_some_and(|m| started.elapsed() >= m) {
            break "max seconds";
        }
        let hide = opts
            .hide_mark
            .is_some_and(|(from, n)| frame >= from && frame < from + n);
        let (pair, read_mm) = robot.render_next(&mut renderer, scn, hide, frame);
        hidden += u64::from(hide);
        let enc = scn.render.encoding;
        let left = ReadyImage::new(&renderer, enc, &opts.keys.left, pair.left);
        let right = ReadyImage::new(&renderer, enc, &opts.keys.right, pair.right);
        // Stamped when ready to publish, as a camera driver stamps at capture: rendering
        // and encoding are the camera's time, not the pipeline's.
        let stamp_ns = wall_clock_ns();
        if std::mem::take(&mut robot.moved) {
            robot.fresh_from_ns = stamp_ns;
        }
        if let Some(s) = robot.script.as_mut() {
            s.filmed(stamp_ns);
        }
        let reading = RobotReading {
            stamp_ns,
            position_robot_mm: read_mm,
        };
        let pose = encode_robot(opts.keys.robot_type, &reading).map_err(|e| PlantError::Zenoh {
            what: "encoding the pose".into(),
            why: e.to_string(),
        })?;
        out.pose.put(pose).wait().map_err(zerr("publishing the pose"))?;
        // The two cameras publish at once, as two drivers would (each encodes its own
        // message): the pair is complete at the subscriber sooner.
        let publish = |img: ReadyImage, side: Side, p: &zenoh::pubsub::Publisher<'static>| {
            let msg = img.message(side, stamp_ns)?;
            p.put(msg)
                .wait()
                .map_err(zerr(format!("publishing the {} image", side.name())))
        };
        let (l, r) = std::thread::scope(|s| {
            let r = s.spawn(|| publish(right, Side::Right, &out.right));
            let l = publish(left, Side::Left, &out.left);
            (l, r.join())
        });
        l?;
        r.map_err(|_| PlantError::Zenoh {
            what: "publishing the right image".into(),
            why: "the publishing thread panicked".into(),
        })??;
        frame += 1;
        // The next tick on the real-time grid; a late tick moves the grid (it is not made
        // up for with a burst of frames).
        tick += period;
        match tick.checked_duration_since(Instant::now()) {
            Some(wait) => std::thread::sleep(wait),
            None => tick = Instant::now(),
        }
    };
    drop(subs);
    let _ = session.close().wait();
    let g = incoming.lock().unwrap_or_else(|p| p.into_inner());
    let moved = robot.script.as_ref().and_then(BumpScript::moved);
    let approach_steps = match &robot.script {
        Some(s) => s.approach_steps.clone(),
        None => vec![robot.steps],
    };
    Ok(PlantReport {
        scenario: opts.scenario_name.clone(),
        seed: opts.seed,
        steps: robot.steps,
        approach_steps,
        retreat_moves: robot.retreat_moves,
        final_true_error_mm: scn.true_error_mm(&robot.arm.robot_mm, moved),
        true_p: scn.scene.rig.p_vector(robot.seen(scn.scene.target_rig_mm()).z).0,
        arrived: ended == "arrived",
        commands_received: g.targets_received,
        holds: g.holds,
        stale_commands_ignored: robot.stale,
        frames_published: frame,
        frames_hidden: hidden,
        ended: ended.to_string(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> Robot {
        Robot {
            arm: SimArm::new(Vector3::zeros(), 0, 0.0),
            max_step_mm: 10.0,
            steps: 0,
            stale: 0,
            fresh_from_ns: 100,
            moved: false,
            transit_frames: 0,
            transit: None,
            reading_lag_frames: 0,
            filmed: VecDeque::new(),
            interlaced: false,
            shutter_frames: 0.0,
            script: None,
            retreat_moves: 0,
        }
    }

    /// A move filmed in transit: three frames on its way at 1/4, 2/4, 3/4, then at its
    /// station; a target while it moves is not executed.
    #[test]
    fn a_move_in_transit_is_filmed_on_its_way_and_refuses_targets() {
        let to = |stamp: i64, x: f64| Incoming {
            increments: vec![(stamp, Vector3::new(x, 0.0, 0.0))],
            targets: vec![(stamp, Vector3::new(x, 0.0, 0.0))],
            ..Incoming::default()
        };
        let mut r = Robot {
            transit_frames: 3,
            ..robot()
        };
        r.execute(&mut to(200, 8.0));
        let xs: Vec<f64> = (0..5).map(|_| r.filmed_mm().x).collect();
        assert_eq!(xs, [2.0, 4.0, 6.0, 8.0, 8.0]);
        // Published two frames late: the first frame's pose until there are three.
        let mut r = Robot {
            transit_frames: 3,
            reading_lag_frames: 2,
            ..robot()
        };
        r.execute(&mut to(200, 8.0));
        let read: Vec<(f64, f64)> = (0..5).map(|_| r.film()).map(|(a, b, _)| (a.x, b.x)).collect();
        assert_eq!(read, [(2.0, 2.0), (4.0, 2.0), (6.0, 2.0), (8.0, 4.0), (8.0, 6.0)]);
        let mut r = Robot {
            transit_frames: 3,
            ..robot()
        };
        r.execute(&mut to(200, 8.0));
        r.filmed_mm();
        r.execute(&mut to(300, 1.0));
        assert_eq!((r.steps, r.stale), (1, 1));
    }

    #[test]
    fn the_plant_moves_on_fresh_non_zero_targets_only_and_clamps_them() {
        let mut r = robot();
        let mut i = Incoming {
            increments: vec![
                (100, Vector3::zeros()),
                (50, Vector3::x()),
                (200, Vector3::new(30.0, 40.0, 0.0)),
            ],
            targets: vec![
                (100, Vector3::new(5.0, 0.0, 0.0)),   // a hold: zero increment
                (50, Vector3::new(1.0, 0.0, 0.0)),    // stale: before the last move's frame
                (200, Vector3::new(30.0, 40.0, 0.0)), // clamped to 10 mm
            ],
            ..Incoming::default()
        };
        r.execute(&mut i);
        assert_eq!((r.steps, r.stale), (1, 1));
        assert!((r.arm.robot_mm - Vector3::new(6.0, 8.0, 0.0)).norm() < 1e-12);
        assert!(r.moved && i.targets.is_empty() && i.increments.is_empty());
    }

    #[test]
    fn a_target_whose_increment_comes_a_tick_later_is_executed_then_not_lost() {
        let mut r = robot();
        let mut i = Incoming {
            targets: vec![(300, Vector3::new(3.0, 0.0, 0.0))],
            ..Incoming::default()
        };
        r.execute(&mut i);
        assert_eq!(r.steps, 0, "not yet: its increment has not come");
        assert_eq!(i.targets.len(), 1);
        i.increments.push((300, Vector3::new(3.0, 0.0, 0.0)));
        r.execute(&mut i);
        assert_eq!(r.steps, 1);
        assert!((r.arm.robot_mm - Vector3::new(3.0, 0.0, 0.0)).norm() < 1e-12);
        // The other order: the increment first.
        i.increments.push((400, Vector3::new(0.0, 2.0, 0.0)));
        r.execute(&mut i);
        assert_eq!((r.steps, i.increments.len()), (1, 1));
        i.targets.push((400, Vector3::new(3.0, 2.0, 0.0)));
        r.execute(&mut i);
        assert_eq!(r.steps, 2);
        assert!(i.targets.is_empty() && i.increments.is_empty());
        // A partner that never comes does not make the waiting lists grow.
        for k in 0..100 {
            i.increments.push((1000 + k, Vector3::zeros()));
            r.execute(&mut i);
        }
        assert!(i.increments.len() <= MAX_WAITING);
    }
}
