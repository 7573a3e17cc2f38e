//! The decoders: a server's or a client's datagram into a [`Message`]. Strict (every byte of a server message must
//! be explained) and never panicking: counts are checked against the bytes left before anything is allocated.

use crate::natnet::{
    AnalogDevice, Asset, AssetDescription, AssetMarker, AssetMarkerDescription, AssetRigidBody,
    CameraDescription, DataDescription, DecodeError, DeviceDescription, ForcePlateDescription,
    FrameOfData, LabeledMarker, MarkerSet, MarkerSetDescription, Message, RigidBody,
    RigidBodyDescription, RigidBodyMarker, RigidBodyMarkerDescription, Sender, ServerExtra,
    ServerInfo, Skeleton, SkeletonDescription, Version, msg,
};

use super::{FORCE_PLATE_CALIBRATION, NAME_LEN, SENDER_LEN, dataset};

type R<T> = Result<T, DecodeError>;

struct Rd<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Rd<'a> {
    fn left(&self) -> usize {
        self.b.len() - self.pos
    }

    fn take(&mut self, n: usize, what: &'static str) -> R<&'a [u8]> {
        if self.left() < n {
            return Err(DecodeError::Truncated {
                what,
                offset: self.pos,
                need: n,
                have: self.left(),
            });
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn arr<const N: usize>(&mut self, what: &'static str) -> R<[u8; N]> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u8(&mut self, what: &'static str) -> R<u8> {
        Ok(self.arr::<1>(what)?[0])
    }
    fn i16(&mut self, what: &'static str) -> R<i16> {
        Ok(i16::from_le_bytes(self.arr(what)?))
    }
    fn u16(&mut self, what: &'static str) -> R<u16> {
        Ok(u16::from_le_bytes(self.arr(what)?))
    }
    fn i32(&mut self, what: &'static str) -> R<i32> {
        Ok(i32::from_le_bytes(self.arr(what)?))
    }
    fn u32(&mut self, what: &'static str) -> R<u32> {
        Ok(u32::from_le_bytes(self.arr(what)?))
    }
    fn u64(&mut self, what: &'static str) -> R<u64> {
        Ok(u64::from_le_bytes(self.arr(what)?))
    }
    fn f32(&mut self, what: &'static str) -> R<f32> {
        Ok(f32::from_le_bytes(self.arr(what)?))
    }
    fn f64(&mut self, what: &'static str) -> R<f64> {
        Ok(f64::from_le_bytes(self.arr(what)?))
    }
    fn vec3(&mut self, what: &'static str) -> R<[f32; 3]> {
        let s = self.take(12, what)?;
        Ok([f(&s[0..4]), f(&s[4..8]), f(&s[8..12])])
    }
    fn quat(&mut self, what: &'static str) -> R<[f32; 4]> {
        let s = self.take(16, what)?;
        Ok([f(&s[0..4]), f(&s[4..8]), f(&s[8..12]), f(&s[12..16])])
    }

    /// A NUL-terminated string (the NUL is consumed).
    fn cstr(&mut self, what: &'static str) -> R<String> {
        let rest = &self.b[self.pos..];
        match rest.iter().position(|&c| c == 0) {
            Some(n) => {
                let s = String::from_utf8_lossy(&rest[..n]).into_owned();
                self.pos += n + 1;
                Ok(s)
            }
            None => Err(DecodeError::UnterminatedString {
                what,
                offset: self.pos,
            }),
        }
    }

    /// A count of elements of at least `min_size` bytes each, checked against the bytes left.
    fn count(&mut self, what: &'static str, min_size: usize) -> R<usize> {
        let offset = self.pos;
        let c = self.i32(what)?;
        let have = self.left();
        if c < 0 || (c as usize).saturating_mul(min_size.max(1)) > have {
            return Err(DecodeError::BadCount {
                what,
                count: i64::from(c),
                offset,
                have,
            });
        }
        Ok(c as usize)
    }
}

fn f(s: &[u8]) -> f32 {
    f32::from_le_bytes([s[0], s[1], s[2], s[3]])
}

/// The message id of a datagram, if it has a header.
pub fn peek_message_id(packet: &[u8]) -> Option<u16> {
    (packet.len() >= 4).then(|| u16::from_le_bytes([packet[0], packet[1]]))
}

fn header(packet: &[u8]) -> R<(u16, &[u8])> {
    if packet.len() < 4 {
        return Err(DecodeError::ShortHeader { len: packet.len() });
    }
    let id = u16::from_le_bytes([packet[0], packet[1]]);
    let declared = usize::from(u16::from_le_bytes([packet[2], packet[3]]));
    let actual = packet.len() - 4;
    if declared != actual {
        return Err(DecodeError::LengthMismatch {
            id,
            declared,
            actual,
        });
    }
    Ok((id, packet))
}

fn done(rd: &Rd<'_>, id: u16) -> R<()> {
    if rd.left() != 0 {
        return Err(DecodeError::TrailingBytes {
            id,
            offset: rd.pos,
            extra: rd.left(),
        });
    }
    Ok(())
}

/// Decode one NatNet datagram (header included). `version` is the server's NatNet version (from SERVERINFO); it
/// selects the frame and model-definition layout. Server messages must be explained to the last byte.
pub fn decode(packet: &[u8], version: Version) -> Result<Message, DecodeError> {
    let (id, packet) = header(packet)?;
    let mut rd = Rd { b: packet, pos: 4 };
    let payload_len = packet.len() - 4;
    let m = match id {
        msg::CONNECT => Message::Connect(client_sender(&mut rd)?),
        msg::DISCOVERY => Message::Discovery(client_sender(&mut rd)?),
        msg::SERVERINFO => Message::ServerInfo(server_info(&mut rd)?),
        msg::REQUEST => Message::Request(lossy_until_nul(rd.take(payload_len, "request")?)),
        msg::RESPONSE => Message::Response(rd.take(payload_len, "response")?.to_vec()),
        msg::MESSAGESTRING => {
            Message::MessageString(lossy_until_nul(rd.take(payload_len, "message")?))
        }
        // Client requests without content: clients differ in what they pad them with, so the payload is ignored.
        msg::REQUEST_MODELDEF => {
            rd.pos = packet.len();
            Message::RequestModelDef
        }
        msg::REQUEST_FRAMEOFDATA => {
            rd.pos = packet.len();
            Message::RequestFrameOfData
        }
        msg::KEEPALIVE => {
            rd.pos = packet.len();
            Message::KeepAlive
        }
        msg::DISCONNECT => {
            rd.pos = packet.len();
            Message::Disconnect
        }
        msg::DISCONNECTBYTIMEOUT => Message::DisconnectByTimeout,
        msg::UNRECOGNIZED_REQUEST => {
            rd.pos = packet.len();
            Message::UnrecognizedRequest
        }
        msg::ECHOREQUEST => Message::EchoRequest(rd.u64("echo request stamp")?),
        msg::ECHORESPONSE => Message::EchoResponse {
            request_stamp: rd.u64("echo request stamp")?,
            server_stamp: rd.u64("echo server stamp")?,
        },
        msg::MODELDEF => Message::ModelDef(model_def(&mut rd, version)?),
        msg::FRAMEOFDATA => {
            let mut frame = Box::<FrameOfData>::default();
            frame_of_data(&mut rd, version, &mut frame)?;
            Message::FrameOfData(frame)
        }
        _ => {
            rd.pos = packet.len();
            Message::Other { id, payload_len }
        }
    };
    done(&rd, id)?;
    Ok(m)
}

/// Decode a FRAMEOFDATA datagram (header included) into `out`, reusing its buffers. Returns the bytes consumed
/// (always the datagram length on success). A datagram with another message id is
/// [`DecodeError::UnexpectedMessage`]; use [`peek_message_id`] to dispatch first.
pub fn decode_frame_into(
    packet: &[u8],
    version: Version,
    out: &mut FrameOfData,
) -> Result<usize, DecodeError> {
    let (id, packet) = header(packet)?;
    if id != msg::FRAMEOFDATA {
        return Err(DecodeError::UnexpectedMessage { id });
    }
    let mut rd = Rd { b: packet, pos: 4 };
    out.clear();
    frame_of_data(&mut rd, version, out)?;
    done(&rd, id)?;
    Ok(rd.pos)
}

fn lossy_until_nul(b: &[u8]) -> String {
    let n = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..n]).into_owned()
}

fn fixed_name(b: &[u8]) -> String {
    lossy_until_nul(b)
}

/// CONNECT and DISCOVERY: the full sender block, or (as some clients send) just a NUL-terminated name.
fn client_sender(rd: &mut Rd<'_>) -> R<Sender> {
    if rd.left() >= SENDER_LEN {
        let name = fixed_name(rd.take(NAME_LEN, "sender name")?);
        let app_version = rd.arr::<4>("sender app version")?;
        let natnet_version = Version::from_bytes(rd.arr::<4>("sender NatNet version")?);
        rd.pos = rd.b.len();
        Ok(Sender {
            name,
            app_version,
            natnet_version,
        })
    } else {
        let name = lossy_until_nul(rd.take(rd.left(), "sender name")?);
        Ok(Sender {
            name,
            ..Sender::default()
        })
    }
}

fn server_info(rd: &mut Rd<'_>) -> R<ServerInfo> {
    let app_name = fixed_name(rd.take(NAME_LEN, "server name")?);
    let app_version = rd.arr::<4>("server app version")?;
    let natnet_version = Version::from_bytes(rd.arr::<4>("server NatNet version")?);
    let server = if rd.left() > 0 {
        Some(ServerExtra {
            high_res_clock_frequency: rd.u64("clock frequency")?,
            data_port: rd.u16("data port")?,
            is_multicast: rd.u8("multicast flag")? != 0,
            multicast_group: rd.arr::<4>("multicast group")?,
        })
    } else {
        None
    };
    Ok(ServerInfo {
        app_name,
        app_version,
        natnet_version,
        server,
    })
}

/// Runs `body` over one frame section: its count, then (4.1+) its byte count, which bounds the content and lets the
/// decoder skip extensions it does not know.
fn section<'a, T>(
    rd: &mut Rd<'a>,
    v: Version,
    what: &'static str,
    min_size: usize,
    mut body: impl FnMut(&mut Rd<'a>, usize) -> R<T>,
) -> R<T> {
    let count = rd.count(what, min_size)?;
    if v.at_least(4, 1) {
        let offset = rd.pos;
        let size = rd.i32("section byte count")?;
        if size < 0 || size as usize > rd.left() {
            return Err(DecodeError::SectionSize {
                what,
                offset,
                declared: i64::from(size),
                used: rd.left(),
            });
        }
        let end = rd.pos + size as usize;
        let mut sub = Rd {
            b: &rd.b[..end],
            pos: rd.pos,
        };
        let t = body(&mut sub, count).map_err(|e| match e {
            DecodeError::Truncated { offset: o, .. } if o <= end => DecodeError::SectionSize {
                what,
                offset,
                declared: i64::from(size),
                used: usize::MAX,
            },
            e => e,
        })?;
        rd.pos = end;
        Ok(t)
    } else {
        body(rd, count)
    }
}

fn rigid_body(rd: &mut Rd<'_>, v: Version) -> R<RigidBody> {
    let mut rb = RigidBody {
        id: rd.i32("rigid body id")?,
        position: rd.vec3("rigid body position")?,
        orientation: rd.quat("rigid body orientation")?,
        ..RigidBody::default()
    };
    if v.major < 3 {
        let per = if v.major >= 2 { 20 } else { 12 };
        let n = rd.count("rigid body marker", per)?;
        rb.markers.reserve(n);
        for _ in 0..n {
            rb.markers.push(RigidBodyMarker {
                position: rd.vec3("rigid body marker")?,
                ..Default::default()
            });
        }
        if v.major >= 2 {
            for m in rb.markers.iter_mut() {
                m.id = rd.i32("rigid body marker id")?;
            }
            for m in rb.markers.iter_mut() {
                m.size = rd.f32("rigid body marker size")?;
            }
        }
    }
    if v.major >= 2 {
        rb.mean_error = rd.f32("rigid body mean error")?;
    }
    if v.at_least(2, 6) {
        rb.params = rd.i16("rigid body params")?;
    }
    Ok(rb)
}

fn rigid_body_min_size(v: Version) -> usize {
    32 + if v.major >= 2 { 4 } else { 0 }
        + if v.at_least(2, 6) { 2 } else { 0 }
        + if v.major < 3 { 4 } else { 0 }
}

fn channels(rd: &mut Rd<'_>, what: &'static str, out: &mut Vec<AnalogDevice>, n: usize) -> R<()> {
    out.reserve(n);
    for _ in 0..n {
        let id = rd.i32(what)?;
        let nch = rd.count(what, 4)?;
        let mut chans = Vec::with_capacity(nch);
        for _ in 0..nch {
            let nf = rd.count(what, 4)?;
            let mut vals = Vec::with_capacity(nf);
            for _ in 0..nf {
                vals.push(rd.f32(what)?);
            }
            chans.push(vals);
        }
        out.push(AnalogDevice {
            id,
            channels: chans,
        });
    }
    Ok(())
}

fn frame_of_data(rd: &mut Rd<'_>, v: Version, fr: &mut FrameOfData) -> R<()> {
    if !v.is_supported() {
        return Err(DecodeError::UnsupportedVersion(v));
    }
    fr.frame_number = rd.i32("frame number")?;
    section(rd, v, "marker set", 5, |rd, n| {
        fr.marker_sets.reserve(n);
        for _ in 0..n {
            let name = rd.cstr("marker set name")?;
            let nm = rd.count("marker set marker", 12)?;
            let mut markers = Vec::with_capacity(nm);
            for _ in 0..nm {
                markers.push(rd.vec3("marker set marker")?);
            }
            fr.marker_sets.push(MarkerSet { name, markers });
        }
        Ok(())
    })?;
    section(rd, v, "unlabeled marker", 12, |rd, n| {
        fr.unlabeled_markers.reserve(n);
        for _ in 0..n {
            fr.unlabeled_markers.push(rd.vec3("unlabeled marker")?);
        }
        Ok(())
    })?;
    section(rd, v, "rigid body", rigid_body_min_size(v), |rd, n| {
        fr.rigid_bodies.reserve(n);
        for _ in 0..n {
            fr.rigid_bodies.push(rigid_body(rd, v)?);
        }
        Ok(())
    })?;
    if v.at_least(2, 1) {
        section(rd, v, "skeleton", 8, |rd, n| {
            fr.skeletons.reserve(n);
            for _ in 0..n {
                let id = rd.i32("skeleton id")?;
                let nb = rd.count("skeleton bone", rigid_body_min_size(v))?;
                let mut bones = Vec::with_capacity(nb);
                for _ in 0..nb {
                    bones.push(rigid_body(rd, v)?);
                }
                fr.skeletons.push(Skeleton {
                    id,
                    rigid_bodies: bones,
                });
            }
            Ok(())
        })?;
    }
    if v.at_least(4, 1) {
        section(rd, v, "asset", 12, |rd, n| {
            fr.assets.reserve(n);
            for _ in 0..n {
                let id = rd.i32("asset id")?;
                let nb = rd.count("asset rigid body", 38)?;
                let mut rbs = Vec::with_capacity(nb);
                for _ in 0..nb {
                    rbs.push(AssetRigidBody {
                        id: rd.i32("asset rigid body")?,
                        position: rd.vec3("asset rigid body")?,
                        orientation: rd.quat("asset rigid body")?,
                        mean_error: rd.f32("asset rigid body")?,
                        params: rd.i16("asset rigid body")?,
                    });
                }
                let nm = rd.count("asset marker", 26)?;
                let mut ms = Vec::with_capacity(nm);
                for _ in 0..nm {
                    ms.push(AssetMarker {
                        id: rd.i32("asset marker")?,
                        position: rd.vec3("asset marker")?,
                        size: rd.f32("asset marker")?,
                        params: rd.i16("asset marker")?,
                        residual: rd.f32("asset marker")?,
                    });
                }
                fr.assets.push(Asset {
                    id,
                    rigid_bodies: rbs,
                    markers: ms,
                });
            }
            Ok(())
        })?;
    }
    if v.at_least(2, 3) {
        let per = 20 + if v.at_least(2, 6) { 2 } else { 0 } + if v.major >= 3 { 4 } else { 0 };
        section(rd, v, "labeled marker", per, |rd, n| {
            fr.labeled_markers.reserve(n);
            for _ in 0..n {
                let mut m = LabeledMarker {
                    id: rd.i32("labeled marker id")?,
                    position: rd.vec3("labeled marker position")?,
                    size: rd.f32("labeled marker size")?,
                    ..Default::default()
                };
                if v.at_least(2, 6) {
                    m.params = rd.i16("labeled marker params")?;
                }
                if v.major >= 3 {
                    m.residual = rd.f32("labeled marker residual")?;
                }
                fr.labeled_markers.push(m);
            }
            Ok(())
        })?;
    }
    if v.at_least(2, 9) {
        section(rd, v, "force plate", 8, |rd, n| {
            channels(rd, "force plate", &mut fr.force_plates, n)
        })?;
    }
    if v.at_least(2, 11) {
        section(rd, v, "device", 8, |rd, n| {
            channels(rd, "device", &mut fr.devices, n)
        })?;
    }
    if v.major < 3 {
        fr.software_latency = rd.f32("software latency")?;
    }
    fr.timecode = rd.u32("timecode")?;
    fr.timecode_sub = rd.u32("timecode subframe")?;
    fr.timestamp = if v.at_least(2, 7) {
        rd.f64("timestamp")?
    } else {
        f64::from(rd.f32("timestamp")?)
    };
    if v.major >= 3 {
        fr.stamp_camera_mid_exposure = rd.u64("mid-exposure timestamp")?;
        fr.stamp_data_received = rd.u64("data-received timestamp")?;
        fr.stamp_transmit = rd.u64("transmit timestamp")?;
    }
    if v.at_least(4, 1) {
        fr.precision_timestamp_secs = rd.u32("precision timestamp")?;
        fr.precision_timestamp_frac_secs = rd.u32("precision timestamp fraction")?;
    }
    if v.major >= 3 {
        fr.params = rd.i16("frame params")?;
        // End-of-data tag (always 0 from Motive; its value carries no meaning).
        rd.i32("end-of-data tag")?;
    } else {
        // Motive 1.x (NatNet 2.x) counts the frame's tail short: the recorded 1.7/1.9 frames end two bytes into the
        // end-of-data tag, and the 1.5 frame ends right after the timestamp. Params (when present) and what is left
        // of the tag are taken as they come; nothing beyond the 4-byte tag is accepted.
        if rd.left() >= 2 {
            fr.params = rd.i16("frame params")?;
        }
        if rd.left() <= 4 {
            rd.take(rd.left(), "end-of-data tag")?;
        }
    }
    Ok(())
}

fn strings(rd: &mut Rd<'_>, what: &'static str, n: usize) -> R<Vec<String>> {
    let mut v = Vec::with_capacity(n);
    for _ in 0..n {
        v.push(rd.cstr(what)?);
    }
    Ok(v)
}

fn rigid_body_description(rd: &mut Rd<'_>, v: Version) -> R<RigidBodyDescription> {
    let mut d = RigidBodyDescription {
        name: if v.major >= 2 {
            rd.cstr("rigid body name")?
        } else {
            String::new()
        },
        id: rd.i32("rigid body id")?,
        parent_id: rd.i32("rigid body parent id")?,
        offset: rd.vec3("rigid body offset")?,
        markers: Vec::new(),
    };
    if v.major >= 3 {
        let per = 16 + if v.major >= 4 { 1 } else { 0 };
        let n = rd.count("rigid body description marker", per)?;
        d.markers.reserve(n);
        for _ in 0..n {
            d.markers.push(RigidBodyMarkerDescription {
                offset: rd.vec3("marker offset")?,
                ..Default::default()
            });
        }
        for m in d.markers.iter_mut() {
            m.active_label = rd.i32("marker active label")?;
        }
        if v.major >= 4 {
            for m in d.markers.iter_mut() {
                m.name = rd.cstr("marker name")?;
            }
        }
    }
    Ok(d)
}

fn description(rd: &mut Rd<'_>, v: Version, kind: i32, offset: usize) -> R<DataDescription> {
    Ok(match kind {
        dataset::MARKER_SET => {
            let name = rd.cstr("marker set name")?;
            let n = rd.count("marker set marker name", 1)?;
            DataDescription::MarkerSet(MarkerSetDescription {
                name,
                marker_names: strings(rd, "marker name", n)?,
            })
        }
        dataset::RIGID_BODY => DataDescription::RigidBody(rigid_body_description(rd, v)?),
        dataset::SKELETON => {
            let name = rd.cstr("skeleton name")?;
            let id = rd.i32("skeleton id")?;
            let n = rd.count("skeleton bone", 20)?;
            let mut rbs = Vec::with_capacity(n);
            for _ in 0..n {
                rbs.push(rigid_body_description(rd, v)?);
            }
            DataDescription::Skeleton(SkeletonDescription {
                name,
                id,
                rigid_bodies: rbs,
            })
        }
        dataset::FORCE_PLATE if v.major >= 3 => {
            let id = rd.i32("force plate id")?;
            let serial = rd.cstr("force plate serial")?;
            let dimensions = [rd.f32("force plate width")?, rd.f32("force plate length")?];
            let origin = rd.vec3("force plate origin")?;
            let mut calibration = Vec::with_capacity(FORCE_PLATE_CALIBRATION);
            for _ in 0..FORCE_PLATE_CALIBRATION {
                calibration.push(rd.f32("force plate calibration")?);
            }
            let mut corners = [0f32; 12];
            for c in corners.iter_mut() {
                *c = rd.f32("force plate corners")?;
            }
            let plate_type = rd.i32("force plate type")?;
            let channel_data_type = rd.i32("force plate channel type")?;
            let n = rd.count("force plate channel", 1)?;
            DataDescription::ForcePlate(ForcePlateDescription {
                id,
                serial,
                dimensions,
                origin,
                calibration,
                corners,
                plate_type,
                channel_data_type,
                channel_names: strings(rd, "channel name", n)?,
            })
        }
        dataset::DEVICE if v.major >= 3 => {
            let id = rd.i32("device id")?;
            let name = rd.cstr("device name")?;
            let serial = rd.cstr("device serial")?;
            let device_type = rd.i32("device type")?;
            let channel_data_type = rd.i32("device channel type")?;
            let n = rd.count("device channel", 1)?;
            DataDescription::Device(DeviceDescription {
                id,
                name,
                serial,
                device_type,
                channel_data_type,
                channel_names: strings(rd, "channel name", n)?,
            })
        }
        dataset::CAMERA if v.major >= 3 => DataDescription::Camera(CameraDescription {
            name: rd.cstr("camera name")?,
            position: rd.vec3("camera position")?,
            orientation: rd.quat("camera orientation")?,
        }),
        dataset::ASSET if v.at_least(4, 1) => {
            let name = rd.cstr("asset name")?;
            let asset_type = rd.i32("asset type")?;
            let id = rd.i32("asset id")?;
            let n = rd.count("asset rigid body", 20)?;
            let mut rbs = Vec::with_capacity(n);
            for _ in 0..n {
                rbs.push(rigid_body_description(rd, v)?);
            }
            let nm = rd.count("asset marker", 23)?;
            let mut markers = Vec::with_capacity(nm);
            for _ in 0..nm {
                markers.push(AssetMarkerDescription {
                    name: rd.cstr("asset marker name")?,
                    id: rd.i32("asset marker id")?,
                    position: rd.vec3("asset marker position")?,
                    size: rd.f32("asset marker size")?,
                    params: rd.i16("asset marker params")?,
                });
            }
            DataDescription::Asset(AssetDescription {
                name,
                asset_type,
                id,
                rigid_bodies: rbs,
                markers,
            })
        }
        _ if v.at_least(4, 1) => DataDescription::Unknown {
            kind,
            bytes: rd.take(rd.left(), "dataset")?.to_vec(),
        },
        _ => {
            return Err(DecodeError::UnknownDescription {
                kind,
                offset,
                version: v,
            });
        }
    })
}

fn model_def(rd: &mut Rd<'_>, v: Version) -> R<Vec<DataDescription>> {
    if !v.is_supported() {
        return Err(DecodeError::UnsupportedVersion(v));
    }
    let n = rd.count("dataset", 4)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let offset = rd.pos;
        let kind = rd.i32("dataset type")?;
        if v.at_least(4, 1) {
            let so = rd.pos;
            let size = rd.i32("dataset byte count")?;
            if size < 0 || size as usize > rd.left() {
                return Err(DecodeError::SectionSize {
                    what: "dataset",
                    offset: so,
                    declared: i64::from(size),
                    used: rd.left(),
                });
            }
            let end = rd.pos + size as usize;
            let mut sub = Rd {
                b: &rd.b[..end],
                pos: rd.pos,
            };
            out.push(description(&mut sub, v, kind, offset)?);
            rd.pos = end;
        } else {
            out.push(description(rd, v, kind, offset)?);
        }
    }
    Ok(out)
}
