//! A persistent second thread for the right image of a pair: what the segment stage of a
//! closed loop (one pair in flight, the next one soon) runs the second half of its work on.
//!
//! A thread started per pair (`std::thread::scope`) costs more than it saves on a
//! segmentation of ~0.5 ms an image (measured: a pair took 1.15–1.29 ms on two such
//! threads against 0.95–1.05 ms on one), and a work-stealing pool's spinning workers
//! take the cores from the other stages on a 2-core machine. This worker blocks on its
//! channel between jobs.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, Sender};

type Job = Box<dyn FnOnce() + Send>;

/// One persistent worker thread that runs jobs handed to it, one at a time, in order.
/// Dropping it ends the thread (after the jobs already handed over).
#[derive(Debug)]
pub struct SideWorker {
    jobs: Option<Sender<Job>>,
    thread: Option<JoinHandle<()>>,
}

/// The result of a job handed to a [`SideWorker`], to wait for.
#[derive(Debug)]
pub struct Pending<T> {
    reply: Receiver<std::thread::Result<T>>,
}

impl SideWorker {
    /// Starts the worker thread, named `name`; `None` when the system cannot start a
    /// thread (the caller then does the work itself).
    pub fn start(name: &str) -> Option<Self> {
        let (tx, rx) = crossbeam_channel::unbounded::<Job>();
        let thread = std::thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || {
                for job in rx {
                    job();
                }
            })
            .ok()?;
        Some(Self {
            jobs: Some(tx),
            thread: Some(thread),
        })
    }

    /// Hands `job` to the worker. When the worker is gone (it cannot be, short of a
    /// failure of the thread itself) the job runs here, at once.
    pub fn submit<T: Send + 'static>(&self, job: impl FnOnce() -> T + Send + 'static) -> Pending<T> {
        let (reply_tx, reply) = crossbeam_channel::bounded(1);
        let wrapped: Job = Box::new(move || {
            // The receiver may be gone (its caller panicked): nothing to tell then.
            let _ = reply_tx.send(catch_unwind(AssertUnwindSafe(job)));
        });
        if let Some(Err(returned)) = self.jobs.as_ref().map(|jobs| jobs.send(wrapped)) {
            (returned.into_inner())();
        }
        Pending { reply }
    }
}

impl<T> Pending<T> {
    /// The job's result; a panic in the job is resumed here, as if the job had run on
    /// this thread.
    pub fn wait(self) -> T {
        match self.reply.recv() {
            Ok(Ok(value)) => value,
            Ok(Err(payload)) => resume_unwind(payload),
            // The worker dropped the job unrun: only when its thread died.
            Err(_) => panic!("the side worker thread ended before its job ran"),
        }
    }
}

impl Drop for SideWorker {
    fn drop(&mut self) {
        drop(self.jobs.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_jobs_in_order_and_returns_their_results() {
        let w = SideWorker::start("test-side").expect("a thread");
        let pending: Vec<_> = (0..10u64).map(|k| w.submit(move || (0..=k).sum::<u64>())).collect();
        let got: Vec<u64> = pending.into_iter().map(Pending::wait).collect();
        assert_eq!(got, vec![0, 1, 3, 6, 10, 15, 21, 28, 36, 45]);
    }

    #[test]
    fn a_panicking_job_panics_the_waiter_and_the_worker_goes_on() {
        let w = SideWorker::start("test-side").expect("a thread");
        let bad = w.submit(|| -> u32 { panic!("job fails") });
        let caught = catch_unwind(AssertUnwindSafe(|| bad.wait()));
        assert!(caught.is_err());
        assert_eq!(w.submit(|| 7).wait(), 7);
    }

    #[test]
    fn dropping_the_worker_ends_its_thread_after_the_pending_jobs() {
        let w = SideWorker::start("test-side").expect("a thread");
        let p = w.submit(|| {
            std::thread::sleep(std::time::Duration::from_millis(20));
            5
        });
        drop(w);
        assert_eq!(p.wait(), 5);
    }
}
