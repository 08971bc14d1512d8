//! Inversion lanes: one single-thread rayon pool per core, lent to inversion calls. A lane's
//! steps stay on its own thread, so shapes inverted side by side never wait on each other's
//! work, as they do when they share rayon's pool: a shape waiting inside a parallel step can
//! pick up another shape, whole, and stall until that one ends (one process then kept two
//! cores 80% busy with inversion jobs where it now keeps them 95% busy: docs/benchmarks.md).

use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

/// The lanes of one model, shared by every caller.
pub(super) struct InversionLanes {
    idle: Mutex<Vec<rayon::ThreadPool>>,
    freed: Condvar,
}

impl InversionLanes {
    /// `count` lanes (at least one).
    pub(super) fn new(count: usize) -> Self {
        let pools = (0..count.max(1))
            .map(|i| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .thread_name(move |_| format!("inversion-{i}"))
                    .build()
                    .expect("starting an inversion lane's thread")
            })
            .collect();
        Self {
            idle: Mutex::new(pools),
            freed: Condvar::new(),
        }
    }

    /// Takes up to `want` idle lanes, waiting until at least one is idle; `None` once
    /// `stop()` turns true while waiting.
    pub(super) fn take(
        &self,
        want: usize,
        stop: impl Fn() -> bool,
    ) -> Option<Vec<rayon::ThreadPool>> {
        let mut idle = self.lock();
        loop {
            if stop() {
                return None;
            }
            if !idle.is_empty() {
                let keep = idle.len().saturating_sub(want.max(1));
                return Some(idle.split_off(keep));
            }
            idle = self
                .freed
                .wait_timeout(idle, Duration::from_millis(20))
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Hands a lane back.
    pub(super) fn give(&self, lane: rayon::ThreadPool) {
        self.lock().push(lane);
        self.freed.notify_one();
    }

    /// Lanes not lent now.
    pub(super) fn idle(&self) -> usize {
        self.lock().len()
    }

    fn lock(&self) -> MutexGuard<'_, Vec<rayon::ThreadPool>> {
        self.idle.lock().unwrap_or_else(|e| e.into_inner())
    }
}
