//! [`Budget`]: what one command or job may use, checked where the allocation or the loop is,
//! before it starts. One mechanism for every layer: extraction checks its grid, sampling its
//! point buffers, generation its count, a job's host its log; each refusal is a
//! [`LimitError`] that names the limit, what needed more, and the flag that raises it.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Refusals so far in this process, per [`Limit`] (in [`Limit::ALL`]'s order).
static REFUSALS: [AtomicU64; 5] = [const { AtomicU64::new(0) }; 5];

/// How many times each limit refused work in this process (for `GET /metrics`).
pub fn refusals() -> [(Limit, u64); 5] {
    Limit::ALL.map(|l| (l, REFUSALS[l as usize].load(Ordering::Relaxed)))
}

/// A flag that asks long calls (model calls, extraction, mesh preparation) to stop; clones
/// share the flag. Tokens are equal when they share it.
#[derive(Clone, Debug, Default)]
pub struct CancelToken(Arc<AtomicBool>);

impl CancelToken {
    /// A token that is not cancelled.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks every holder to stop.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether [`cancel`](Self::cancel) was called.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

impl PartialEq for CancelToken {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

/// The limits of one command or job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Budget {
    /// Most cells per axis of an extraction grid.
    pub max_resolution: u32,
    /// Most bytes of one grid or buffer, computed before it is allocated.
    pub max_memory: u64,
    /// Most shapes made by one call (generation, inversion).
    pub max_shapes: u64,
    /// Most bytes of log messages of one job attempt.
    pub max_log_bytes: u64,
    /// Most events (logs, progress, operations, artifacts) of one job attempt.
    pub max_events: u64,
}

impl Default for Budget {
    /// 512 cells per axis, 4 GiB per buffer, 1,000 shapes per call, 16 MiB of log and 100,000
    /// events per attempt.
    fn default() -> Self {
        Self {
            max_resolution: 512,
            max_memory: 4 << 30,
            max_shapes: 1000,
            max_log_bytes: 16 << 20,
            max_events: 100_000,
        }
    }
}

/// Which limit of a [`Budget`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    /// [`Budget::max_resolution`].
    Resolution,
    /// [`Budget::max_memory`].
    Memory,
    /// [`Budget::max_shapes`].
    Shapes,
    /// [`Budget::max_log_bytes`].
    LogBytes,
    /// [`Budget::max_events`].
    Events,
}

impl Limit {
    /// Every limit.
    pub const ALL: [Limit; 5] = [
        Self::Resolution,
        Self::Memory,
        Self::Shapes,
        Self::LogBytes,
        Self::Events,
    ];

    /// The command-line flag that raises it.
    pub fn flag(self) -> &'static str {
        match self {
            Self::Resolution => "--max-resolution",
            Self::Memory => "--max-memory-mb",
            Self::Shapes => "--max-shapes",
            Self::LogBytes => "--max-log-bytes",
            Self::Events => "--max-events",
        }
    }

    fn unit(self) -> &'static str {
        match self {
            Self::Resolution => "cells per axis",
            Self::Memory | Self::LogBytes => "bytes",
            Self::Shapes => "shapes",
            Self::Events => "events",
        }
    }

    /// The limit's name, as `GET /metrics` labels refusals.
    pub fn name(self) -> &'static str {
        match self {
            Self::Resolution => "resolution",
            Self::Memory => "memory",
            Self::Shapes => "shapes",
            Self::LogBytes => "log_bytes",
            Self::Events => "events",
        }
    }
}

/// Work refused because it would exceed a limit.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub struct LimitError {
    /// The limit.
    pub limit: Limit,
    /// What asked (`extraction grid`, `interior samples`, ...).
    pub what: String,
    /// What it needs.
    pub needs: u64,
    /// What the budget allows.
    pub allowed: u64,
}

impl fmt::Display for LimitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let unit = self.limit.unit();
        write!(
            f,
            "{} needs {} {unit}, above the {} limit of {} {unit} (raise it with {})",
            self.what,
            self.needs,
            self.limit.name().replace('_', " "),
            self.allowed,
            self.limit.flag()
        )
    }
}

impl Budget {
    /// The allowance for `limit`.
    pub fn allowed(&self, limit: Limit) -> u64 {
        match limit {
            Limit::Resolution => u64::from(self.max_resolution),
            Limit::Memory => self.max_memory,
            Limit::Shapes => self.max_shapes,
            Limit::LogBytes => self.max_log_bytes,
            Limit::Events => self.max_events,
        }
    }

    /// `Ok` when `needs` fits `limit`; else the error naming `what` and the flag.
    pub fn check(&self, limit: Limit, what: &str, needs: u64) -> Result<(), LimitError> {
        let allowed = self.allowed(limit);
        if needs <= allowed {
            Ok(())
        } else {
            REFUSALS[limit as usize].fetch_add(1, Ordering::Relaxed);
            Err(LimitError {
                limit,
                what: what.into(),
                needs,
                allowed,
            })
        }
    }

    /// Checks the bytes of `count` items of `item_bytes` each (saturating, so an absurd count
    /// is refused rather than wrapped).
    pub fn check_buffer(&self, what: &str, count: u64, item_bytes: u64) -> Result<(), LimitError> {
        self.check(Limit::Memory, what, count.saturating_mul(item_bytes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_name_the_limit_and_its_flag() {
        let b = Budget::default();
        assert!(b.check(Limit::Resolution, "extraction grid", 512).is_ok());
        let e = b
            .check(Limit::Resolution, "extraction grid", 32768)
            .unwrap_err();
        let text = e.to_string();
        assert!(text.contains("32768") && text.contains("512"), "{text}");
        assert!(text.contains("--max-resolution"), "{text}");
        let e = b
            .check_buffer("interior samples", 100_000_000_000, 12)
            .unwrap_err();
        assert_eq!(e.needs, 1_200_000_000_000);
        assert!(e.to_string().contains("--max-memory-mb"));
        assert!(b.check_buffer("x", u64::MAX, 16).is_err(), "no wrap-around");
    }
}
