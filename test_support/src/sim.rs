//! A urcem-sim child process for the tests against it and the CLI's benches (`urcem bench servo`, `urcem bench
//! faults`): started on its own loopback address, killed on drop.

use std::net::{IpAddr, SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

use crate::HarnessError;

/// A urcem-sim child process on one loopback address. Killed on drop.
#[derive(Debug)]
pub struct Sim {
    child: Child,
    /// Address every server of the sim is bound to.
    pub ip: IpAddr,
}

/// Where the urcem-sim binary is: `$URCEM_SIM`, else next to the running executable (`target/<profile>/` or its
/// parent for test and example binaries in deps/ or examples/).
pub fn find_sim() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("URCEM_SIM") {
        return Some(PathBuf::from(p));
    }
    let exe = std::env::current_exe().ok()?;
    let mut dir = exe.parent()?;
    for _ in 0..2 {
        let cand = dir.join("urcem-sim");
        if cand.is_file() {
            return Some(cand);
        }
        dir = dir.parent()?;
    }
    None
}

impl Sim {
    /// Starts `bin` bound to `ip` with the arm RUNNING (at the sim's default pose), plus `extra` arguments, and
    /// waits until its RTDE port accepts.
    pub fn start(bin: &Path, ip: IpAddr, extra: &[&str]) -> Result<Self, HarnessError> {
        let mut cmd = Process::new(bin);
        // A bench or test that dies takes its urcem-sim with it (SIGTERM: the sim stops cleanly).
        shm_types::signals::die_with_parent(&mut cmd, libc::SIGTERM);
        let child = cmd
            .args(["--bind", &ip.to_string(), "--start-running"])
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|source| HarnessError::Spawn {
                bin: bin.to_path_buf(),
                source,
            })?;
        let mut sim = Sim { child, ip };
        let addr = SocketAddr::new(ip, 30004);
        let t0 = Instant::now();
        loop {
            if TcpStream::connect_timeout(&addr, Duration::from_millis(100)).is_ok() {
                return Ok(sim);
            }
            if let Ok(Some(status)) = sim.child.try_wait() {
                return Err(HarnessError::SimExited(status));
            }
            if t0.elapsed() > Duration::from_secs(10) {
                return Err(HarnessError::SimTimeout(addr));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Kills the process at once (a dropped connection, from the servo's point of view).
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The servo config (TOML) of the servo bench and the servo's tests against urcem-sim, for a robot at `host`:
/// parse it with `rt_loop::config::ServoConfig::from_toml`.
pub fn servo_config_toml(host: &str, domain: &str, fifo: i32, cpu: Option<usize>) -> String {
    let cpu = cpu.map(|c| format!("cpu = {c}\n")).unwrap_or_default();
    format!(
        r#"
[robot]
host = "{host}"
register_base = 24
rtde_frequency_hz = 500.0
connect_timeout_ms = 1000
state_timeout_ms = 50
reconnect_interval_ms = 200
playing_timeout_ms = 3000

[servo]
rate_hz = 125.0

[limits]
v_max = [1.0, 1.0, 1.0, 1.2, 1.2, 1.2]
a_max = [2.0, 2.0, 2.0, 2.5, 2.5, 2.5]
j_max = [40.0, 40.0, 40.0, 60.0, 60.0, 60.0]
q_min = [-6.2, -6.2, -3.1, -6.2, -6.2, -6.2]
q_max = [6.2, 6.2, 3.1, 6.2, 6.2, 6.2]

[ipc]
domain = "{domain}"

[realtime]
fifo_priority = {fifo}
{cpu}"#
    )
}
