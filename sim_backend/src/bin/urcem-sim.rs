//! `urcem-sim`: the UR5e stand-in. Dashboard (29999), script ports (30001–30003), RTDE (30004), the Robotiq
//! gripper URCap's socket (63352) and a simulated NatNet mocap server, all on loopback unless `--bind` says
//! otherwise.

use std::net::IpAddr;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Parser;
use drivers::natnet::Version;
use sim_backend::standin::arm::ArmConfig;
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::{ControllerConfig, Persona};
use sim_backend::standin::gripper::GripperSim;
use sim_backend::standin::mocap::MocapConfig;
use sim_backend::standin::model::{ArmModel, DhUr5e};
use sim_backend::standin::server::{self, SimConfig};
use sim_backend::standin::worldmodel::SceneModel;
use sim_backend::world::Scene;

#[derive(Debug, Parser)]
#[command(
    name = "urcem-sim",
    about = "UR5e stand-in: RTDE, dashboard, script ports, simulated arm and mocap"
)]
struct Args {
    /// Scene TOML (the planner's format): obstacles, scripted motion, push ball, mocap bodies.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Address to bind every server to. Loopback by default; anything else exposes a fake robot on a network.
    #[arg(long, default_value = "127.0.0.1")]
    bind: IpAddr,
    /// Which controller to impersonate: e-series (RTDE ≤ 500 Hz) or cb3 (≤ 125 Hz).
    #[arg(long, default_value = "e-series")]
    persona: String,
    /// Run in real time (the default).
    #[arg(long, conflicts_with = "speed")]
    realtime: bool,
    /// Simulated seconds per wall-clock second (e.g. 2 = twice as fast).
    #[arg(long)]
    speed: Option<f64>,
    /// Dashboard port.
    #[arg(long, default_value_t = 29999)]
    dashboard_port: u16,
    /// RTDE port.
    #[arg(long, default_value_t = 30004)]
    rtde_port: u16,
    /// The Robotiq gripper URCap's socket port (an emulated Hand-E; the scene's `[[parts]]` can be picked).
    #[arg(long, default_value_t = drivers::robotiq::protocol::PORT)]
    gripper_port: u16,
    /// No gripper (no gripper socket, nothing about a gripper in the truth).
    #[arg(long)]
    no_gripper: bool,
    /// First of the three script ports (primary; secondary and real-time follow).
    #[arg(long, default_value_t = 30001)]
    script_port: u16,
    /// Start powered on with brakes released (RUNNING/NORMAL) instead of POWER_OFF.
    #[arg(long)]
    start_running: bool,
    /// Initial joint positions (rad), comma-separated.
    #[arg(long, value_delimiter = ',', num_args = 6)]
    q_init: Option<Vec<f64>>,
    /// Delay before a motion command takes effect (ms).
    #[arg(long, default_value_t = 4.0)]
    command_delay_ms: f64,
    /// Time constant of the joint velocity tracking lag (ms).
    #[arg(long, default_value_t = 10.0)]
    velocity_lag_ms: f64,
    /// Standard deviation of the encoder noise (rad).
    #[arg(long, default_value_t = 1e-5)]
    encoder_noise: f64,
    /// Time after a protective stop before it may be unlocked (s; UR: 5).
    #[arg(long, default_value_t = 5.0)]
    unlock_delay_s: f64,
    /// Seed of every simulated noise source.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Do not run the simulated NatNet server.
    #[arg(long)]
    no_natnet: bool,
    /// NatNet command port.
    #[arg(long, default_value_t = 1510)]
    natnet_port: u16,
    /// NatNet frame rate (Hz).
    #[arg(long, default_value_t = 240.0)]
    natnet_rate: f64,
    /// NatNet latency from capture to transmission (ms).
    #[arg(long, default_value_t = 5.0)]
    natnet_latency_ms: f64,
    /// NatNet position noise, standard deviation per axis (m).
    #[arg(long, default_value_t = 0.0002)]
    natnet_noise: f64,
    /// NatNet rotation noise, standard deviation per axis (rad).
    #[arg(long, default_value_t = 0.001)]
    natnet_rot_noise: f64,
    /// Probability that a body is reported untracked in a frame.
    #[arg(long, default_value_t = 0.0)]
    natnet_dropout: f64,
    /// Report poses in Motive's default Y-up frame.
    #[arg(long)]
    natnet_y_up: bool,
    /// NatNet version of the stream: 3.0 or 4.1.
    #[arg(long, default_value = "4.1")]
    natnet_version: String,
    /// Stream frames by multicast (239.255.42.99:1511) out of the interface with this IPv4 address. Never use
    /// this on a shared network without meaning to: multicast leaves the machine.
    #[arg(long)]
    natnet_multicast_if: Option<std::net::Ipv4Addr>,
    /// Publish the simulated world's truth (`WorldTruth` on `urcem/truth`, every controller cycle) in this
    /// iceoryx2 domain. Without it nothing is published.
    #[arg(long)]
    domain: Option<String>,
    /// Fault injection for tests: serve a line protocol on this port (same address as the other servers,
    /// loopback only) that freezes actual_q, injects NaN, restarts the controller, drops the RTDE link or floods
    /// RTDE text messages (see `sim_backend::standin::faults`). Off by default.
    #[arg(long)]
    fault_port: Option<u16>,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let args = Args::parse();
    let persona = Persona::parse(&args.persona)
        .with_context(|| format!("--persona {}: expected e-series or cb3", args.persona))?;
    let pacing = match args.speed {
        Some(s) if !(s > 0.0 && s.is_finite()) => bail!("--speed {s}: must be a positive number"),
        Some(s) => Pacing::Realtime { speed: s },
        None => Pacing::Realtime { speed: 1.0 },
    };
    let _ = args.realtime;
    for (name, v) in [
        ("--command-delay-ms", args.command_delay_ms),
        ("--velocity-lag-ms", args.velocity_lag_ms),
        ("--encoder-noise", args.encoder_noise),
        ("--unlock-delay-s", args.unlock_delay_s),
    ] {
        if !(v >= 0.0 && v.is_finite()) {
            bail!("{name} {v}: must be ≥ 0");
        }
    }
    let mut arm = ArmConfig {
        command_delay_ns: (args.command_delay_ms * 1e6) as u64,
        velocity_lag_s: args.velocity_lag_ms * 1e-3,
        encoder_noise_rad: args.encoder_noise,
        unlock_delay_ns: (args.unlock_delay_s * 1e9) as u64,
        seed: args.seed,
        start_running: args.start_running,
        ..ArmConfig::default()
    };
    if let Some(q) = &args.q_init {
        arm.q_init.copy_from_slice(q);
    }
    let sp = args.script_port;
    let version = match args.natnet_version.as_str() {
        "3.0" => Version::V3_0,
        "3.1" => Version::V3_1,
        "4.0" => Version::V4_0,
        "4.1" => Version::V4_1,
        v => bail!("--natnet-version {v}: expected 3.0, 3.1, 4.0 or 4.1"),
    };
    if !(0.0..=1.0).contains(&args.natnet_dropout) {
        bail!("--natnet-dropout {}: must be in 0..=1", args.natnet_dropout);
    }
    let mocap = (!args.no_natnet).then_some(MocapConfig {
        command_port: args.natnet_port,
        rate_hz: args.natnet_rate,
        latency_s: args.natnet_latency_ms * 1e-3,
        position_noise_m: args.natnet_noise,
        rotation_noise_rad: args.natnet_rot_noise,
        dropout: args.natnet_dropout,
        y_up: args.natnet_y_up,
        version,
        multicast_interface: args.natnet_multicast_if,
        seed: args.seed,
    });
    let mut cfg = SimConfig {
        mocap,
        bind: args.bind,
        dashboard_port: args.dashboard_port,
        rtde_port: args.rtde_port,
        script_ports: [sp, sp.wrapping_add(1), sp.wrapping_add(2)],
        pacing,
        controller: ControllerConfig { persona, arm },
    };
    if !args.bind.is_loopback() {
        tracing::warn!(bind = %args.bind, "binding a non-loopback address: the fake robot is visible on the network");
    }
    let mut gripper = GripperSim::default();
    let model: Box<dyn ArmModel> = match &args.scene {
        Some(path) => {
            let scene = Scene::load(path).with_context(|| format!("--scene {}", path.display()))?;
            if args.q_init.is_none() && scene.start_q.len() == 6 {
                cfg.controller.arm.q_init.copy_from_slice(&scene.start_q);
            }
            tracing::info!(scene = %scene.name, obstacles = scene.obstacles.len(), pushables = scene.pushables.len(),
                           parts = scene.parts.len(), "scene loaded");
            gripper = GripperSim::for_scene(&scene);
            Box::new(
                SceneModel::new(scene)
                    .with_context(|| format!("--scene {}: the truth's meshes", path.display()))?,
            )
        }
        None => Box::new(DhUr5e::default()),
    };
    if args.fault_port.is_some() && !args.bind.is_loopback() {
        bail!(
            "--fault-port is for tests on loopback only (--bind {} is not)",
            args.bind
        );
    }
    // bound before anything starts, so a taken port fails the start
    let gripper_listener = if args.no_gripper {
        None
    } else {
        Some(
            std::net::TcpListener::bind((args.bind, args.gripper_port)).with_context(|| {
                format!(
                    "binding the gripper socket {}:{}",
                    args.bind, args.gripper_port
                )
            })?,
        )
    };
    let mut handle = server::start_with_model(cfg, model).context("starting urcem-sim")?;
    if let Some(l) = gripper_listener {
        handle.shared.ctrl().install_gripper(gripper);
        tracing::info!(addr = %l.local_addr()?, "Robotiq gripper socket (emulated Hand-E)");
        let shared = handle.shared.clone();
        handle.attach(
            std::thread::Builder::new()
                .name("gripper".into())
                .spawn(move || sim_backend::standin::gripper::serve(l, shared))?,
        );
    }
    if let Some(port) = args.fault_port {
        let l = std::net::TcpListener::bind((args.bind, port))
            .with_context(|| format!("binding the fault port {}:{port}", args.bind))?;
        tracing::warn!(addr = %l.local_addr()?, "fault injection port open (tests only)");
        let shared = handle.shared.clone();
        handle.attach(
            std::thread::Builder::new()
                .name("faults".into())
                .spawn(move || sim_backend::standin::faults::serve(l, shared))?,
        );
    }
    if let Some(d) = &args.domain {
        let t = sim_backend::standin::truthpub::spawn(handle.shared.clone(), d)
            .with_context(|| format!("--domain {d}"))?;
        handle.attach(t);
    }
    let stop = shm_types::signals::StopFlag::install()?;
    // Run until SIGINT/SIGTERM (a clean shutdown: the servers' threads are joined, exit 0).
    while !stop.is_set() && !handle.shared.is_shutdown() {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    tracing::info!("stopping");
    handle.shutdown();
    Ok(())
}
