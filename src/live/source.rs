//! The live source: subscribers fill an [`Inbox`] (left and right images paired by
//! stamp, robot readings), and [`LiveSource`] hands the pairs to the pipeline as a
//! closed loop, publishing each frame's decision when the control stage reports it.
//!
//! - Pairing: an image is paired with the other side's image whose stamp is within half
//!   a frame; an image that can no longer be matched (the other side has moved past it) is
//!   dropped and counted (`pairs_dropped`).
//! - Back-pressure: at most [`PAIR_QUEUE`] formed pairs wait; a newer pair pushes the
//!   oldest out and counts it (`frames_dropped`), so latency cannot grow.
//! - Every wait is bounded: the source polls its stop conditions (a signal, arrival,
//!   `--max-seconds`, no frame for `--lost-after`) at least every [`POLL`].

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use crate::codec::EncodedImage;
use crate::live::messages::{RobotReading, Status, wall_clock_ns};
use crate::live::publisher::{FrameClock, Published, SharedPublisher};
use crate::live::safety::{SafetyLimits, fresh_reading};
use crate::pipeline::{Feedback, Flow, Source, SourceError, SourceEvent, SourceImage, SourcePair};
use crate::rig::Side;

/// Formed pairs that may wait for the pipeline; a newer one pushes the oldest out.
pub const PAIR_QUEUE: usize = 1;
/// Unpaired images kept per side.
const SIDE_QUEUE: usize = 4;
/// Robot readings kept.
const READINGS: usize = 64;
/// The longest a wait goes without looking at the stop conditions.
pub const POLL: Duration = Duration::from_millis(10);

/// A stereo pair as it arrived.
#[derive(Debug, Clone)]
pub struct LivePair {
    /// The left image's header stamp, ns (the frame's stamp).
    pub stamp_ns: i64,
    /// Left image.
    pub left: EncodedImage,
    /// Right image.
    pub right: EncodedImage,
}

#[derive(Default)]
struct InboxState {
    sides: [VecDeque<(i64, EncodedImage)>; 2],
    pairs: VecDeque<LivePair>,
    readings: VecDeque<RobotReading>,
    pairs_dropped: u64,
    frames_dropped: u64,
    bad_messages: u64,
    last_bad: Option<String>,
    /// Frame stamp → the pair formed here (both images received and decoded from CDR), ms.
    received_ms: Vec<f64>,
}

/// What the subscribers fill and the source empties.
pub struct Inbox {
    state: Mutex<InboxState>,
    changed: Condvar,
    tolerance_ns: i64,
    clock: Arc<FrameClock>,
}

/// The inbox's counters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InboxCounts {
    /// Images dropped unmatched.
    pub pairs_dropped: u64,
    /// Pairs dropped by back-pressure.
    pub frames_dropped: u64,
    /// Messages that could not be read.
    pub bad_messages: u64,
    /// The last of them, why.
    pub last_bad: Option<String>,
    /// Frame stamp → pair received (the transport's share of the latency), ms.
    pub received_ms: Vec<f64>,
}

impl Inbox {
    /// An inbox pairing within `tolerance_ns` (half a frame), telling `clock` when a pair
    /// is formed.
    pub fn new(tolerance_ns: i64, clock: Arc<FrameClock>) -> Self {
        Self {
            state: Mutex::new(InboxState::default()),
            changed: Condvar::new(),
            tolerance_ns,
            clock,
        }
    }

    fn lock(&self) -> MutexGuard<'_, InboxState> {
        // A poisoned lock only means a subscriber callback panicked mid-update; the
        // queues are still well-formed.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// An image of `side` stamped `stamp_ns` arrived.
    pub fn push_image(&self, side: Side, stamp_ns: i64, image: EncodedImage) {
        let (me, other) = (side.index(), 1 - side.index());
        let tol = self.tolerance_ns;
        let mut s = self.lock();
        // Images of the other side too old to match this one, or any later one.
        let before = s.sides[other].len();
        s.sides[other].retain(|(t, _)| *t >= stamp_ns - tol);
        s.pairs_dropped += (before - s.sides[other].len()) as u64;
        let found = s.sides[other].iter().position(|(t, _)| (t - stamp_ns).abs() <= tol);
        let Some(k) = found else {
            s.sides[me].push_back((stamp_ns, image));
            if s.sides[me].len() > SIDE_QUEUE {
                s.sides[me].pop_front();
                s.pairs_dropped += 1;
            }
            return;
        };
        let Some((other_stamp, other_image)) = s.sides[other].remove(k) else {
            return;
        };
        let (left_stamp, left, right) = match side {
            Side::Left => (stamp_ns, image, other_image),
            Side::Right => (other_stamp, other_image, image),
        };
        s.received_ms.push((wall_clock_ns() - left_stamp) as f64 / 1e6);
        s.pairs.push_back(LivePair {
            stamp_ns: left_stamp,
            left,
            right,
        });
        while s.pairs.len() > PAIR_QUEUE {
            s.pairs.pop_front();
            s.frames_dropped += 1;
        }
        drop(s);
        self.clock.frame_came();
        self.changed.notify_all();
    }

    /// A robot reading arrived.
    pub fn push_reading(&self, reading: RobotReading) {
        let mut s = self.lock();
        s.readings.push_back(reading);
        if s.readings.len() > READINGS {
            s.readings.pop_front();
        }
        drop(s);
        self.changed.notify_all();
    }

    /// An image message was dropped before it was read: its side's queue was full
    /// (back-pressure, counted with the frames dropped).
    pub fn image_dropped(&self) {
        self.lock().frames_dropped += 1;
    }

    /// A message could not be read (it is skipped).
    pub fn bad_message(&self, why: String) {
        let mut s = self.lock();
        s.bad_messages += 1;
        s.last_bad = Some(why);
    }

    /// The oldest waiting pair, waiting at most `wait` for one.
    pub fn next_pair(&self, wait: Duration) -> Option<LivePair> {
        let s = self.lock();
        let (mut s, _) = self
            .changed
            .wait_timeout_while(s, wait, |s| s.pairs.is_empty())
            .unwrap_or_else(|p| p.into_inner());
        s.pairs.pop_front()
    }

    /// The fresh reading for a frame stamped `stamp_ns`, waiting at most `wait` for one
    /// to arrive (a reading published just after its frame).
    pub fn reading_for(&self, stamp_ns: i64, wait: Duration) -> Option<RobotReading> {
        let tol = self.tolerance_ns;
        let s = self.lock();
        let (s, _) = self
            .changed
            .wait_timeout_while(s, wait, |s| fresh_reading(&s.readings, stamp_ns, tol).is_none())
            .unwrap_or_else(|p| p.into_inner());
        fresh_reading(&s.readings, stamp_ns, tol)
    }

    /// The newest reading, if any.
    pub fn latest_reading(&self) -> Option<RobotReading> {
        self.lock().readings.iter().max_by_key(|r| r.stamp_ns).copied()
    }

    /// The counters so far.
    pub fn counts(&self) -> InboxCounts {
        let s = self.lock();
        InboxCounts {
            pairs_dropped: s.pairs_dropped,
            frames_dropped: s.frames_dropped,
            bad_messages: s.bad_messages,
            last_bad: s.last_bad.clone(),
            received_ms: s.received_ms.clone(),
        }
    }
}

/// Why a live run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndReason {
    /// The controller declared arrival (exit 0).
    Arrived,
    /// Frames stopped for `--lost-after`.
    LostSource,
    /// `--max-seconds` passed.
    MaxSeconds,
    /// SIGINT or SIGTERM.
    Signal,
}

impl EndReason {
    /// `arrived`, `lost source`, `max seconds`, `signal`.
    pub fn name(self) -> &'static str {
        match self {
            EndReason::Arrived => "arrived",
            EndReason::LostSource => "lost source",
            EndReason::MaxSeconds => "max seconds",
            EndReason::Signal => "signal",
        }
    }
}

/// When the source stops.
#[derive(Debug, Clone)]
pub struct StopRules {
    /// Set by the signal handler.
    pub stop: Arc<AtomicBool>,
    /// The run's start.
    pub started: Instant,
    /// The longest run, if bounded.
    pub max_duration: Option<Duration>,
    /// No frame for this long, once frames have come: the source is lost.
    pub lost_after: Duration,
    /// The run ends at this arrival (≥ 1): an arrival counts once, and the next only
    /// after a move has been commanded since (the robot taken away and servoed back).
    pub approaches: usize,
}

impl StopRules {
    fn check(&self, last_frame: Option<Instant>) -> Option<EndReason> {
        if self.stop.load(Ordering::Relaxed) {
            return Some(EndReason::Signal);
        }
        if self.max_duration.is_some_and(|d| self.started.elapsed() >= d) {
            return Some(EndReason::MaxSeconds);
        }
        if last_frame.is_some_and(|t| t.elapsed() >= self.lost_after) {
            return Some(EndReason::LostSource);
        }
        None
    }
}

/// The frame the pipeline is working on.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    frame: u64,
    stamp_ns: i64,
    reading: Option<RobotReading>,
}

/// The live feed as a closed-loop [`Source`].
pub struct LiveSource {
    inbox: Arc<Inbox>,
    publisher: SharedPublisher,
    limits: SafetyLimits,
    rules: StopRules,
    first_stamp_ns: Option<i64>,
    next_frame: u64,
    last_frame_at: Option<Instant>,
    in_flight: Option<InFlight>,
    /// Why the run ended (set when the source stops).
    pub ended: Option<EndReason>,
    /// Frames without a fresh robot reading.
    pub stale_readings: u64,
    /// Steps shortened by the limits.
    pub clamped: u64,
    /// Arrivals so far.
    pub arrivals: usize,
    /// Whether the last arrival still stands (no move commanded since).
    at_goal: bool,
}

impl LiveSource {
    /// A source over `inbox`, publishing with `publisher`.
    pub fn new(inbox: Arc<Inbox>, publisher: SharedPublisher, limits: SafetyLimits, rules: StopRules) -> Self {
        Self {
            inbox,
            publisher,
            limits,
            rules,
            first_stamp_ns: None,
            next_frame: 0,
            last_frame_at: None,
            in_flight: None,
            ended: None,
            stale_readings: 0,
            clamped: 0,
            arrivals: 0,
            at_goal: false,
        }
    }

    /// Waits, bounded by the stop rules, for the next pair (`last_frame_at`: when the
    /// last one came, `None` before the first).
    pub fn wait_pair(inbox: &Inbox, rules: &StopRules, last_frame_at: Option<Instant>) -> Result<LivePair, EndReason> {
        loop {
            if let Some(why) = rules.check(last_frame_at) {
                return Err(why);
            }
            if let Some(p) = inbox.next_pair(POLL) {
                return Ok(p);
            }
        }
    }

    fn pair_event(&mut self, pair: LivePair) -> SourceEvent {
        let frame = self.next_frame;
        self.next_frame += 1;
        self.last_frame_at = Some(Instant::now());
        let first = *self.first_stamp_ns.get_or_insert(pair.stamp_ns);
        // A reading published just after its frame is waited for, at most half a frame.
        let wait = Duration::from_nanos(u64::try_from(self.inbox.tolerance_ns).unwrap_or(0));
        let reading = self.inbox.reading_for(pair.stamp_ns, wait);
        if reading.is_none() {
            self.stale_readings += 1;
        }
        self.in_flight = Some(InFlight {
            frame,
            stamp_ns: pair.stamp_ns,
            reading,
        });
        SourceEvent::Pair(SourcePair {
            frame,
            t_s: (pair.stamp_ns - first) as f64 / 1e9,
            robot_mm: reading.map(|r| r.position_robot_mm),
            left: SourceImage::Encoded(pair.left),
            right: SourceImage::Encoded(pair.right),
            truth: None,
        })
    }

    /// What to publish for the frame in flight, given the control stage's feedback.
    fn decision(&mut self, f: &InFlight, fb: &Feedback) -> Published {
        let pose = f.reading.map(|r| r.position_robot_mm);
        let hold = |reason: String, arrived: bool| Status {
            frame: Some(f.frame),
            stamp_ns: f.stamp_ns,
            mode: "hold".into(),
            calibration_valid: fb.calibration_valid,
            arrived,
            moving: false,
            reason: Some(reason),
        };
        let no_step = |status: Status| Published {
            increment_robot_mm: Vector3::zeros(),
            target_robot_mm: pose,
            status,
        };
        if f.reading.is_none() {
            return no_step(hold("no robot reading within half a frame of the frame".into(), false));
        }
        if !fb.used {
            let why = fb.skipped.clone().unwrap_or_else(|| "frame not used".into());
            return no_step(hold(why, false));
        }
        if fb.arrived {
            return no_step(hold("arrived".into(), true));
        }
        let mode = fb.mode.name().to_string();
        let (Some(u), Some(p)) = (fb.command_robot_mm, pose) else {
            let mut s = hold("holding still: averaging the station's frames".into(), false);
            if fb.mode != crate::control::Mode::None {
                s.mode = mode;
            }
            return no_step(s);
        };
        let step = self.limits.limit(&p, &u);
        if step.clamped {
            self.clamped += 1;
        }
        let moving = step.increment_robot_mm != Vector3::zeros();
        let reason = match (moving, step.clamped) {
            (false, _) => Some("the step left no room in the workspace box".to_string()),
            (true, true) => Some("step shortened by the step clamp or the workspace box".to_string()),
            (true, false) => None,
        };
        Published {
            increment_robot_mm: step.increment_robot_mm,
            target_robot_mm: Some(step.target_robot_mm),
            status: Status {
                frame: Some(f.frame),
                stamp_ns: f.stamp_ns,
                mode: if moving { mode } else { "hold".into() },
                calibration_valid: fb.calibration_valid,
                arrived: false,
                moving,
                reason,
            },
        }
    }
}

impl Source for LiveSource {
    fn next_event(&mut self) -> Result<Option<SourceEvent>, SourceError> {
        match Self::wait_pair(&self.inbox, &self.rules, self.last_frame_at) {
            Ok(p) => Ok(Some(self.pair_event(p))),
            Err(why) => {
                self.ended = Some(why);
                Ok(None)
            }
        }
    }

    fn image_size_provisional(&self) -> bool {
        true
    }

    fn closed_loop(&self) -> bool {
        true
    }

    fn feedback(&mut self, fb: &Feedback) -> Result<Flow, SourceError> {
        let Some(f) = self.in_flight.take() else {
            return Ok(Flow::Continue);
        };
        let d = self.decision(&f, fb);
        let mut p = self
            .publisher
            .lock()
            .map_err(|_| SourceError::Failed("publisher lock poisoned".into()))?;
        if let Some(r) = f.reading.or_else(|| self.inbox.latest_reading()) {
            p.last_robot_mm = Some(r.position_robot_mm);
        }
        let d = Published {
            target_robot_mm: d.target_robot_mm.or(p.last_robot_mm),
            ..d
        };
        p.publish(&d).map_err(|e| SourceError::Failed(e.to_string()))?;
        p.latencies_ms.push((wall_clock_ns() - f.stamp_ns) as f64 / 1e6);
        if fb.arrived && !self.at_goal {
            self.at_goal = true;
            self.arrivals += 1;
        } else if d.status.moving {
            self.at_goal = false;
        }
        if fb.arrived && self.arrivals >= self.rules.approaches.max(1) {
            self.ended = Some(EndReason::Arrived);
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::CompressedFormat;

    fn img(tag: u8) -> EncodedImage {
        EncodedImage::Compressed {
            format: CompressedFormat::Png,
            bytes: vec![tag],
            source: String::new(),
        }
    }

    fn tag(i: &EncodedImage) -> u8 {
        match i {
            EncodedImage::Compressed { bytes, .. } => bytes[0],
            EncodedImage::Rgb8 { .. } => 0,
        }
    }

    const MS: i64 = 1_000_000;

    #[test]
    fn pairs_form_within_half_a_frame_and_unmatched_images_are_counted() {
        let inbox = Inbox::new(20 * MS, Arc::new(FrameClock::default()));
        inbox.push_image(Side::Left, 0, img(1));
        inbox.push_image(Side::Right, 5 * MS, img(2)); // pairs with left 0
        let p = inbox.next_pair(Duration::ZERO).unwrap();
        assert_eq!((p.stamp_ns, tag(&p.left), tag(&p.right)), (0, 1, 2));
        inbox.push_image(Side::Left, 40 * MS, img(3)); // its right never comes
        inbox.push_image(Side::Left, 80 * MS, img(4));
        inbox.push_image(Side::Right, 81 * MS, img(5)); // drops left 40, pairs with left 80
        let p = inbox.next_pair(Duration::ZERO).unwrap();
        assert_eq!((tag(&p.left), tag(&p.right)), (4, 5));
        assert_eq!(inbox.counts().pairs_dropped, 1);
        assert!(inbox.next_pair(Duration::from_millis(1)).is_none());
    }

    #[test]
    fn back_pressure_drops_the_oldest_pair() {
        let inbox = Inbox::new(20 * MS, Arc::new(FrameClock::default()));
        for k in 0..3u8 {
            let t = i64::from(k) * 40 * MS;
            inbox.push_image(Side::Left, t, img(10 + k));
            inbox.push_image(Side::Right, t, img(20 + k));
        }
        let p = inbox.next_pair(Duration::ZERO).unwrap();
        assert_eq!(tag(&p.left), 12, "the newest pair is kept");
        assert_eq!(inbox.counts().frames_dropped, 3 - PAIR_QUEUE as u64);
    }

    #[test]
    fn the_stop_rules_end_a_wait_without_frames() {
        let inbox = Inbox::new(20 * MS, Arc::new(FrameClock::default()));
        let rules = StopRules {
            stop: Arc::new(AtomicBool::new(false)),
            started: Instant::now(),
            max_duration: Some(Duration::from_millis(30)),
            lost_after: Duration::from_secs(2),
            approaches: 1,
        };
        assert_eq!(
            LiveSource::wait_pair(&inbox, &rules, None).err(),
            Some(EndReason::MaxSeconds)
        );
        rules.stop.store(true, Ordering::Relaxed);
        assert_eq!(
            LiveSource::wait_pair(&inbox, &rules, None).err(),
            Some(EndReason::Signal)
        );
    }
}
