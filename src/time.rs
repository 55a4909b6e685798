//! Monotonic time as the core sees it.
//!
//! The core never reads a clock itself: every stage is handed a [`Timestamp`]
//! by its caller, and only the runtime edge owns a [`Clock`]. Live runs use
//! [`SystemClock`]; replay and tests use [`VirtualClock`], which makes runs
//! reproducible byte for byte.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Nanoseconds on a monotonic time line. The origin is the clock's epoch
/// (process start for [`SystemClock`], log start for a replay).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Timestamp(u64);

impl Timestamp {
    pub const ZERO: Timestamp = Timestamp(0);

    pub const fn from_nanos(ns: u64) -> Self {
        Timestamp(ns)
    }

    pub const fn from_millis(ms: u64) -> Self {
        Timestamp(ms * 1_000_000)
    }

    pub fn from_secs_f64(s: f64) -> Self {
        Timestamp((s.max(0.0) * 1e9) as u64)
    }

    pub const fn as_nanos(self) -> u64 {
        self.0
    }

    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// Time elapsed since `earlier`; zero when `earlier` is in the future.
    pub fn saturating_since(self, earlier: Timestamp) -> Duration {
        Duration::from_nanos(self.0.saturating_sub(earlier.0))
    }

    /// Absolute distance between two instants.
    pub fn abs_diff(self, other: Timestamp) -> Duration {
        Duration::from_nanos(self.0.abs_diff(other.0))
    }

    pub fn saturating_add(self, d: Duration) -> Timestamp {
        Timestamp(self.0.saturating_add(duration_nanos(d)))
    }
}

impl std::fmt::Display for Timestamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{:09}", self.0 / 1_000_000_000, self.0 % 1_000_000_000)
    }
}

/// A `Duration` in nanoseconds, saturating at `u64::MAX` (about 584 years).
pub fn duration_nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// A monotonic source of [`Timestamp`]s. Shared by all runtime threads.
pub trait Clock: Send + Sync {
    fn now(&self) -> Timestamp;

    /// Waits `d` on this clock's time line: the thread sleeps on the
    /// system clock; a virtual clock moves forward instead, so that a paced
    /// source on it runs at once and deterministically.
    fn sleep(&self, d: Duration) {
        std::thread::sleep(d);
    }
}

/// The process's monotonic clock (CLOCK_MONOTONIC through `Instant`), with
/// its epoch at construction.
#[derive(Debug)]
pub struct SystemClock {
    epoch: Instant,
}

impl SystemClock {
    pub fn new() -> Self {
        SystemClock { epoch: Instant::now() }
    }

    /// The `Instant` a timestamp of this clock corresponds to (for sleeping
    /// until an absolute deadline).
    pub fn instant_at(&self, t: Timestamp) -> Instant {
        self.epoch + Duration::from_nanos(t.as_nanos())
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Timestamp {
        Timestamp(duration_nanos(self.epoch.elapsed()))
    }
}

/// A clock that only moves when told to: replay sets it from log time, tests
/// step it by hand. Cloning shares the same time line. It never goes back.
#[derive(Clone, Debug, Default)]
pub struct VirtualClock {
    now_ns: Arc<AtomicU64>,
}

impl VirtualClock {
    pub fn new(start: Timestamp) -> Self {
        VirtualClock { now_ns: Arc::new(AtomicU64::new(start.as_nanos())) }
    }

    /// Moves the clock forward to `t`; an earlier `t` is ignored so that the
    /// time line stays monotonic.
    pub fn advance_to(&self, t: Timestamp) {
        self.now_ns.fetch_max(t.as_nanos(), Ordering::AcqRel);
    }

    pub fn advance_by(&self, d: Duration) {
        self.now_ns.fetch_add(duration_nanos(d), Ordering::AcqRel);
    }
}

impl Clock for VirtualClock {
    fn now(&self) -> Timestamp {
        Timestamp(self.now_ns.load(Ordering::Acquire))
    }

    fn sleep(&self, d: Duration) {
        self.advance_by(d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_clock_never_goes_back() {
        let c = VirtualClock::new(Timestamp::from_millis(10));
        c.advance_to(Timestamp::from_millis(5));
        assert_eq!(c.now(), Timestamp::from_millis(10));
        c.advance_by(Duration::from_millis(3));
        assert_eq!(c.now(), Timestamp::from_millis(13));
        let shared = c.clone();
        shared.advance_to(Timestamp::from_millis(20));
        assert_eq!(c.now(), Timestamp::from_millis(20));
    }

    #[test]
    fn system_clock_is_monotonic() {
        let c = SystemClock::new();
        let a = c.now();
        let b = c.now();
        assert!(b >= a);
    }

    #[test]
    fn timestamp_arithmetic_saturates() {
        let a = Timestamp::from_millis(5);
        let b = Timestamp::from_millis(7);
        assert_eq!(a.saturating_since(b), Duration::ZERO);
        assert_eq!(b.saturating_since(a), Duration::from_millis(2));
        assert_eq!(a.abs_diff(b), Duration::from_millis(2));
        assert_eq!(format!("{}", Timestamp::from_nanos(1_500_000_000)), "1.500000000");
    }
}
