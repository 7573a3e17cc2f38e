//! Starting and stopping the demo's processes: urcem-sim, urcem-mocap, urcem-servo, urcem-planner, the recorder.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

/// A child process of the demo, with its log file.
#[derive(Debug)]
pub struct Proc {
    /// Short name for logs.
    pub name: &'static str,
    child: Child,
    /// Where its stderr goes.
    pub log: PathBuf,
}

impl Proc {
    /// Its process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Whether it has exited, and how.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// SIGTERM, then SIGKILL after `grace`.
    pub fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        if let Some(s) = self.exited() {
            return Some(s);
        }
        signal(self.child.id(), libc::SIGTERM);
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Some(s) = self.exited() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        tracing::warn!(
            process = self.name,
            "did not stop on SIGTERM within {grace:?}; killing it"
        );
        let _ = self.child.kill();
        self.child.wait().ok()
    }

    /// SIGKILL now (fault-injection in tests and demos).
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Sends `sig` to `pid`.
pub fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) with a pid we spawned and a valid signal number has no memory-safety preconditions.
    unsafe {
        libc::kill(pid as i32, sig);
    }
}

/// Where the urcem binaries are: next to this executable (cargo puts every workspace binary in one folder).
pub fn bin_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the urcem binary")?;
    Ok(exe
        .parent()
        .context("the urcem binary has no parent folder")?
        .to_path_buf())
}

/// Path of binary `name`, with a clear error when it was not built.
pub fn binary(name: &str) -> anyhow::Result<PathBuf> {
    let p = bin_dir()?.join(name);
    if !p.is_file() {
        bail!(
            "{} not found: build every binary first (`cargo build --release --workspace --bins`, or run \
             `scripts/demo`)",
            p.display()
        );
    }
    Ok(p)
}

/// The log file of start number `start` (1 = the first) of process `name`: `<name>.log`, then `<name>.2.log`, ...
pub fn log_path(log_dir: &Path, name: &str, start: u32) -> PathBuf {
    if start <= 1 {
        log_dir.join(format!("{name}.log"))
    } else {
        log_dir.join(format!("{name}.{start}.log"))
    }
}

/// Removes the logs of later starts of `names` left in `log_dir` by an earlier run (`<name>.<k>.log`, k ≥ 2), so
/// the folder holds this run's logs only.
pub fn remove_restart_logs(log_dir: &Path, names: &[&str]) {
    let Ok(entries) = std::fs::read_dir(log_dir) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(f) = file.to_str() else { continue };
        let stale = names.iter().any(|n| {
            f.strip_prefix(n)
                .and_then(|r| r.strip_prefix('.'))
                .and_then(|r| r.strip_suffix(".log"))
                .is_some_and(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()))
        });
        if stale {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Starts `bin args...` with stderr (and stdout) into `log_dir/<name>.log`.
pub fn spawn(
    name: &'static str,
    bin: &Path,
    args: &[String],
    log_dir: &Path,
) -> anyhow::Result<Proc> {
    spawn_nth(name, bin, args, log_dir, 1)
}

/// Start number `start` of process `name`: its log is [`log_path`], so a restart never overwrites the log of an
/// earlier start. The child gets SIGTERM if the demo dies (`PR_SET_PDEATHSIG`; every urcem process stops cleanly on
/// SIGTERM, the servo braking the arm first), so a killed `urcem demo` leaves no process behind.
pub fn spawn_nth(
    name: &'static str,
    bin: &Path,
    args: &[String],
    log_dir: &Path,
    start: u32,
) -> anyhow::Result<Proc> {
    spawn_with_env(name, bin, args, log_dir, start, &[])
}

/// Start process `name` and wait until it says it is ready (`READY=1` over `sd_notify(3)`, as systemd would see
/// it: a `NOTIFY_SOCKET` of our own, abstract, for this child only), at most `timeout`. The recorder sends it once
/// it has subscribed to every topic, so what follows is recorded from its first frame.
pub fn spawn_ready(
    name: &'static str,
    bin: &Path,
    args: &[String],
    log_dir: &Path,
    timeout: Duration,
) -> anyhow::Result<Proc> {
    use std::os::linux::net::SocketAddrExt;
    let sock_name = format!("urcem-demo-{}-{name}", std::process::id());
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(sock_name.as_bytes())?;
    let sock = std::os::unix::net::UnixDatagram::bind_addr(&addr)
        .with_context(|| format!("binding the notify socket @{sock_name}"))?;
    sock.set_read_timeout(Some(Duration::from_millis(50)))?;
    let env = [("NOTIFY_SOCKET", format!("@{sock_name}"))];
    let mut proc = spawn_with_env(name, bin, args, log_dir, 1, &env)?;
    let deadline = Instant::now() + timeout;
    let mut buf = [0u8; 512];
    while Instant::now() < deadline {
        if let Ok(n) = sock.recv(&mut buf)
            && String::from_utf8_lossy(&buf[..n])
                .lines()
                .any(|l| l == "READY=1")
        {
            return Ok(proc);
        }
        if let Some(s) = proc.exited() {
            bail!(
                "{name} exited ({s}) before it was ready; see {}",
                proc.log.display()
            );
        }
    }
    bail!(
        "{name} was not ready within {timeout:?}; see {}",
        proc.log.display()
    )
}

fn spawn_with_env(
    name: &'static str,
    bin: &Path,
    args: &[String],
    log_dir: &Path,
    start: u32,
    env: &[(&str, String)],
) -> anyhow::Result<Proc> {
    spawn_full(name, bin, args, log_dir, start, env, 0)
}

/// Start number `start` of process `name` at nice value `nice` (0: inherited), set in the child before exec so every
/// thread it makes inherits it (a negative value needs root or CAP_SYS_NICE: see [`Realtime::probe`]).
pub fn spawn_niced(
    name: &'static str,
    bin: &Path,
    args: &[String],
    log_dir: &Path,
    start: u32,
    nice: i32,
) -> anyhow::Result<Proc> {
    spawn_full(name, bin, args, log_dir, start, &[], nice)
}

fn spawn_full(
    name: &'static str,
    bin: &Path,
    args: &[String],
    log_dir: &Path,
    start: u32,
    env: &[(&str, String)],
    nice: i32,
) -> anyhow::Result<Proc> {
    let log = log_path(log_dir, name, start);
    let file =
        std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
    let out = file.try_clone()?;
    let mut cmd = Command::new(bin);
    shm_types::signals::die_with_parent(&mut cmd, libc::SIGTERM);
    if nice != 0 {
        use std::os::unix::process::CommandExt;
        // SAFETY: runs in the forked child before exec; setpriority(2) is an async-signal-safe system call and the
        // error is built from the raw errno without allocating.
        unsafe {
            cmd.pre_exec(move || {
                if libc::setpriority(libc::PRIO_PROCESS, 0, nice) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    let child = cmd
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(file)
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
        )
        .envs(env.iter().map(|(k, v)| (k, v)))
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    tracing::debug!(process = name, pid = child.id(), "started");
    Ok(Proc { name, child, log })
}

/// Waits until `addr` accepts TCP connections (a server of the sim is up).
pub fn wait_for_port(
    addr: std::net::SocketAddr,
    timeout: Duration,
    proc: &mut Proc,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(100)).is_ok() {
            return Ok(());
        }
        if let Some(s) = proc.exited() {
            bail!(
                "{} exited ({s}) before it listened on {addr}; see {}",
                proc.name,
                proc.log.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    bail!(
        "{} did not listen on {addr} within {timeout:?}; see {}",
        proc.name,
        proc.log.display()
    )
}

/// Whether this process may give the stack real-time scheduling (root, or CAP_SYS_NICE, or an RLIMIT_RTPRIO that
/// covers the servo's priority), and what the stack then uses: the servo's loop thread SCHED_FIFO at
/// [`Realtime::SERVO_FIFO`] (config/servo.toml's value), the planner and urcem-sim at nice [`Realtime::NICE`], so
/// that busy neighbours do not delay the 125 Hz loop or the plans it follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Realtime {
    /// SCHED_FIFO priority of the servo's loop thread (0: the default scheduler).
    pub servo_fifo: i32,
    /// Nice value of the planner and urcem-sim (0: inherited).
    pub nice: i32,
    /// Why not, when it is off.
    pub why_not: Option<&'static str>,
}

impl Realtime {
    /// The servo's SCHED_FIFO priority when permitted.
    pub const SERVO_FIFO: i32 = 80;
    /// The planner's and urcem-sim's nice value when permitted.
    pub const NICE: i32 = -5;

    /// Off on request.
    pub fn off(why: &'static str) -> Self {
        Self {
            servo_fifo: 0,
            nice: 0,
            why_not: Some(why),
        }
    }

    /// What this process may do.
    pub fn probe() -> Self {
        let cap_sys_nice = std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                let line = s.lines().find(|l| l.starts_with("CapEff:"))?;
                u64::from_str_radix(line["CapEff:".len()..].trim(), 16).ok()
            })
            .is_some_and(|caps| caps & (1 << 23) != 0);
        let rlimit = |res| {
            let mut r = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            // SAFETY: getrlimit(2) writes the struct we pass.
            (unsafe { libc::getrlimit(res, &mut r) } == 0).then_some(r.rlim_cur)
        };
        if cap_sys_nice {
            return Self {
                servo_fifo: Self::SERVO_FIFO,
                nice: Self::NICE,
                why_not: None,
            };
        }
        let rtprio = rlimit(libc::RLIMIT_RTPRIO).unwrap_or(0);
        // RLIMIT_NICE: the lowest nice allowed is 20 - rlim_cur.
        let nice_floor = 20 - rlimit(libc::RLIMIT_NICE).unwrap_or(0).min(40) as i32;
        if rtprio >= Self::SERVO_FIFO as u64 {
            return Self {
                servo_fifo: Self::SERVO_FIFO,
                nice: if nice_floor <= Self::NICE {
                    Self::NICE
                } else {
                    0
                },
                why_not: None,
            };
        }
        Self::off("not permitted (needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of 80)")
    }

    /// One line for people.
    pub fn describe(&self) -> String {
        match self.why_not {
            Some(why) => format!(
                "real-time scheduling off: {why}; the servo and the planner share the default scheduler with everything else"
            ),
            None => format!(
                "real-time scheduling: servo loop SCHED_FIFO {}, planner and urcem-sim nice {}",
                self.servo_fifo, self.nice
            ),
        }
    }
}
