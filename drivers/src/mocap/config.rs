//! `urcem-mocap`'s configuration (TOML), parsed and validated once at start-up. Errors name the file, the key and
//! what is allowed.

use super::Transform;
use crate::natnet::Version;
use crate::vrpn::client::Target;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Deserialize;
use shm_types::frames::{BodyRole, BodyShape};
use std::net::Ipv4Addr;

/// A configuration error: the one config error of every loader (file, key, found, allowed).
pub use shm_types::{ConfigError, ConfigErrorKind};

/// Where the poses come from.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceConfig {
    /// OptiTrack Motive.
    NatNet(NatNetSource),
    /// Any VRPN server.
    Vrpn(Target),
}

/// NatNet source settings.
#[derive(Debug, Clone, PartialEq)]
pub struct NatNetSource {
    /// Server address.
    pub server: Ipv4Addr,
    /// Command port.
    pub command_port: u16,
    /// Multicast (group, data port, interface) or unicast (`None`).
    pub multicast: Option<(Ipv4Addr, u16, Ipv4Addr)>,
    /// Version to decode with before SERVERINFO arrives.
    pub assume_version: Option<Version>,
}

/// The mocap → robot transform as configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransformConfig {
    /// Apply Motive's Y-up → Z-up rotation first.
    pub y_up_to_z_up: bool,
    /// Then this rigid transform (robot ← Z-up mocap).
    pub transform: Transform,
}

impl TransformConfig {
    /// The whole mocap → robot base transform.
    pub fn effective(&self) -> Transform {
        if self.y_up_to_z_up {
            self.transform.after(&Transform::y_up_to_z_up())
        } else {
            self.transform
        }
    }
}

/// Health rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HealthConfig {
    /// A body unseen (or untracked) for longer than this is published invalid, ns.
    pub stale_after_ns: u64,
    /// MocapStatus (and a refreshed MocapFrame) at least this often when no data arrives, ns.
    pub status_period_ns: u64,
}

/// One configured body.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyConfig {
    /// Name as the mocap system calls it (NatNet rigid body name; VRPN `Device:sensor`).
    pub name: String,
    /// Optional id to match when the name is not known (NatNet without model definitions).
    pub id: Option<i32>,
    /// Role for the planner.
    pub role: BodyRole,
    /// Shape.
    pub shape: BodyShape,
    /// Size (m): sphere `[r]`, box `[hx, hy, hz]`, capsule `[r, half length]`.
    pub size: [f64; 3],
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct MocapConfig {
    /// iceoryx2 domain (service name prefix).
    pub domain: String,
    /// Source.
    pub source: SourceConfig,
    /// Transform.
    pub transform: TransformConfig,
    /// Health.
    pub health: HealthConfig,
    /// Bodies with roles.
    pub bodies: Vec<BodyConfig>,
}

impl Default for HealthConfig {
    fn default() -> Self {
        HealthConfig {
            stale_after_ns: 100_000_000,
            status_period_ns: 100_000_000,
        }
    }
}

impl MocapConfig {
    /// A configuration for lab bring-up: `source`, identity transform (optionally Y-up → Z-up), default health.
    pub fn for_source(source: SourceConfig) -> MocapConfig {
        MocapConfig {
            domain: shm_types::ipc::Domain::DEFAULT.to_string(),
            source,
            transform: TransformConfig {
                y_up_to_z_up: false,
                transform: Transform::identity(),
            },
            health: HealthConfig::default(),
            bodies: Vec::new(),
        }
    }

    /// Read and validate a file.
    pub fn load(path: &std::path::Path) -> Result<MocapConfig, ConfigError> {
        let text = shm_types::config_error::read(path)?;
        MocapConfig::parse(&path.display().to_string(), &text)
    }

    /// Parse and validate TOML text (`file` names it in errors).
    pub fn parse(file: &str, text: &str) -> Result<MocapConfig, ConfigError> {
        let path = std::path::Path::new(file);
        let err = |key: &str, found: String, allowed: &str| {
            ConfigError::value(key, found, allowed).in_file(path)
        };
        let raw: Raw = shm_types::config_error::parse_toml(Some(path), text)?;
        let domain = raw
            .domain
            .unwrap_or_else(|| shm_types::ipc::Domain::DEFAULT.to_string());
        shm_types::ipc::Domain::new(&domain).map_err(|e| {
            err(
                "domain",
                format!("{domain:?} ({e})"),
                shm_types::ipc::Domain::ALLOWED,
            )
        })?;
        let default_source = if raw.vrpn.is_some() && raw.natnet.is_none() {
            "vrpn"
        } else {
            "natnet"
        };
        let source = match raw.source.as_deref().unwrap_or(default_source) {
            "natnet" => {
                let n = raw.natnet.ok_or_else(|| {
                    ConfigError::missing("natnet", "a [natnet] table (source = \"natnet\")")
                        .in_file(path)
                })?;
                let ip = |key: &str, s: &str| -> Result<Ipv4Addr, ConfigError> {
                    s.parse()
                        .map_err(|_| err(key, format!("{s:?}"), "an IPv4 address"))
                };
                let server = ip("natnet.server", &n.server)?;
                let multicast = if n.multicast.unwrap_or(false) {
                    let group = ip(
                        "natnet.group",
                        n.group.as_deref().unwrap_or("239.255.42.99"),
                    )?;
                    if !group.is_multicast() {
                        return Err(err(
                            "natnet.group",
                            group.to_string(),
                            "a multicast address (224.0.0.0/4)",
                        ));
                    }
                    let iface = ip(
                        "natnet.interface",
                        n.interface.as_deref().unwrap_or("0.0.0.0"),
                    )?;
                    Some((
                        group,
                        n.data_port.unwrap_or(crate::natnet::DATA_PORT),
                        iface,
                    ))
                } else {
                    None
                };
                let assume_version = match n.assume_version.as_deref() {
                    None => None,
                    Some(v) => Some(parse_version(v).ok_or_else(|| {
                        err(
                            "natnet.assume_version",
                            format!("{v:?}"),
                            "MAJOR.MINOR between 2.5 and 4.1",
                        )
                    })?),
                };
                SourceConfig::NatNet(NatNetSource {
                    server,
                    command_port: n.command_port.unwrap_or(crate::natnet::COMMAND_PORT),
                    multicast,
                    assume_version,
                })
            }
            "vrpn" => {
                let v = raw.vrpn.ok_or_else(|| {
                    ConfigError::missing("vrpn", "a [vrpn] table (source = \"vrpn\")").in_file(path)
                })?;
                SourceConfig::Vrpn(v.target.parse().map_err(
                    |e: crate::vrpn::client::TargetError| {
                        err(
                            "vrpn.target",
                            e.to_string(),
                            "DEVICE@HOST[:PORT] or DEVICE@tcp://HOST:PORT",
                        )
                    },
                )?)
            }
            other => {
                return Err(err(
                    "source",
                    format!("{other:?}"),
                    "\"natnet\" or \"vrpn\"",
                ));
            }
        };
        let t = raw.transform.unwrap_or_default();
        let translation = t.translation.unwrap_or([0.0; 3]);
        if translation
            .iter()
            .any(|v| !v.is_finite() || v.abs() > 100.0)
        {
            return Err(err(
                "transform.translation",
                format!("{translation:?}"),
                "three finite numbers in m, each within ±100",
            ));
        }
        let r = t.rotation.unwrap_or([1.0, 0.0, 0.0, 0.0]);
        let q = Quaternion::new(r[0], r[1], r[2], r[3]);
        if !(q.norm() - 1.0).abs().lt(&1e-3) {
            return Err(err(
                "transform.rotation",
                format!("{r:?} (norm {})", q.norm()),
                "a unit quaternion (w, x, y, z), norm within 1e-3 of 1",
            ));
        }
        let transform = TransformConfig {
            y_up_to_z_up: t.y_up_to_z_up.unwrap_or(false),
            transform: Transform {
                rotation: UnitQuaternion::from_quaternion(q),
                translation: Vector3::from(translation),
            },
        };
        let h = raw.health.unwrap_or_default();
        let stale = h.stale_after_ms.unwrap_or(100.0);
        if !(1.0..=10_000.0).contains(&stale) {
            return Err(err(
                "health.stale_after_ms",
                stale.to_string(),
                "1 to 10000 ms",
            ));
        }
        let period = h.status_period_ms.unwrap_or(100.0);
        if !(1.0..=10_000.0).contains(&period) {
            return Err(err(
                "health.status_period_ms",
                period.to_string(),
                "1 to 10000 ms",
            ));
        }
        let health = HealthConfig {
            stale_after_ns: (stale * 1e6) as u64,
            status_period_ns: (period * 1e6) as u64,
        };
        let mut bodies = Vec::new();
        for (i, b) in raw.body.unwrap_or_default().into_iter().enumerate() {
            let key = |k: &str| format!("body[{i}].{k}");
            if b.name.is_empty() || b.name.len() > shm_types::frames::NAME_LEN {
                return Err(err(
                    &key("name"),
                    format!("{:?}", b.name),
                    &format!("1 to {} bytes", shm_types::frames::NAME_LEN),
                ));
            }
            if bodies.iter().any(|x: &BodyConfig| x.name == b.name) {
                return Err(err(
                    &key("name"),
                    format!("{:?} (configured twice)", b.name),
                    "a name no other body has",
                ));
            }
            let role = match b.role.as_str() {
                "obstacle" => BodyRole::Obstacle,
                "goal" => BodyRole::Goal,
                "pushable" => BodyRole::Pushable,
                "none" => BodyRole::None,
                r => {
                    return Err(err(
                        &key("role"),
                        format!("{r:?}"),
                        "obstacle, goal, pushable, none",
                    ));
                }
            };
            let shape = match b.shape.as_deref().unwrap_or(
                if role == BodyRole::Goal || role == BodyRole::None {
                    "none"
                } else {
                    "sphere"
                },
            ) {
                "sphere" => BodyShape::Sphere,
                "box" => BodyShape::Box,
                "capsule" => BodyShape::Capsule,
                "none" => BodyShape::None,
                s => {
                    return Err(err(
                        &key("shape"),
                        format!("{s:?}"),
                        "sphere, box, capsule, none",
                    ));
                }
            };
            let size = b.size.unwrap_or_default();
            let want = match shape {
                BodyShape::Sphere => 1,
                BodyShape::Box => 3,
                BodyShape::Capsule => 2,
                BodyShape::None => 0,
            };
            if size.len() != want
                || size
                    .iter()
                    .any(|s| !s.is_finite() || *s <= 0.0 || *s > 10.0)
            {
                return Err(err(
                    &key("size"),
                    format!("{size:?}"),
                    &format!(
                        "{shape:?} needs {want} sizes in m, each in (0, 10] (sphere [radius], box [half x, y, z], capsule [radius, half length])"
                    ),
                ));
            }
            let mut s3 = [0.0; 3];
            s3[..want].copy_from_slice(&size);
            bodies.push(BodyConfig {
                name: b.name,
                id: b.id,
                role,
                shape,
                size: s3,
            });
        }
        if bodies.len() > shm_types::frames::MAX_BODIES {
            return Err(err(
                "body",
                format!("{} bodies", bodies.len()),
                &format!("at most {}", shm_types::frames::MAX_BODIES),
            ));
        }
        Ok(MocapConfig {
            domain,
            source,
            transform,
            health,
            bodies,
        })
    }
}

/// "3.0" or "4.1.0.0" → a supported version.
pub(crate) fn parse_version(s: &str) -> Option<Version> {
    let mut it = s.split('.').map(|p| p.parse::<u8>());
    let major = it.next()?.ok()?;
    let minor = it.next().unwrap_or(Ok(0)).ok()?;
    let v = Version::new(major, minor, 0, 0);
    v.is_supported().then_some(v)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    domain: Option<String>,
    source: Option<String>,
    natnet: Option<RawNatNet>,
    vrpn: Option<RawVrpn>,
    transform: Option<RawTransform>,
    health: Option<RawHealth>,
    body: Option<Vec<RawBody>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNatNet {
    server: String,
    command_port: Option<u16>,
    multicast: Option<bool>,
    group: Option<String>,
    data_port: Option<u16>,
    interface: Option<String>,
    assume_version: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVrpn {
    target: String,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawTransform {
    y_up_to_z_up: Option<bool>,
    #[serde(default, deserialize_with = "shm_types::exact::option_array")]
    translation: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "shm_types::exact::option_array")]
    rotation: Option<[f64; 4]>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawHealth {
    stale_after_ms: Option<f64>,
    status_period_ms: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBody {
    name: String,
    id: Option<i32>,
    role: String,
    shape: Option<String>,
    size: Option<Vec<f64>>,
}
