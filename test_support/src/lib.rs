//! Helpers for urcem's tests (a dev-dependency of the crates whose tests use them, never of a library).
//!
//! Tests wait on the condition they need, with a deadline, never with a fixed sleep: [`wait_until`] and
//! [`wait_for`] poll a condition and fail the test with what was awaited when the deadline passes. [`alloc`] is
//! the counting global allocator of the allocation-free tests, [`rng`] the tests' deterministic noise, and [`repo`]
//! and [`venv_python`] find the repository and its Python environment.
//!
//! With the feature `harness`, the pieces the tests against urcem-sim share with the CLI's benches (`urcem bench
//! servo`, `urcem bench faults`; the CLI is the one non-test user, a binary): a urcem-sim child process
//! (`sim::Sim`), the servo config those runs use, and a planner stand-in publishing segments
//! (`segments::SegmentSource`). With `frames` (part of `harness`), synthetic frames for the tests of their
//! consumers (`truth::frame`). The production libraries carry none of it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub mod alloc;
pub mod rng;

#[cfg(feature = "harness")]
pub mod segments;
#[cfg(feature = "harness")]
pub mod sim;
#[cfg(feature = "frames")]
pub mod truth;

/// Why a harness piece ([`sim::Sim`], [`segments::SegmentSource`]) could not start.
#[cfg(feature = "harness")]
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HarnessError {
    /// The urcem-sim binary could not be started.
    #[error("starting {bin}: {source}")]
    Spawn {
        /// The binary.
        bin: std::path::PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// urcem-sim exited before it listened.
    #[error("urcem-sim exited at start: {0}")]
    SimExited(std::process::ExitStatus),
    /// urcem-sim did not listen in time.
    #[error("urcem-sim did not open {0} within 10 s")]
    SimTimeout(std::net::SocketAddr),
    /// Shared memory.
    #[error(transparent)]
    Ipc(#[from] shm_types::ipc::IpcError),
    /// A thread could not be started.
    #[error("starting a thread: {0}")]
    Thread(std::io::Error),
    /// The planner stand-in's thread died while starting.
    #[error("the segment source died while starting")]
    SourceDied,
}

/// The repository's root (fixtures, configs and scenes are found from here).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("test_support lives inside the repository")
        .to_path_buf()
}

/// `target/<profile>/` of the running test executable (`target/<profile>/deps/<test>`): where cargo put the
/// workspace binaries of the same profile.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    exe.parent()
        .and_then(|d| d.parent())
        .expect("a test executable lives in target/<profile>/deps")
        .to_path_buf()
}

/// `<repo>/.venv/bin/python`; fails the test with the instruction to make it when it is missing.
#[track_caller]
pub fn venv_python() -> PathBuf {
    let py = repo().join(".venv/bin/python");
    assert!(
        py.is_file(),
        "{} is missing: run scripts/setup-venv.sh (it makes .venv with the test requirements of \
         scripts/requirements-test.txt: ur-rtde, mcap)",
        py.display()
    );
    py
}

/// How often [`wait_until`] and [`wait_for`] poll their condition.
pub const POLL: Duration = Duration::from_millis(2);

/// Polls `cond` every [`POLL`] until it holds; panics naming `what` if it does not within `timeout`.
///
/// The condition is evaluated once more at the deadline, so a condition that became true during the last poll
/// interval is not reported as a timeout.
#[track_caller]
pub fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    wait_for(what, timeout, || cond().then_some(()));
}

/// Polls `f` every [`POLL`] until it returns `Some`, and returns that value; panics naming `what` if it does not
/// within `timeout`.
#[track_caller]
pub fn wait_for<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        let last_chance = Instant::now() >= deadline;
        if let Some(v) = f() {
            return v;
        }
        assert!(
            !last_chance,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(POLL.min(deadline.saturating_duration_since(Instant::now())));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wait_for_returns_the_value_once_the_condition_holds() {
        let mut n = 0;
        let got = wait_for("three polls", Duration::from_secs(5), || {
            n += 1;
            (n == 3).then_some(n)
        });
        assert_eq!(got, 3);
    }

    #[test]
    #[should_panic(expected = "timed out after 20ms waiting for never")]
    fn wait_until_panics_naming_what_it_waited_for() {
        wait_until("never", Duration::from_millis(20), || false);
    }

    #[test]
    fn the_condition_is_checked_at_the_deadline() {
        let t0 = Instant::now();
        let timeout = Duration::from_millis(10);
        // True only from the deadline on: seen by the last evaluation, not reported as a timeout.
        wait_until("the deadline", timeout, || t0.elapsed() >= timeout);
    }
}
