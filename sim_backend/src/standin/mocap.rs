//! The simulated mocap system: the scene's tracked bodies (obstacles and pushables with a `mocap_body`) streamed as
//! NatNet frames (3.x or 4.1, with `drivers::natnet`'s encoders) at 120–360 Hz, with configurable latency, noise,
//! dropouts and Motive's default Y-up frame.
//!
//! Unicast by default, on the stand-in's (loopback) address: a client sends CONNECT to the command port and gets
//! SERVERINFO, MODELDEF on request, and frames from the command socket for as long as it keeps sending CONNECT or
//! KEEPALIVE. Multicast (239.255.42.99:1511) only when an interface address is configured, with TTL 1.

use std::collections::HashMap;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::Arc;
use std::time::Duration;

use drivers::natnet::{
    self, DataDescription, FrameOfData, Message, RigidBody, RigidBodyDescription, ServerExtra,
    ServerInfo, Version,
};
use glam::{DQuat, DVec3};
use tracing::{info, warn};

use super::clock::{DeadlineTimer, monotonic_ns};
use super::rng::SimRng;
use super::sim::Shared;
use super::worldmodel::TrackedBody;

/// How long a unicast client keeps receiving frames after its last CONNECT or KEEPALIVE (ns).
pub(crate) const CLIENT_TIMEOUT_NS: u64 = 5_000_000_000;

/// Configuration of the simulated mocap server.
#[derive(Debug, Clone)]
pub struct MocapConfig {
    /// Command port (1510; 0 = any free port).
    pub command_port: u16,
    /// Frame rate (Hz, 120..=360 like a Motive setup; anything in 1..=1000 is accepted).
    pub rate_hz: f64,
    /// Delay from capture to transmission (s).
    pub latency_s: f64,
    /// Standard deviation of position noise per axis (m).
    pub position_noise_m: f64,
    /// Standard deviation of the rotation noise angle per axis (rad).
    pub rotation_noise_rad: f64,
    /// Probability that a body is reported untracked in a frame (0..1).
    pub dropout: f64,
    /// Report poses in Motive's default Y-up frame (robot z becomes mocap y).
    pub y_up: bool,
    /// NatNet version of the stream (3.0 or 4.1).
    pub version: Version,
    /// Multicast: send frames to 239.255.42.99:1511 out of the interface with this address.
    pub multicast_interface: Option<Ipv4Addr>,
    /// Noise seed.
    pub seed: u64,
}

impl Default for MocapConfig {
    fn default() -> Self {
        Self {
            command_port: natnet::COMMAND_PORT,
            rate_hz: 240.0,
            latency_s: 0.005,
            position_noise_m: 0.0002,
            rotation_noise_rad: 0.001,
            dropout: 0.0,
            y_up: false,
            version: Version::V4_1,
            multicast_interface: None,
            seed: 1,
        }
    }
}

/// Robot base frame (z up) to Motive's y-up frame: x stays, z becomes y, y becomes −z.
pub(crate) fn zup_to_yup() -> DQuat {
    DQuat::from_rotation_x(-std::f64::consts::FRAC_PI_2)
}

/// The rigid bodies of one frame: ids are the body's index + 1 in the scene's tracked-body list.
pub fn frame_bodies(bodies: &[TrackedBody], cfg: &MocapConfig, rng: &mut SimRng) -> Vec<RigidBody> {
    let r = if cfg.y_up {
        zup_to_yup()
    } else {
        DQuat::IDENTITY
    };
    bodies
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let noise = DVec3::new(
                rng.gauss(cfg.position_noise_m),
                rng.gauss(cfg.position_noise_m),
                rng.gauss(cfg.position_noise_m),
            );
            let rn = DVec3::new(
                rng.gauss(cfg.rotation_noise_rad),
                rng.gauss(cfg.rotation_noise_rad),
                rng.gauss(cfg.rotation_noise_rad),
            );
            let pos = r * (b.pose.pos + noise);
            let rot = (r * DQuat::from_scaled_axis(rn) * b.pose.rot).normalize();
            let valid = cfg.dropout <= 0.0 || rng.uniform() >= cfg.dropout;
            let mut rb = RigidBody::new(
                i as i32 + 1,
                [pos.x as f32, pos.y as f32, pos.z as f32],
                [rot.x as f32, rot.y as f32, rot.z as f32, rot.w as f32],
                valid,
            );
            rb.mean_error = if valid {
                cfg.position_noise_m as f32
            } else {
                0.0
            };
            rb
        })
        .collect()
}

/// Model definitions of the tracked bodies.
pub(crate) fn model_defs(bodies: &[TrackedBody]) -> Vec<DataDescription> {
    bodies
        .iter()
        .enumerate()
        .map(|(i, b)| {
            DataDescription::RigidBody(RigidBodyDescription {
                name: b.name.clone(),
                id: i as i32 + 1,
                parent_id: -1,
                offset: [0.0; 3],
                markers: Vec::new(),
            })
        })
        .collect()
}

/// A running mocap server.
#[derive(Debug)]
pub struct MocapServer {
    /// Where the command socket listens.
    pub command_addr: SocketAddr,
}

/// Bind the command socket on `ip` and start the server thread. Returns the address and the thread.
pub fn start(
    shared: Arc<Shared>,
    ip: Ipv4Addr,
    cfg: MocapConfig,
) -> std::io::Result<(MocapServer, std::thread::JoinHandle<()>)> {
    if !(cfg.rate_hz >= 1.0 && cfg.rate_hz <= 1000.0) {
        return Err(std::io::Error::other(format!(
            "mocap rate {} Hz: must be in 1..=1000",
            cfg.rate_hz
        )));
    }
    let sock = UdpSocket::bind(SocketAddrV4::new(ip, cfg.command_port)).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!("binding NatNet command port {ip}:{}: {e}", cfg.command_port),
        )
    })?;
    sock.set_nonblocking(true)?;
    let mcast = match cfg.multicast_interface {
        Some(ifaddr) => {
            let m = UdpSocket::bind(SocketAddrV4::new(ifaddr, 0))?;
            set_multicast_if(&m, ifaddr)?;
            m.set_multicast_ttl_v4(1)?;
            info!(interface = %ifaddr, group = %natnet::MULTICAST_GROUP, "NatNet multicast enabled");
            Some(m)
        }
        None => None,
    };
    let command_addr = sock.local_addr()?;
    info!(%command_addr, rate_hz = cfg.rate_hz, version = ?cfg.version, y_up = cfg.y_up, "NatNet server listening");
    let t = std::thread::Builder::new()
        .name("natnet".into())
        .spawn(move || run(shared, sock, mcast, cfg))?;
    Ok((MocapServer { command_addr }, t))
}

fn set_multicast_if(sock: &UdpSocket, ifaddr: Ipv4Addr) -> std::io::Result<()> {
    use std::os::fd::AsRawFd;
    let addr = libc::in_addr {
        s_addr: u32::from_ne_bytes(ifaddr.octets()),
    };
    // SAFETY: valid socket fd, a properly sized in_addr for IP_MULTICAST_IF.
    let rc = unsafe {
        libc::setsockopt(
            sock.as_raw_fd(),
            libc::IPPROTO_IP,
            libc::IP_MULTICAST_IF,
            (&addr as *const libc::in_addr).cast(),
            std::mem::size_of::<libc::in_addr>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The noise generator of the stream configured by `cfg` (its own stream, apart from the arm's, from `cfg.seed`):
/// [`frame_bodies`] with it gives the frames this server sends, in order.
pub fn noise_rng(cfg: &MocapConfig) -> SimRng {
    SimRng::new(cfg.seed ^ 0x006d_6f63_6170)
}

fn run(shared: Arc<Shared>, sock: UdpSocket, mcast: Option<UdpSocket>, cfg: MocapConfig) {
    let mut rng = noise_rng(&cfg);
    let mut clients: HashMap<SocketAddr, u64> = HashMap::new();
    let mut timer = DeadlineTimer::new(Duration::from_secs_f64(1.0 / cfg.rate_hz));
    let mut buf = vec![0u8; natnet::MAX_PACKET];
    let mut out = Vec::with_capacity(4096);
    let mut pending: std::collections::VecDeque<(u64, Vec<u8>)> = std::collections::VecDeque::new();
    let mut frame_number: i32 = 0;
    let start_ns = monotonic_ns();
    let latency_ns = (cfg.latency_s.max(0.0) * 1e9) as u64;
    let server_info = ServerInfo {
        app_name: "urcem-sim".into(),
        app_version: [0, 1, 0, 0],
        natnet_version: cfg.version,
        server: Some(ServerExtra {
            high_res_clock_frequency: 1_000_000_000,
            data_port: natnet::DATA_PORT,
            is_multicast: mcast.is_some(),
            multicast_group: natnet::MULTICAST_GROUP.octets(),
        }),
    };
    while !shared.is_shutdown() {
        timer.wait();
        let now = monotonic_ns();
        // Commands from clients.
        loop {
            let (n, from) = match sock.recv_from(&mut buf) {
                Ok(x) => x,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => {
                    warn!(error = %e, "NatNet command socket error");
                    break;
                }
            };
            out.clear();
            match natnet::decode(&buf[..n], cfg.version) {
                Ok(Message::Connect(s)) => {
                    info!(%from, client = %s.name, version = ?s.natnet_version, "NatNet client connected");
                    clients.insert(from, now);
                    natnet::encode_server_info(&server_info, &mut out);
                }
                Ok(Message::KeepAlive) => {
                    clients.insert(from, now);
                }
                Ok(Message::RequestModelDef) => {
                    let bodies = shared.latest().bodies.clone();
                    if let Err(e) =
                        natnet::encode_model_def(&model_defs(&bodies), cfg.version, &mut out)
                    {
                        warn!(error = %e, "NatNet model definition too large");
                        out.clear();
                    }
                }
                Ok(Message::Disconnect) => {
                    clients.remove(&from);
                }
                Ok(other) => {
                    info!(%from, message = ?std::mem::discriminant(&other), "NatNet message ignored")
                }
                Err(e) => warn!(%from, error = %e, "bad NatNet packet ignored"),
            }
            if !out.is_empty()
                && let Err(e) = sock.send_to(&out, from)
            {
                warn!(%from, error = %e, "NatNet reply failed");
            }
        }
        clients.retain(|addr, seen| {
            let alive = now.saturating_sub(*seen) < CLIENT_TIMEOUT_NS;
            if !alive {
                info!(%addr, "NatNet client timed out");
            }
            alive
        });
        // Capture this frame now; transmit it after the latency.
        let snap = shared.latest();
        frame_number = frame_number.wrapping_add(1);
        let frame = FrameOfData {
            frame_number,
            rigid_bodies: frame_bodies(&snap.bodies, &cfg, &mut rng),
            timestamp: (now - start_ns) as f64 * 1e-9,
            stamp_camera_mid_exposure: now,
            stamp_data_received: now,
            stamp_transmit: now + latency_ns,
            ..FrameOfData::default()
        };
        let mut bytes = Vec::with_capacity(256);
        match natnet::encode_frame_of_data(&frame, cfg.version, &mut bytes) {
            Ok(()) => pending.push_back((now + latency_ns, bytes)),
            Err(e) => warn!(error = %e, "NatNet frame too large"),
        }
        while pending.front().is_some_and(|(due, _)| *due <= now) {
            let (_, bytes) = pending.pop_front().expect("checked");
            if let Some(m) = &mcast {
                let _ = m.send_to(
                    &bytes,
                    SocketAddrV4::new(natnet::MULTICAST_GROUP, natnet::DATA_PORT),
                );
            } else {
                for addr in clients.keys() {
                    let _ = sock.send_to(&bytes, addr);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::standin::model::Pose;

    #[test]
    fn y_up_maps_robot_z_to_mocap_y() {
        let v = zup_to_yup() * DVec3::new(1.0, 2.0, 3.0);
        assert!((v - DVec3::new(1.0, 3.0, -2.0)).length() < 1e-12, "{v:?}");
    }

    #[test]
    fn dropouts_mark_bodies_untracked_deterministically() {
        let bodies = vec![
            TrackedBody {
                name: "a".into(),
                pose: Pose {
                    pos: DVec3::X,
                    rot: DQuat::IDENTITY
                }
            };
            4
        ];
        let cfg = MocapConfig {
            dropout: 0.5,
            ..MocapConfig::default()
        };
        let mut r1 = SimRng::new(3);
        let mut r2 = SimRng::new(3);
        let mut invalid = 0;
        for _ in 0..100 {
            let a = frame_bodies(&bodies, &cfg, &mut r1);
            assert_eq!(a, frame_bodies(&bodies, &cfg, &mut r2));
            invalid += a.iter().filter(|b| !b.tracking_valid()).count();
        }
        assert!(
            (100..300).contains(&invalid),
            "about half of 400: {invalid}"
        );
    }
}
