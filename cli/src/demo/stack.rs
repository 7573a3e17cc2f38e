//! The demo's stack: writes the run's configs into its folder, starts urcem-sim, the recorder, urcem-mocap,
//! urcem-servo and urcem-planner (in that order, each ready before what depends on it), owns their processes, and
//! stops them in an order that keeps the arm safe.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use sim_backend::world::Scene;

use super::procs::{self, Proc, binary, spawn, spawn_niced, spawn_ready, wait_for_port};
use super::scenario::Scenario;

/// Rollout threads of the demo's urcem-planner (the machine's two cores).
pub const PLANNER_THREADS: usize = 2;

/// urcem-sim's NatNet port (on the run's loopback address).
const NATNET_PORT: u16 = 1510;

/// Every process of a stack, in start order.
const NAMES: [&str; 5] = [
    "urcem-sim",
    "recorder",
    "urcem-mocap",
    "urcem-servo",
    "urcem-planner",
];

/// What a stack is started with.
#[derive(Debug, Clone)]
pub struct Launch<'a> {
    /// The run's rules (which processes, the scene file).
    pub scenario: &'a Scenario,
    /// The scene.
    pub scene: &'a Scene,
    /// The run's folder: configs, logs, the recording, the planner's state.
    pub out: &'a Path,
    /// The iceoryx2 domain of the run.
    pub domain: &'a str,
    /// The loopback address of the run (urcem-sim's RTDE, dashboard and NatNet ports).
    pub addr: Ipv4Addr,
    /// Planner and simulator seed.
    pub seed: u64,
    /// Record the run to `run.mcap`.
    pub record: bool,
    /// Fault injection: start urcem-sim without `--domain` (no truth).
    pub withhold_truth: bool,
    /// Fault injection: open urcem-sim's fault port.
    pub sim_fault_port: Option<u16>,
    /// Real-time scheduling of the servo, planner and urcem-sim ([`procs::Realtime::probe`], or off).
    pub realtime: procs::Realtime,
    /// The servo's tick rate (Hz) instead of config/servo-sim.toml's (checked by the servo's config loader).
    pub servo_rate_hz: Option<f64>,
    /// The planner also plans at once on a mocap frame that moves a tracked obstacle into the followed plan.
    pub react_to_mocap: bool,
}

/// The running processes of a demo.
#[derive(Debug)]
pub struct Stack {
    procs: Vec<Proc>,
    out: PathBuf,
    /// How each process was started (binary, arguments), to start it again ([`Stack::restart`]).
    specs: Vec<(&'static str, PathBuf, Vec<String>)>,
    /// The servo's tick period (its config's), ns.
    pub servo_period_ns: u64,
    /// The real-time scheduling the stack runs with.
    pub realtime: procs::Realtime,
}

fn write_config(path: &Path, table: &toml::Table) -> anyhow::Result<()> {
    std::fs::write(path, toml::to_string_pretty(table)?)
        .with_context(|| format!("writing {}", path.display()))
}

fn load_table(path: &Path) -> anyhow::Result<toml::Table> {
    let text = shm_types::config_error::read(path)?;
    toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn set(table: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    let t = table
        .entry(section.to_string())
        .or_insert_with(|| toml::Value::Table(Default::default()));
    if let toml::Value::Table(t) = t {
        t.insert(key.to_string(), value);
    }
}

/// Writes the run's configs next to its logs (so the run can be repeated by hand): servo.toml (config/servo-sim.toml
/// on the run's address and domain), planner.toml, mocap.toml. Returns the servo's tick period, ns.
fn write_configs(l: &Launch<'_>) -> anyhow::Result<u64> {
    let out = l.out;
    let cfg_dir = super::config_dir(Some(&l.scenario.scene_file))?;
    let mut servo = load_table(&cfg_dir.join("servo-sim.toml"))?;
    set(&mut servo, "robot", "host", l.addr.to_string().into());
    set(&mut servo, "ipc", "domain", l.domain.into());
    if let Some(hz) = l.servo_rate_hz {
        set(&mut servo, "servo", "rate_hz", hz.into());
        // The plausibility window holds at most 64 periods (128 ms at 500 Hz): keep the file's where it fits.
        let window = servo
            .get("plausibility")
            .and_then(|p| p.get("window_ms"))
            .and_then(toml::Value::as_float)
            .unwrap_or(200.0);
        let fits = 64.0 * 1e3 / hz;
        if window > fits {
            set(&mut servo, "plausibility", "window_ms", fits.floor().into());
        }
    }
    if l.realtime.servo_fifo > 0 {
        set(
            &mut servo,
            "realtime",
            "fifo_priority",
            i64::from(l.realtime.servo_fifo).into(),
        );
    }
    write_config(&out.join("servo.toml"), &servo)?;
    // A servo started again after it died waits for `urcem ack` (`urcem up`'s supervisor), as on the robot PC.
    set(&mut servo, "safety", "ack_at_start", true.into());
    write_config(&out.join("servo-restart.toml"), &servo)?;
    let servo_period_ns = rt_loop::config::ServoConfig::load(&out.join("servo.toml"))?
        .tick_config()
        .period_ns;
    let mut planner_cfg = toml::Table::new();
    planner_cfg.insert("domain".into(), l.domain.into());
    planner_cfg.insert(
        "scene".into(),
        l.scenario.scene_file.display().to_string().into(),
    );
    planner_cfg.insert("seed".into(), (l.seed as i64).into());
    planner_cfg.insert("threads".into(), (PLANNER_THREADS as i64).into());
    // Holding one goal (moving obstacle): count every return into the tolerance instead of advancing.
    planner_cfg.insert("advance_goals".into(), l.scenario.advance_goals.into());
    planner_cfg.insert("react_to_mocap".into(), l.react_to_mocap.into());
    // The goal progress survives a planner restart (--kill/--restart-planner-at); a new run starts afresh.
    let state_dir = out.join("state");
    if state_dir.exists() {
        std::fs::remove_dir_all(&state_dir)
            .with_context(|| format!("clearing {}", state_dir.display()))?;
    }
    planner_cfg.insert("state_dir".into(), state_dir.display().to_string().into());
    write_config(&out.join("planner.toml"), &planner_cfg)?;
    write_config(
        &out.join("mocap.toml"),
        &episode::stack::mocap_config(l.scene, l.domain, l.addr, NATNET_PORT),
    )?;
    Ok(servo_period_ns)
}

impl Stack {
    /// Writes the configs and starts the processes the scenario needs, each ready before the next: urcem-sim (its
    /// RTDE and dashboard ports open), the recorder (subscribed to every topic), urcem-mocap, urcem-servo,
    /// urcem-planner. On an error the processes already started are stopped.
    pub fn launch(l: &Launch<'_>) -> anyhow::Result<Self> {
        let servo_period_ns = write_configs(l)?;
        let out = l.out;
        procs::remove_restart_logs(out, &NAMES);
        let s = |v: &str| v.to_string();
        let scene_file = l.scenario.scene_file.display().to_string();
        let planner_args = vec![
            s("--config"),
            out.join("planner.toml").display().to_string(),
        ];
        let mut stack = Stack {
            procs: Vec::new(),
            out: out.to_path_buf(),
            specs: vec![("urcem-planner", binary("urcem-planner")?, planner_args)],
            servo_period_ns,
            realtime: l.realtime,
        };
        let sim_bin = binary("urcem-sim")?;
        let mut sim_args = vec![
            s("--scene"),
            scene_file.clone(),
            s("--bind"),
            l.addr.to_string(),
            s("--realtime"),
            s("--start-running"),
            s("--seed"),
            l.seed.to_string(),
        ];
        // The truth the run is judged on: urcem-sim publishes WorldTruth (on urcem/truth) in the demo's domain;
        // withheld only by the fault injection.
        if l.withhold_truth {
            tracing::warn!("fault injection: urcem-sim started without --domain (no truth)");
        } else {
            sim_args.extend([s("--domain"), l.domain.to_string()]);
        }
        if let Some(port) = l.sim_fault_port {
            tracing::warn!(port, "fault injection: urcem-sim's fault port is open");
            sim_args.extend([s("--fault-port"), port.to_string()]);
        }
        if l.scenario.mocap {
            sim_args.extend([
                s("--natnet-port"),
                NATNET_PORT.to_string(),
                s("--natnet-y-up"),
            ]);
        } else {
            sim_args.push(s("--no-natnet"));
        }
        stack.procs.push(spawn_niced(
            "urcem-sim",
            &sim_bin,
            &sim_args,
            out,
            1,
            l.realtime.nice,
        )?);
        {
            let sim = stack.get("urcem-sim").context("sim")?;
            for port in [30004, 29999] {
                wait_for_port(
                    SocketAddr::new(IpAddr::V4(l.addr), port),
                    Duration::from_secs(10),
                    sim,
                )?;
            }
        }
        if l.record {
            let exe = std::env::current_exe()?;
            let rec_args = vec![
                s("record"),
                s("--out"),
                out.join("run.mcap").display().to_string(),
                s("--domain"),
                l.domain.to_string(),
                s("--scene"),
                scene_file,
            ];
            // Ready (subscribed to every topic) before the monitor starts: the recording covers what the verdict
            // does.
            stack.procs.push(spawn_ready(
                "recorder",
                &exe,
                &rec_args,
                out,
                Duration::from_secs(10),
            )?);
        }
        if l.scenario.mocap {
            let mocap_args = vec![s("--config"), out.join("mocap.toml").display().to_string()];
            let bin = binary("urcem-mocap")?;
            stack
                .procs
                .push(spawn("urcem-mocap", &bin, &mocap_args, out)?);
            stack.specs.push(("urcem-mocap", bin, mocap_args));
        }
        let servo_args = vec![s("--config"), out.join("servo.toml").display().to_string()];
        let servo_bin = binary("urcem-servo")?;
        stack
            .procs
            .push(spawn("urcem-servo", &servo_bin, &servo_args, out)?);
        let restart_args = vec![
            s("--config"),
            out.join("servo-restart.toml").display().to_string(),
        ];
        stack.specs.push(("urcem-servo", servo_bin, restart_args));
        if l.scenario.planner {
            let (name, bin, args) = &stack.specs[0];
            let p = spawn_niced(name, bin, args, out, 1, l.realtime.nice)?;
            stack.procs.push(p);
        }
        Ok(stack)
    }

    /// Starts process `name` (the planner, urcem-mocap or the servo, after it died or was killed) again as start
    /// number `start` (its log: `<name>.<start>.log`); the servo's later starts wait for `urcem ack`.
    pub fn restart(&mut self, name: &str, start: u32) -> anyhow::Result<()> {
        let (n, bin, args) = self
            .specs
            .iter()
            .find(|(n, _, _)| *n == name)
            .cloned()
            .with_context(|| format!("{name} cannot be restarted"))?;
        self.procs.retain(|p| p.name != name);
        let nice = if n == "urcem-planner" {
            self.realtime.nice
        } else {
            0
        };
        let p = spawn_niced(n, &bin, &args, &self.out, start, nice)?;
        self.procs.push(p);
        Ok(())
    }

    /// The processes that were started, by name.
    pub fn names(&self) -> Vec<&'static str> {
        self.procs.iter().map(|p| p.name).collect()
    }

    /// The process `name`, if it was started.
    pub fn get(&mut self, name: &str) -> Option<&mut Proc> {
        self.procs.iter_mut().find(|p| p.name == name)
    }

    /// SIGKILLs process `name` (fault injection).
    pub fn kill(&mut self, name: &str) {
        if let Some(p) = self.get(name) {
            p.kill();
        }
    }

    /// Starts urcem-planner again (after [`Stack::kill`]); the second start logs to urcem-planner.2.log, the first
    /// start's log stays.
    pub fn restart_planner(&mut self) -> anyhow::Result<()> {
        self.restart("urcem-planner", 2)
    }

    /// Why the stack is broken: a process (other than those in `killed`, stopped on purpose) has exited; the last
    /// such process named, with its log.
    pub fn exited_early(&mut self, killed: &[&str]) -> Option<String> {
        let mut failure = None;
        for p in &mut self.procs {
            if !killed.contains(&p.name)
                && let Some(status) = p.exited()
            {
                failure = Some(format!(
                    "{} exited early ({status}); see {}",
                    p.name,
                    p.log.display()
                ));
            }
        }
        failure
    }

    /// Stops the processes in an order that keeps the arm safe: planner, servo (brakes the arm), the rest.
    pub fn stop_all(&mut self) {
        for name in [
            "urcem-planner",
            "urcem-servo",
            "urcem-mocap",
            "recorder",
            "urcem-sim",
        ] {
            if let Some(p) = self.get(name) {
                p.stop(Duration::from_secs(5));
            }
        }
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        self.stop_all();
    }
}
