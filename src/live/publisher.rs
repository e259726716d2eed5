//! The control feedback path of a live run: per decision, the increment, the target and
//! the status, in that order; the holds (a frame without a command, the watchdog, the
//! final stop); and the watchdog thread.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::live::messages::{
    INCREMENT_KEY, STATUS_KEY, Status, TARGET_KEY, encode_increment, encode_status, encode_target, wall_clock_ns,
};

/// What one published decision says.
#[derive(Debug, Clone, PartialEq)]
pub struct Published {
    /// The increment, robot base frame, mm (zero for a hold).
    pub increment_robot_mm: Vector3<f64>,
    /// The target, robot base frame, mm (`None` when no robot position is known yet: no
    /// target message then).
    pub target_robot_mm: Option<Vector3<f64>>,
    /// The status.
    pub status: Status,
}

/// The three publishers of a live run and what they have published.
pub struct CommandPublisher {
    increment: zenoh::pubsub::Publisher<'static>,
    target: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
    /// Holds published (mode `hold`).
    pub holds: u64,
    /// Holds published by the watchdog.
    pub watchdog_holds: u64,
    /// Non-zero commands published.
    pub commands: u64,
    /// Wall-clock latencies, frame stamp → published, ms (frame decisions only).
    pub latencies_ms: Vec<f64>,
    /// The last robot position known (a hold's target), mm.
    pub last_robot_mm: Option<Vector3<f64>>,
    /// The last status published.
    pub last_status: Option<Status>,
}

/// Publishing failed.
#[derive(Debug, thiserror::Error)]
#[error("cannot publish on {key}: {why}")]
pub struct PublishError {
    /// Which key expression.
    pub key: &'static str,
    /// Why.
    pub why: String,
}

fn declare(session: &zenoh::Session, key: &'static str) -> Result<zenoh::pubsub::Publisher<'static>, PublishError> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| PublishError {
            key,
            why: e.to_string(),
        })
}

impl CommandPublisher {
    /// Declares the three publishers on `session`.
    pub fn declare(session: &zenoh::Session) -> Result<Self, PublishError> {
        Ok(Self {
            increment: declare(session, INCREMENT_KEY)?,
            target: declare(session, TARGET_KEY)?,
            status: declare(session, STATUS_KEY)?,
            holds: 0,
            watchdog_holds: 0,
            commands: 0,
            latencies_ms: Vec::new(),
            last_robot_mm: None,
            last_status: None,
        })
    }

    fn put(p: &zenoh::pubsub::Publisher<'static>, key: &'static str, bytes: Vec<u8>) -> Result<(), PublishError> {
        p.put(bytes).wait().map_err(|e| PublishError {
            key,
            why: e.to_string(),
        })
    }

    /// Publishes one decision: increment, target, status, each stamped `status.stamp_ns`.
    pub fn publish(&mut self, d: &Published) -> Result<(), PublishError> {
        let stamp = d.status.stamp_ns;
        let enc = |key: &'static str, r: Result<Vec<u8>, crate::live::messages::EncodeError>| {
            r.map_err(|e| PublishError {
                key,
                why: e.to_string(),
            })
        };
        Self::put(
            &self.increment,
            INCREMENT_KEY,
            enc(INCREMENT_KEY, encode_increment(stamp, &d.increment_robot_mm))?,
        )?;
        if let Some(t) = &d.target_robot_mm {
            Self::put(&self.target, TARGET_KEY, enc(TARGET_KEY, encode_target(stamp, t))?)?;
        }
        Self::put(&self.status, STATUS_KEY, enc(STATUS_KEY, encode_status(&d.status))?)?;
        if d.status.mode == "hold" {
            self.holds += 1;
        }
        if d.status.moving {
            self.commands += 1;
        }
        self.last_status = Some(d.status.clone());
        Ok(())
    }

    /// A hold made now (the watchdog's, the final one): zero increment, the last robot
    /// position as the target, mode `hold`, not moving, `reason`.
    pub fn hold_now(&self, reason: &str) -> Published {
        let last = self.last_status.as_ref();
        Published {
            increment_robot_mm: Vector3::zeros(),
            target_robot_mm: self.last_robot_mm,
            status: Status {
                frame: None,
                stamp_ns: wall_clock_ns(),
                mode: "hold".into(),
                calibration_valid: last.is_some_and(|s| s.calibration_valid),
                arrived: last.is_some_and(|s| s.arrived),
                moving: false,
                reason: Some(reason.to_string()),
            },
        }
    }
}

/// When frames last came, shared by the source (which sets it) and the watchdog.
#[derive(Debug, Default)]
pub struct FrameClock {
    last_frame: Mutex<Option<Instant>>,
}

impl FrameClock {
    /// A frame came now.
    pub fn frame_came(&self) {
        if let Ok(mut g) = self.last_frame.lock() {
            *g = Some(Instant::now());
        }
    }

    /// How long since the last frame (`None` before the first).
    pub fn since_last(&self) -> Option<Duration> {
        self.last_frame.lock().ok().and_then(|g| g.map(|t| t.elapsed()))
    }
}

/// The watchdog: once frames have come, publishes one hold each time none has come for
/// `period` (once per gap), until `stop` is set.
pub fn run_watchdog(
    publisher: &Mutex<CommandPublisher>,
    clock: &FrameClock,
    period: Duration,
    stop: &AtomicBool,
) -> Result<(), PublishError> {
    let tick = (period / 4).clamp(Duration::from_millis(2), Duration::from_millis(20));
    let mut held_this_gap = false;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(tick);
        match clock.since_last() {
            Some(gap) if gap >= period => {
                if !held_this_gap {
                    let Ok(mut p) = publisher.lock() else { break };
                    let hold = p.hold_now(&format!("no frame for {} ms (watchdog)", period.as_millis()));
                    p.publish(&hold)?;
                    p.watchdog_holds += 1;
                    held_this_gap = true;
                }
            }
            _ => held_this_gap = false,
        }
    }
    Ok(())
}

/// Shared state of the live run.
pub type SharedPublisher = Arc<Mutex<CommandPublisher>>;
