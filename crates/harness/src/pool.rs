//! The one worker pool of the harness: `touchdown campaign`, `touchdown faults` and the
//! wheel's `campaign()` run their episodes through it.
//!
//! Jobs `0..jobs` are taken in order by `workers` threads; their results come back to the
//! caller's thread in job order (a result waits for the ones before it, at most
//! `reorder_window` jobs ahead), so that a table is written in seed order as it grows, in
//! memory that does not grow with the number of jobs. A job that panics is that job's
//! failure, not a pool that waits forever. The stop token stops the workers taking jobs; a
//! job itself watches the same token (an episode stops at its next frame).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use flight::StopToken;

/// How the pool runs.
#[derive(Debug, Clone, Copy)]
pub struct PoolOptions {
    pub workers: usize,
    pub jobs: usize,
    /// How far a worker may run ahead of the oldest result not yet handed on, jobs.
    pub reorder_window: usize,
    /// After a stop, stop waiting for running jobs this much later: their threads are left
    /// to end at their next check, and the caller goes on (None: wait for every job).
    pub abandon_after: Option<Duration>,
}

/// What became of one job.
#[derive(Debug)]
pub enum Outcome<T> {
    Done(T),
    /// The job panicked: the panic's message.
    Panicked(String),
}

/// How the pool ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolEnd {
    /// Jobs taken by a worker.
    pub started: usize,
    /// Jobs whose outcome was handed on.
    pub finished: usize,
    /// Every worker finished (false: some were abandoned after a stop).
    pub all_reported: bool,
}

/// How often the caller's `tick` runs while it waits for results.
const TICK: Duration = Duration::from_millis(100);

/// Runs `job(i)` for every `i` in `0..jobs` and hands each outcome to `on_result` on the
/// calling thread, in job order. `tick` runs there about every 100 ms (a progress line, a
/// check for Python's Ctrl-C that sets `stop`). Returns when every job is done, or after a
/// stop once the running jobs have finished (or been abandoned, see
/// [`PoolOptions::abandon_after`]); results still held after a gap go out in order.
pub fn run<T, J>(
    options: PoolOptions,
    stop: &StopToken,
    job: J,
    mut on_result: impl FnMut(usize, Outcome<T>),
    mut tick: impl FnMut(),
) -> std::io::Result<PoolEnd>
where
    T: Send + 'static,
    J: Fn(usize) -> T + Send + Sync + 'static,
{
    let job = Arc::new(job);
    let next = Arc::new(AtomicUsize::new(0));
    let handed_on = Arc::new(AtomicUsize::new(0));
    let started = Arc::new(AtomicUsize::new(0));
    let (tx, rx) = mpsc::channel::<(usize, Outcome<T>)>();
    let mut threads = Vec::new();
    for w in 0..options.workers.clamp(1, options.jobs.max(1)) {
        let worker = Worker {
            job: Arc::clone(&job),
            next: Arc::clone(&next),
            handed_on: Arc::clone(&handed_on),
            started: Arc::clone(&started),
            stop: stop.clone(),
            options,
        };
        let tx = tx.clone();
        threads.push(
            std::thread::Builder::new()
                .name(format!("pool-{w}"))
                .spawn(move || worker.work(&tx))?,
        );
    }
    // The workers hold the only senders: the channel closes when the last one is done.
    drop(tx);

    let mut pending: BTreeMap<usize, Outcome<T>> = BTreeMap::new();
    let mut written = 0usize;
    let mut finished = 0usize;
    let mut stopping_since: Option<Instant> = None;
    let all_reported = loop {
        match rx.recv_timeout(TICK) {
            Ok((i, outcome)) => {
                pending.insert(i, outcome);
                while let Some(outcome) = pending.remove(&written) {
                    on_result(written, outcome);
                    written += 1;
                    finished += 1;
                }
                handed_on.store(written, Ordering::Release);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break true,
        }
        tick();
        if stop.is_stopped() && stopping_since.is_none() {
            stopping_since = Some(Instant::now());
        }
        if let (Some(since), Some(after)) = (stopping_since, options.abandon_after)
            && since.elapsed() >= after
        {
            break false;
        }
    };
    // Results after a gap (a job abandoned mid-way) still go out, in order.
    for (i, outcome) in std::mem::take(&mut pending) {
        on_result(i, outcome);
        finished += 1;
    }
    if all_reported {
        for t in threads {
            if t.join().is_err() {
                tracing::error!("a pool worker panicked outside its job");
            }
        }
    }
    Ok(PoolEnd {
        started: started.load(Ordering::Relaxed),
        finished,
        all_reported,
    })
}

/// A panic's message.
pub(crate) fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "unknown panic".into())
}

struct Worker<J> {
    job: Arc<J>,
    next: Arc<AtomicUsize>,
    handed_on: Arc<AtomicUsize>,
    started: Arc<AtomicUsize>,
    stop: StopToken,
    options: PoolOptions,
}

impl<J> Worker<J> {
    /// Takes the next job until there are none or the pool is stopped.
    fn work<T>(&self, tx: &mpsc::Sender<(usize, Outcome<T>)>)
    where
        J: Fn(usize) -> T,
    {
        loop {
            if self.stop.is_stopped() {
                return;
            }
            let jobs = self.options.jobs;
            let Ok(i) = self
                .next
                .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                    (n < jobs).then_some(n + 1)
                })
            else {
                return;
            };
            // Keep the reorder buffer bounded: wait while this job is too far ahead.
            while i
                >= self
                    .handed_on
                    .load(Ordering::Acquire)
                    .saturating_add(self.options.reorder_window.max(1))
            {
                if self.stop.is_stopped() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            self.started.fetch_add(1, Ordering::Relaxed);
            let outcome =
                match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (self.job)(i))) {
                    Ok(t) => Outcome::Done(t),
                    Err(panic) => Outcome::Panicked(panic_text(panic.as_ref())),
                };
            if tx.send((i, outcome)).is_err() {
                // The caller has stopped listening (it was stopped and went on without us).
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn options(workers: usize, jobs: usize) -> PoolOptions {
        PoolOptions {
            workers,
            jobs,
            reorder_window: 4,
            abandon_after: None,
        }
    }

    #[test]
    fn results_come_in_job_order_and_a_panic_is_one_job() {
        let mut seen = Vec::new();
        let end = run(
            options(3, 20),
            &StopToken::new(),
            |i| {
                // Later jobs finish first, so that order has to be restored.
                std::thread::sleep(Duration::from_millis(((20 - i) % 5) as u64));
                assert!(i != 7, "job 7 fails");
                i * 10
            },
            |i, o| seen.push((i, matches!(o, Outcome::Done(v) if v == i * 10))),
            || {},
        )
        .unwrap();
        assert_eq!(end.finished, 20);
        assert!(end.all_reported);
        let order: Vec<usize> = seen.iter().map(|s| s.0).collect();
        assert_eq!(order, (0..20).collect::<Vec<_>>());
        assert!(seen.iter().all(|(i, ok)| *ok == (*i != 7)));
    }

    #[test]
    fn a_stop_takes_no_more_jobs() {
        let stop = StopToken::new();
        let stopper = stop.clone();
        let end = run(
            options(2, 1000),
            &stop,
            move |i| {
                if i == 3 {
                    stopper.stop();
                }
                std::thread::sleep(Duration::from_millis(2));
            },
            |_, _| {},
            || {},
        )
        .unwrap();
        assert!(end.started < 1000, "{end:?}");
        assert_eq!(end.started, end.finished);
    }
}
