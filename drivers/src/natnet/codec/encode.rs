//! The encoders: append a datagram (header, payload laid out for the NatNet version, payload length patched in) to
//! a buffer. What a client sends, and what the stand-in's simulated Motive server streams.

use crate::natnet::{
    AnalogDevice, DataDescription, EncodeError, FrameOfData, RigidBody, RigidBodyDescription,
    ServerInfo, Version, msg,
};

use super::{FORCE_PLATE_CALIBRATION, NAME_LEN, dataset};

struct Wr<'a> {
    out: &'a mut Vec<u8>,
    start: usize,
}

impl<'a> Wr<'a> {
    fn begin(out: &'a mut Vec<u8>, id: u16) -> Wr<'a> {
        let start = out.len();
        out.extend_from_slice(&id.to_le_bytes());
        out.extend_from_slice(&[0, 0]);
        Wr { out, start }
    }
    fn finish(self) -> Result<(), EncodeError> {
        let payload = self.out.len() - self.start - 4;
        if payload > usize::from(u16::MAX) {
            self.out.truncate(self.start);
            return Err(EncodeError::TooLarge { bytes: payload });
        }
        let len = (payload as u16).to_le_bytes();
        self.out[self.start + 2] = len[0];
        self.out[self.start + 3] = len[1];
        Ok(())
    }
    fn b(&mut self, b: &[u8]) {
        self.out.extend_from_slice(b);
    }
    fn i16(&mut self, v: i16) {
        self.b(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.b(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.b(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.b(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.b(&v.to_le_bytes());
    }
    fn count(&mut self, n: usize) {
        self.i32(i32::try_from(n).unwrap_or(i32::MAX));
    }
    fn f32s(&mut self, v: &[f32]) {
        for x in v {
            self.f32(*x);
        }
    }
    fn cstr(&mut self, s: &str) {
        // An interior NUL would end the string early on the wire; cut it there so encode and decode agree.
        let s = s.split('\0').next().unwrap_or("");
        self.b(s.as_bytes());
        self.b(&[0]);
    }
    fn fixed(&mut self, s: &str, len: usize) {
        let bytes = s.as_bytes();
        let n = bytes.len().min(len - 1);
        self.b(&bytes[..n]);
        self.out.resize(self.out.len() + (len - n), 0);
    }
    /// A 4.1 section: count, byte-count placeholder, content, then the byte count patched in.
    fn section(&mut self, v: Version, count: usize, body: impl FnOnce(&mut Wr<'_>)) {
        self.count(count);
        if v.at_least(4, 1) {
            let at = self.out.len();
            self.i32(0);
            body(self);
            let size = (self.out.len() - at - 4) as i32;
            self.out[at..at + 4].copy_from_slice(&size.to_le_bytes());
        } else {
            body(self);
        }
    }
}

/// Append a SERVERINFO datagram (message 1). `server` is written when `Some` (NatNet 3.0+ servers).
pub fn encode_server_info(info: &ServerInfo, out: &mut Vec<u8>) {
    let mut w = Wr::begin(out, msg::SERVERINFO);
    w.fixed(&info.app_name, NAME_LEN);
    w.b(&info.app_version);
    w.b(&info.natnet_version.to_bytes());
    if let Some(s) = &info.server {
        w.u64(s.high_res_clock_frequency);
        w.b(&s.data_port.to_le_bytes());
        w.b(&[u8::from(s.is_multicast)]);
        w.b(&s.multicast_group);
    }
    // 279 bytes at most: cannot exceed the limit.
    let _ = w.finish();
}

/// Append a CONNECT datagram (message 0) with the full sender block, requesting `version`.
pub fn encode_connect(name: &str, version: Version, out: &mut Vec<u8>) {
    let mut w = Wr::begin(out, msg::CONNECT);
    w.fixed(name, NAME_LEN);
    w.b(&[0, 0, 0, 0]);
    w.b(&version.to_bytes());
    let _ = w.finish();
}

/// Append a KEEPALIVE datagram (message 10, empty payload).
pub fn encode_keepalive(out: &mut Vec<u8>) {
    let _ = Wr::begin(out, msg::KEEPALIVE).finish();
}

/// Append a REQUEST_MODELDEF datagram (message 4, empty payload).
pub fn encode_request_model_def(out: &mut Vec<u8>) {
    let _ = Wr::begin(out, msg::REQUEST_MODELDEF).finish();
}

/// Append an ECHOREQUEST datagram (message 12) carrying `stamp`.
pub fn encode_echo_request(stamp: u64, out: &mut Vec<u8>) {
    let mut w = Wr::begin(out, msg::ECHOREQUEST);
    w.u64(stamp);
    let _ = w.finish();
}

fn encode_rigid_body(w: &mut Wr<'_>, rb: &RigidBody, v: Version) {
    w.i32(rb.id);
    w.f32s(&rb.position);
    w.f32s(&rb.orientation);
    if v.major < 3 {
        w.count(rb.markers.len());
        for m in &rb.markers {
            w.f32s(&m.position);
        }
        for m in &rb.markers {
            w.i32(m.id);
        }
        for m in &rb.markers {
            w.f32(m.size);
        }
    }
    w.f32(rb.mean_error);
    if v.at_least(2, 6) {
        w.i16(rb.params);
    }
}

fn encode_channels(w: &mut Wr<'_>, devs: &[AnalogDevice]) {
    for d in devs {
        w.i32(d.id);
        w.count(d.channels.len());
        for c in &d.channels {
            w.count(c.len());
            w.f32s(c);
        }
    }
}

/// Append a FRAMEOFDATA datagram (message 7) laid out for NatNet `version` (2.5 to 4.1; 4.1 writes every section's
/// byte count). Fields the version does not carry are left out.
pub fn encode_frame_of_data(
    frame: &FrameOfData,
    version: Version,
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    let v = version;
    if !v.is_supported() {
        return Err(EncodeError::UnsupportedVersion(v));
    }
    let mut w = Wr::begin(out, msg::FRAMEOFDATA);
    w.i32(frame.frame_number);
    w.section(v, frame.marker_sets.len(), |w| {
        for m in &frame.marker_sets {
            w.cstr(&m.name);
            w.count(m.markers.len());
            for p in &m.markers {
                w.f32s(p);
            }
        }
    });
    w.section(v, frame.unlabeled_markers.len(), |w| {
        for p in &frame.unlabeled_markers {
            w.f32s(p);
        }
    });
    w.section(v, frame.rigid_bodies.len(), |w| {
        for rb in &frame.rigid_bodies {
            encode_rigid_body(w, rb, v);
        }
    });
    if v.at_least(2, 1) {
        w.section(v, frame.skeletons.len(), |w| {
            for s in &frame.skeletons {
                w.i32(s.id);
                w.count(s.rigid_bodies.len());
                for rb in &s.rigid_bodies {
                    encode_rigid_body(w, rb, v);
                }
            }
        });
    }
    if v.at_least(4, 1) {
        w.section(v, frame.assets.len(), |w| {
            for a in &frame.assets {
                w.i32(a.id);
                w.count(a.rigid_bodies.len());
                for r in &a.rigid_bodies {
                    w.i32(r.id);
                    w.f32s(&r.position);
                    w.f32s(&r.orientation);
                    w.f32(r.mean_error);
                    w.i16(r.params);
                }
                w.count(a.markers.len());
                for m in &a.markers {
                    w.i32(m.id);
                    w.f32s(&m.position);
                    w.f32(m.size);
                    w.i16(m.params);
                    w.f32(m.residual);
                }
            }
        });
    }
    if v.at_least(2, 3) {
        w.section(v, frame.labeled_markers.len(), |w| {
            for m in &frame.labeled_markers {
                w.i32(m.id);
                w.f32s(&m.position);
                w.f32(m.size);
                if v.at_least(2, 6) {
                    w.i16(m.params);
                }
                if v.major >= 3 {
                    w.f32(m.residual);
                }
            }
        });
    }
    if v.at_least(2, 9) {
        w.section(v, frame.force_plates.len(), |w| {
            encode_channels(w, &frame.force_plates)
        });
    }
    if v.at_least(2, 11) {
        w.section(v, frame.devices.len(), |w| {
            encode_channels(w, &frame.devices)
        });
    }
    if v.major < 3 {
        w.f32(frame.software_latency);
    }
    w.u32(frame.timecode);
    w.u32(frame.timecode_sub);
    if v.at_least(2, 7) {
        w.b(&frame.timestamp.to_le_bytes());
    } else {
        w.f32(frame.timestamp as f32);
    }
    if v.major >= 3 {
        w.u64(frame.stamp_camera_mid_exposure);
        w.u64(frame.stamp_data_received);
        w.u64(frame.stamp_transmit);
    }
    if v.at_least(4, 1) {
        w.u32(frame.precision_timestamp_secs);
        w.u32(frame.precision_timestamp_frac_secs);
    }
    w.i16(frame.params);
    w.i32(0);
    w.finish()
}

fn encode_rigid_body_description(w: &mut Wr<'_>, d: &RigidBodyDescription, v: Version) {
    w.cstr(&d.name);
    w.i32(d.id);
    w.i32(d.parent_id);
    w.f32s(&d.offset);
    if v.major >= 3 {
        w.count(d.markers.len());
        for m in &d.markers {
            w.f32s(&m.offset);
        }
        for m in &d.markers {
            w.i32(m.active_label);
        }
        if v.major >= 4 {
            for m in &d.markers {
                w.cstr(&m.name);
            }
        }
    }
}

fn encode_description(w: &mut Wr<'_>, d: &DataDescription, v: Version) {
    match d {
        DataDescription::MarkerSet(m) => {
            w.cstr(&m.name);
            w.count(m.marker_names.len());
            for n in &m.marker_names {
                w.cstr(n);
            }
        }
        DataDescription::RigidBody(r) => encode_rigid_body_description(w, r, v),
        DataDescription::Skeleton(s) => {
            w.cstr(&s.name);
            w.i32(s.id);
            w.count(s.rigid_bodies.len());
            for r in &s.rigid_bodies {
                encode_rigid_body_description(w, r, v);
            }
        }
        DataDescription::ForcePlate(p) => {
            w.i32(p.id);
            w.cstr(&p.serial);
            w.f32s(&p.dimensions);
            w.f32s(&p.origin);
            for i in 0..FORCE_PLATE_CALIBRATION {
                w.f32(p.calibration.get(i).copied().unwrap_or(0.0));
            }
            w.f32s(&p.corners);
            w.i32(p.plate_type);
            w.i32(p.channel_data_type);
            w.count(p.channel_names.len());
            for n in &p.channel_names {
                w.cstr(n);
            }
        }
        DataDescription::Device(d) => {
            w.i32(d.id);
            w.cstr(&d.name);
            w.cstr(&d.serial);
            w.i32(d.device_type);
            w.i32(d.channel_data_type);
            w.count(d.channel_names.len());
            for n in &d.channel_names {
                w.cstr(n);
            }
        }
        DataDescription::Camera(c) => {
            w.cstr(&c.name);
            w.f32s(&c.position);
            w.f32s(&c.orientation);
        }
        DataDescription::Asset(a) => {
            w.cstr(&a.name);
            w.i32(a.asset_type);
            w.i32(a.id);
            w.count(a.rigid_bodies.len());
            for r in &a.rigid_bodies {
                encode_rigid_body_description(w, r, v);
            }
            w.count(a.markers.len());
            for m in &a.markers {
                w.cstr(&m.name);
                w.i32(m.id);
                w.f32s(&m.position);
                w.f32(m.size);
                w.i16(m.params);
            }
        }
        DataDescription::Unknown { bytes, .. } => w.b(bytes),
    }
}

fn description_kind(d: &DataDescription) -> i32 {
    match d {
        DataDescription::MarkerSet(_) => dataset::MARKER_SET,
        DataDescription::RigidBody(_) => dataset::RIGID_BODY,
        DataDescription::Skeleton(_) => dataset::SKELETON,
        DataDescription::ForcePlate(_) => dataset::FORCE_PLATE,
        DataDescription::Device(_) => dataset::DEVICE,
        DataDescription::Camera(_) => dataset::CAMERA,
        DataDescription::Asset(_) => dataset::ASSET,
        DataDescription::Unknown { kind, .. } => *kind,
    }
}

/// Append a MODELDEF datagram (message 5) for NatNet `version` (4.1 writes every dataset's byte count).
pub fn encode_model_def(
    defs: &[DataDescription],
    version: Version,
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    let v = version;
    if !v.is_supported() {
        return Err(EncodeError::UnsupportedVersion(v));
    }
    let mut w = Wr::begin(out, msg::MODELDEF);
    w.count(defs.len());
    for d in defs {
        w.i32(description_kind(d));
        if v.at_least(4, 1) {
            let at = w.out.len();
            w.i32(0);
            encode_description(&mut w, d, v);
            let size = (w.out.len() - at - 4) as i32;
            w.out[at..at + 4].copy_from_slice(&size.to_le_bytes());
        } else {
            encode_description(&mut w, d, v);
        }
    }
    w.finish()
}
