//! Pacing of a run: as fast as possible, or at a recording's frame rate.
//!
//! The sequencer asks the clock to wait until pair `seq` is due before it hands the pair
//! to the decoders; the control stage asks whether the decision for pair `seq`, made
//! now, missed its deadline (the start of the next frame period).

use std::time::{Duration, Instant};

/// When pairs are due.
pub trait Clock: Send + Sync {
    /// Blocks until pair `seq` (from 0) is due.
    fn wait_until_due(&self, seq: u64);
    /// Whether a decision for pair `seq` made now is later than its deadline.
    fn missed_deadline(&self, seq: u64) -> bool;
    /// Whether pairs come paced, one in flight at a time with idle time between them (as
    /// from a camera): the pipeline then decodes a pair's two images on two threads
    /// rather than keeping its workers on different pairs. False unless the clock says
    /// otherwise.
    fn paced(&self) -> bool {
        false
    }
}

/// No pacing: every pair is due at once and no deadline is ever missed.
#[derive(Debug, Clone, Copy, Default)]
pub struct AsFastAsPossible;

impl Clock for AsFastAsPossible {
    fn wait_until_due(&self, _seq: u64) {}

    fn missed_deadline(&self, _seq: u64) -> bool {
        false
    }
}

/// Real time at `fps` frames per second from the moment the clock is made: pair `seq` is
/// due at `seq / fps` seconds, and its decision is due before `(seq + 1) / fps`.
#[derive(Debug, Clone, Copy)]
pub struct RealTime {
    start: Instant,
    period: Duration,
}

impl RealTime {
    /// A clock at `fps` frames per second, started now; `None` unless `fps` is finite
    /// and positive with a period that a [`Duration`] can hold.
    pub fn new(fps: f64) -> Option<Self> {
        if !(fps.is_finite() && fps > 0.0) {
            return None;
        }
        let period = Duration::try_from_secs_f64(1.0 / fps).ok()?;
        Some(Self {
            start: Instant::now(),
            period,
        })
    }

    fn due(&self, frames: u64) -> Option<Instant> {
        let frames = u32::try_from(frames).ok()?;
        self.start.checked_add(self.period.checked_mul(frames)?)
    }
}

impl Clock for RealTime {
    fn wait_until_due(&self, seq: u64) {
        if let Some(due) = self.due(seq) {
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }

    fn missed_deadline(&self, seq: u64) -> bool {
        self.due(seq.saturating_add(1))
            .is_some_and(|deadline| Instant::now() > deadline)
    }

    fn paced(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn as_fast_as_possible_never_waits_nor_misses() {
        let c = AsFastAsPossible;
        let t0 = Instant::now();
        for seq in 0..1000 {
            c.wait_until_due(seq);
            assert!(!c.missed_deadline(seq));
        }
        assert!(t0.elapsed() < Duration::from_secs(1));
        assert!(!c.paced());
    }

    #[test]
    fn real_time_paces_pairs_and_sees_late_decisions() {
        assert!(RealTime::new(0.0).is_none());
        assert!(RealTime::new(f64::NAN).is_none());
        assert!(RealTime::new(-25.0).is_none());
        let c = RealTime::new(200.0).expect("200 fps");
        let t0 = Instant::now();
        c.wait_until_due(4); // due 20 ms after the start
        assert!(t0.elapsed() >= Duration::from_millis(19));
        assert!(c.missed_deadline(0), "pair 0's deadline (5 ms) has passed");
        assert!(!c.missed_deadline(1_000), "pair 1000 is due in 5 s");
        assert!(c.paced());
    }
}
