//! The bytes of images in flight: how the pipeline's memory is bounded whatever the image
//! size.
//!
//! The channels bound the pairs in flight by count (`[pipeline] channel_capacity`), about
//! 20–30 decoded pairs once every channel is full. That is 40–55 MB of 640×480 images, but
//! ten times as much at 1920×1080 and forty times at 4K. So the source thread also takes a
//! [`Ticket`] for each pair *before* it reads it, for the pair's decoded size (the last
//! pair's, or the recording's image size before the first), and waits while the tickets
//! out would pass `[pipeline] in_flight_mb`. The ticket travels with the pair and is given
//! back when the pair's images are let go: at the control stage, or after the log writers
//! when they keep the images. One pair is always let in, however large, so a run never
//! stalls; tickets are taken in frame order, so the control stage's re-ordering always
//! gets the pair it waits for. When the control stage or the sink stage ends (at the end
//! of the run, on a log writer's error, on a bug), a [`Closer`] stops all waiting: the
//! tickets still out may sit in a channel nobody reads, and the stages upstream must run
//! on to see their channels close.

use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};

/// The in-flight budget of one run (nothing global: two runs in one process have two).
#[derive(Debug)]
pub struct InFlight {
    cap_bytes: usize,
    state: Mutex<State>,
    freed: Condvar,
}

#[derive(Debug)]
struct State {
    /// Bytes of the tickets out.
    used: usize,
    /// The largest `used` of the run.
    peak: usize,
    /// What the next pair is expected to hold: the last pair's decoded size.
    per_pair: usize,
    /// Nobody waits any more (see [`Closer`]).
    closed: bool,
}

/// Closes the budget when dropped: held by a stage whose end may leave tickets where
/// they are never given back.
#[derive(Debug)]
pub struct Closer(Arc<InFlight>);

impl Drop for Closer {
    fn drop(&mut self) {
        self.0.lock().closed = true;
        self.0.freed.notify_all();
    }
}

/// One pair's share of the budget, given back when dropped.
#[derive(Debug)]
pub struct Ticket {
    bytes: usize,
    budget: Arc<InFlight>,
}

impl InFlight {
    /// A budget of `cap_bytes`, expecting pairs of `first_pair_bytes` until one is decoded.
    pub fn new(cap_bytes: usize, first_pair_bytes: usize) -> Arc<Self> {
        Arc::new(Self {
            cap_bytes,
            state: Mutex::new(State {
                used: 0,
                peak: 0,
                per_pair: first_pair_bytes,
                closed: false,
            }),
            freed: Condvar::new(),
        })
    }

    /// The bytes two decoded images of `(width, height)` hold.
    pub fn pair_bytes((width, height): (u32, u32)) -> usize {
        // Saturating: a bag's size comes from its first image's header, which may claim
        // u32::MAX × u32::MAX (that pair then runs alone, and its images are refused).
        (width as usize).saturating_mul(height as usize).saturating_mul(6)
    }

    /// Waits until a pair of the expected size fits (or nothing is out), and takes it.
    pub fn admit(self: &Arc<Self>) -> Ticket {
        let mut s = self.lock();
        while !s.closed && s.used > 0 && s.used.saturating_add(s.per_pair) > self.cap_bytes {
            s = self.freed.wait(s).unwrap_or_else(PoisonError::into_inner);
        }
        let bytes = s.per_pair;
        s.used += bytes;
        s.peak = s.peak.max(s.used);
        Ticket {
            bytes,
            budget: Arc::clone(self),
        }
    }

    /// A guard that closes the budget when it is dropped: from then on, [`Self::admit`]
    /// does not wait.
    pub fn closer(self: &Arc<Self>) -> Closer {
        Closer(Arc::clone(self))
    }

    /// The largest number of bytes out at once over the run.
    pub fn peak_bytes(&self) -> usize {
        self.lock().peak
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // The state is two counters, consistent after every statement: a panic elsewhere
        // while holding the lock cannot leave it half-changed.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Ticket {
    /// The pair is decoded: it holds `bytes` (0 when it failed), and the next pair is
    /// expected to hold as much when it decoded.
    pub fn settle(&mut self, bytes: usize) {
        let mut s = self.budget.lock();
        s.used = s.used - self.bytes + bytes;
        s.peak = s.peak.max(s.used);
        if bytes > 0 {
            s.per_pair = bytes;
        }
        self.bytes = bytes;
        drop(s);
        self.budget.freed.notify_all();
    }
}

impl Drop for Ticket {
    fn drop(&mut self) {
        let mut s = self.budget.lock();
        s.used -= self.bytes;
        drop(s);
        self.budget.freed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_pair_size_of_a_huge_claimed_image_saturates() {
        // Found by the `ros2_bag` fuzz target (tests/fuzz_corpus/ros2_bag/777-1818/): a
        // raw image whose header claims a huge size made this multiplication overflow
        // (a panic in the pipeline).
        assert_eq!(super::InFlight::pair_bytes((u32::MAX, u32::MAX)), usize::MAX);
        assert_eq!(super::InFlight::pair_bytes((640, 480)), 2 * 3 * 640 * 480);
    }

    use super::*;
    use std::time::Duration;

    #[test]
    fn a_pair_waits_until_the_ones_out_are_given_back() {
        let budget = InFlight::new(250, 100);
        let (a, b) = (budget.admit(), budget.admit());
        assert_eq!(budget.peak_bytes(), 200);
        let (tx, rx) = crossbeam_channel::bounded(1);
        let waiter = {
            let budget = Arc::clone(&budget);
            std::thread::spawn(move || {
                let t = budget.admit();
                let _ = tx.send(());
                t
            })
        };
        // A third pair of 100 would make 300 > 250: it must wait.
        assert!(rx.recv_timeout(Duration::from_millis(200)).is_err());
        drop(a);
        assert!(
            rx.recv_timeout(Duration::from_secs(10)).is_ok(),
            "admitted once one is back"
        );
        let c = waiter.join().expect("waiter");
        assert_eq!(budget.peak_bytes(), 200);
        drop((b, c));
        assert_eq!(budget.lock().used, 0);
    }

    #[test]
    fn once_closed_nobody_waits() {
        let budget = InFlight::new(100, 100);
        let held = budget.admit();
        let waiter = {
            let budget = Arc::clone(&budget);
            std::thread::spawn(move || budget.admit())
        };
        std::thread::sleep(Duration::from_millis(50));
        drop(budget.closer());
        let (tx, rx) = crossbeam_channel::bounded(1);
        std::thread::spawn(move || {
            let _ = tx.send(waiter.join().is_ok());
        });
        assert_eq!(
            rx.recv_timeout(Duration::from_secs(10)),
            Ok(true),
            "the waiter is let go"
        );
        let _later = budget.admit(); // and the next one does not wait either
        drop(held);
    }

    #[test]
    fn one_pair_is_always_let_in_and_settling_sets_the_next_estimate() {
        let budget = InFlight::new(10, 1_000);
        let mut t = budget.admit(); // larger than the budget, but nothing is out
        t.settle(40);
        assert_eq!(budget.lock().used, 40);
        assert_eq!(budget.lock().per_pair, 40);
        t.settle(0); // a pair that failed to decode holds nothing, and keeps the estimate
        let s = budget.lock();
        assert_eq!((s.used, s.per_pair), (0, 40));
        drop((s, t));
        assert_eq!(budget.peak_bytes(), 1_000);
    }
}
