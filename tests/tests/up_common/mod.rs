//! Helpers of the `urcem up` e2e tests (`task_interface.rs`, `pick_place.rs`): the `urcem` binary, a running
//! `urcem up --sim` stopped on drop, `urcem task` against it, and a thread that takes a topic's frames off shared
//! memory (the truth runs at 500 Hz).
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use shm_types::ipc::Domain;
use test_support::{bin_dir, repo, wait_for, wait_until};

/// The `urcem` binary of this profile (urcem-sim beside it).
pub fn urcem() -> PathBuf {
    let p = bin_dir().join("urcem");
    assert!(
        p.is_file() && bin_dir().join("urcem-sim").is_file(),
        "the workspace binaries are not built in {}: run `cargo build --workspace --bins` with this profile",
        bin_dir().display()
    );
    p
}

/// A running `urcem up --sim`, stopped (SIGTERM) on drop.
pub struct Up {
    pub child: Child,
    pub domain: String,
    pub out: PathBuf,
}

impl Up {
    /// `urcem up --sim --scene SCENE --bind ADDR` in a domain and folder named after `name`; ready once the planner
    /// answers `urcem task status`.
    pub fn start(name: &str, scene: &str, addr: &str) -> Self {
        let domain = format!("up{name}{}", std::process::id());
        let out = std::env::temp_dir().join(format!("urcem-e2e-up-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let child = Command::new(urcem())
            .args(["up", "--sim", "--quiet", "--no-record", "--scene", scene])
            .args(["--bind", addr, "--domain", &domain, "--out"])
            .arg(&out)
            .current_dir(repo())
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("starting urcem up");
        let up = Up { child, domain, out };
        wait_until(
            "urcem up to answer `urcem task status`",
            Duration::from_secs(60),
            || up.task(&["status"]).status.success(),
        );
        up
    }

    /// `urcem task ARGS --domain D`.
    pub fn task(&self, args: &[&str]) -> Output {
        self.urcem_task(args, true)
    }

    /// `urcem task ARGS`, with `--domain D` when `domain` (the gripper commands have none).
    pub fn urcem_task(&self, args: &[&str], domain: bool) -> Output {
        let mut c = Command::new(urcem());
        c.arg("task").args(args);
        if domain {
            c.args(["--domain", &self.domain]);
        }
        c.current_dir(repo())
            .env("RUST_LOG", "warn")
            .output()
            .expect("running urcem task")
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        // SAFETY: kill(2) on the pid of our own child.
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if self.child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        eprintln!(
            "urcem up did not stop on SIGTERM; logs in {}",
            self.out.display()
        );
    }
}

/// The JSON object a command printed on stdout (the test fails naming stdout and stderr otherwise).
pub fn json_of(o: &Output) -> Value {
    let text = String::from_utf8_lossy(&o.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "urcem task printed no JSON ({e}): stdout {text} stderr {}",
            String::from_utf8_lossy(&o.stderr)
        )
    })
}

/// The frames of a topic, taken off shared memory by a thread.
pub struct Feed<F: shm_types::Frame> {
    frames: Arc<Mutex<Vec<F>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl<F: shm_types::Frame> Feed<F> {
    pub fn start(domain: &str) -> Self {
        let frames = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s, d) = (frames.clone(), stop.clone(), domain.to_string());
        let thread = std::thread::spawn(move || {
            let node = Domain::new(&d)
                .unwrap()
                .node(&format!("e2e-feed-{}", F::NAME))
                .unwrap();
            let mut sub = node
                .subscriber_with_buffer::<F>(shm_types::ipc::MAX_BUFFER)
                .unwrap();
            while !s.load(Ordering::Relaxed) {
                while let Ok(Some(x)) = sub.next_frame() {
                    f.lock().unwrap().push(x);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        });
        Self {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    /// The frames since the last call.
    pub fn take(&self) -> Vec<F> {
        std::mem::take(&mut *self.frames.lock().unwrap())
    }

    /// A frame that arrives after this call (within 5 s, else the test fails).
    pub fn fresh(&self) -> F {
        self.take();
        wait_for(
            &format!("a fresh {} frame", F::NAME),
            Duration::from_secs(5),
            || self.take().last().copied(),
        )
    }
}

impl<F: shm_types::Frame> Drop for Feed<F> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
