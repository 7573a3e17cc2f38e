//! The mocap benchmark of `urcem bench mocap`: NatNet decode throughput and packet-arrival → `MocapFrame`-published
//! latency.
//!
//! Decode: the recorded Motive 3.0 frame (fixture) and a NatNet 4.1 frame with up to 32 rigid bodies, decoded in a
//! loop into a reused frame buffer, and with the ingest work on top (transform, roles, ages into a `MocapFrame`).
//! Latency: a NatNet server thread on loopback streams 4.1 frames (stamping CLOCK_MONOTONIC just before `send_to`)
//! to the real ingest path in this process (NatNet client → `Ingest` → iceoryx2 publish in a private domain); per
//! frame it records receive → published and send → published.

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use drivers::mocap::source::{Source, ingest_natnet};
use drivers::mocap::{Ingest, MocapConfig, NatNetSource, SourceConfig};
use drivers::natnet::{self, FrameOfData, Message, RigidBody, ServerExtra, ServerInfo, Version};
use serde::Serialize;
use serde_json::json;
use shm_types::clock::monotonic_ns;
use shm_types::frames::MocapFrame;

/// A real FRAMEOFDATA datagram recorded from OptiTrack Motive 2.1 (NatNet 3.0; one rigid body), from the fixtures
/// in `drivers/tests/fixtures/natnet/v3/` (python_natnet, BSD-3): the default input of the decode benchmark.
pub const MOTIVE_V3_FRAME: &[u8] =
    include_bytes!("../../../../drivers/tests/fixtures/natnet/v3/mocapframe_packet_v3.bin");
use shm_types::ipc::Domain;

/// Benchmark settings.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// Decode iterations per frame kind.
    pub iterations: usize,
    /// Frames measured for the latency.
    pub frames: usize,
    /// Streaming rate of the latency server, Hz.
    pub rate_hz: f64,
    /// Rigid bodies in the synthetic 4.1 frame (1..=32).
    pub bodies: usize,
    /// The recorded Motive 3.0 frame (a FRAMEOFDATA datagram).
    pub fixture: Vec<u8>,
}

/// Percentiles of a sample set: urcem's one definition ([`shm_types::stats`]).
pub use shm_types::stats::Summary as Pct;

fn pct(v: &mut [f64]) -> Pct {
    Pct::of(v)
}

fn synthetic_frame(bodies: usize, frame_number: i32) -> FrameOfData {
    FrameOfData {
        frame_number,
        rigid_bodies: (0..bodies as i32)
            .map(|i| {
                let a = i as f32 * 0.1;
                RigidBody {
                    mean_error: 0.0002,
                    ..RigidBody::new(i + 1, [a, 1.0, -a], [0.0, a.sin(), 0.0, a.cos()], true)
                }
            })
            .collect(),
        timestamp: f64::from(frame_number) / 240.0,
        ..FrameOfData::default()
    }
}

/// Decode throughput of one frame kind.
#[derive(Debug, Clone, Serialize)]
pub struct DecodeResult {
    /// Frame kind.
    pub name: String,
    /// Datagram size.
    pub bytes: usize,
    /// Decode time per packet, ns (per batch of 1000).
    pub decode_ns: Pct,
    /// Decode + ingest into a MocapFrame per packet, ns.
    pub ingest_ns: Pct,
    /// Decode throughput, packets/s.
    pub packets_per_s: f64,
}

/// Time `iterations` decodes in batches of 1000; per-packet ns from each batch.
fn bench_decode(
    name: &str,
    packet: &[u8],
    v: Version,
    iterations: usize,
    cfg: &MocapConfig,
) -> anyhow::Result<DecodeResult> {
    let mut f = FrameOfData::default();
    natnet::decode_frame_into(packet, v, &mut f)
        .with_context(|| format!("{name}: does not decode"))?;
    let session = drivers::natnet::client::Session::new(Some(v));
    let batch = 1000usize;
    let batches = iterations.div_ceil(batch).max(1);
    let mut per = Vec::with_capacity(batches);
    let t_all = Instant::now();
    for _ in 0..batches {
        let t = Instant::now();
        for _ in 0..batch {
            natnet::decode_frame_into(std::hint::black_box(packet), v, &mut f)?;
            std::hint::black_box(&f);
        }
        per.push(t.elapsed().as_nanos() as f64 / batch as f64);
    }
    let total = t_all.elapsed().as_secs_f64();
    let mut ingest = Ingest::new(cfg);
    let mut per_ingest = Vec::with_capacity(batches / 4 + 1);
    for _ in 0..(batches / 4).max(1) {
        let t = Instant::now();
        for k in 0..batch {
            natnet::decode_frame_into(std::hint::black_box(packet), v, &mut f)?;
            let info = ingest_natnet(&mut ingest, &session, &f, k as u64);
            std::hint::black_box(ingest.finish(
                info.frame_number,
                info.recv_ns,
                info.source_stamp_ns,
                k as u64,
            ));
        }
        per_ingest.push(t.elapsed().as_nanos() as f64 / batch as f64);
    }
    Ok(DecodeResult {
        name: name.to_string(),
        bytes: packet.len(),
        decode_ns: pct(&mut per),
        ingest_ns: pct(&mut per_ingest),
        packets_per_s: (batches * batch) as f64 / total,
    })
}

/// Loopback latency.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyResult {
    /// Packet received (after recv returns) → MocapFrame published, µs.
    pub recv_to_pub_us: Pct,
    /// Server send_to → MocapFrame published, µs.
    pub send_to_pub_us: Pct,
    /// Frames lost on the way.
    pub missed: usize,
}

fn bench_latency(args: &BenchConfig) -> anyhow::Result<LatencyResult> {
    let server = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0))?;
    let port = server.local_addr()?.port();
    server.set_read_timeout(Some(Duration::from_millis(1)))?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let (bodies, period) = (args.bodies, Duration::from_secs_f64(1.0 / args.rate_hz));
    let srv = std::thread::spawn(move || -> anyhow::Result<()> {
        let mut buf = vec![0u8; 2048];
        let mut client = None;
        let mut out = Vec::new();
        let mut n = 0;
        let mut next = Instant::now();
        while !stop2.load(Ordering::Relaxed) {
            if let Ok((len, src)) = server.recv_from(&mut buf) {
                match natnet::decode(&buf[..len], Version::V4_1) {
                    Ok(Message::Connect(_)) => {
                        out.clear();
                        natnet::encode_server_info(
                            &ServerInfo {
                                app_name: "bench".into(),
                                app_version: [0; 4],
                                natnet_version: Version::V4_1,
                                server: Some(ServerExtra {
                                    high_res_clock_frequency: 1_000_000_000,
                                    ..Default::default()
                                }),
                            },
                            &mut out,
                        );
                        server.send_to(&out, src)?;
                        client = Some(src);
                    }
                    Ok(Message::RequestModelDef) => {
                        out.clear();
                        natnet::encode_model_def(&[], Version::V4_1, &mut out)?;
                        server.send_to(&out, src)?;
                    }
                    _ => {}
                }
            }
            if let Some(c) = client
                && Instant::now() >= next
            {
                next += period;
                n += 1;
                let mut f = synthetic_frame(bodies, n);
                f.stamp_transmit = monotonic_ns();
                out.clear();
                natnet::encode_frame_of_data(&f, Version::V4_1, &mut out)?;
                // Stamp as late as possible: patch the transmit stamp right before sending.
                let at = out.len() - 4 - 2 - 8 - 8;
                out[at..at + 8].copy_from_slice(&monotonic_ns().to_le_bytes());
                server.send_to(&out, c)?;
            }
        }
        Ok(())
    });

    let domain = format!("benchmocap{}", std::process::id());
    let node = Domain::new(&domain)?.node("bench-mocap")?;
    let mut publisher = node.publisher::<MocapFrame>()?;
    let cfg = MocapConfig::for_source(SourceConfig::NatNet(NatNetSource {
        server: Ipv4Addr::LOCALHOST,
        command_port: port,
        multicast: None,
        assume_version: None,
    }));
    let mut src = Source::open(&cfg.source)?;
    let mut ingest = Ingest::new(&cfg);
    let mut recv_pub = Vec::with_capacity(args.frames);
    let mut send_pub = Vec::with_capacity(args.frames);
    let deadline =
        Instant::now() + Duration::from_secs_f64(10.0 + 2.0 * args.frames as f64 / args.rate_hz);
    let mut last_frame = 0u64;
    let mut missed = 0usize;
    let warmup = 50;
    let mut seen = 0usize;
    while recv_pub.len() < args.frames && Instant::now() < deadline {
        let Source::NatNet(client) = &mut src else {
            bail!("NatNet source expected")
        };
        let Some(r) = client.poll(Duration::from_millis(100))? else {
            continue;
        };
        let sent_ns = r.frame.stamp_transmit;
        let info = ingest_natnet(&mut ingest, r.session, r.frame, r.recv_ns);
        let now = monotonic_ns();
        let frame = ingest.finish(info.frame_number, info.recv_ns, info.source_stamp_ns, now);
        publisher
            .publish(frame)
            .map_err(|e| anyhow::anyhow!("publish: {e}"))?;
        let done = monotonic_ns();
        seen += 1;
        if last_frame != 0 && info.frame_number > last_frame + 1 {
            missed += (info.frame_number - last_frame - 1) as usize;
        }
        last_frame = info.frame_number;
        if seen > warmup {
            recv_pub.push((done - info.recv_ns) as f64 / 1000.0);
            send_pub.push(done.saturating_sub(sent_ns) as f64 / 1000.0);
        }
    }
    stop.store(true, Ordering::Relaxed);
    srv.join()
        .map_err(|_| anyhow::anyhow!("server thread panicked"))??;
    if recv_pub.is_empty() {
        bail!("no frames received from the loopback NatNet server");
    }
    Ok(LatencyResult {
        recv_to_pub_us: pct(&mut recv_pub),
        send_to_pub_us: pct(&mut send_pub),
        missed,
    })
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Settings echoed.
    pub iterations: usize,
    /// Latency frames.
    pub frames: usize,
    /// Rate (Hz).
    pub rate_hz: f64,
    /// Bodies in the 4.1 frame.
    pub bodies: usize,
    /// CPUs available.
    pub cpus: usize,
    /// Decode results.
    pub decode: Vec<DecodeResult>,
    /// Latency.
    pub latency: LatencyResult,
}

/// Run the benchmark.
pub fn run(args: &BenchConfig) -> anyhow::Result<BenchReport> {
    if args.iterations == 0 || args.frames == 0 {
        bail!("--iterations and --frames must be at least 1");
    }
    if !(1..=shm_types::frames::MAX_BODIES).contains(&args.bodies) {
        bail!(
            "--bodies must be within 1..={}, got {}",
            shm_types::frames::MAX_BODIES,
            args.bodies
        );
    }
    if !(1.0..=10_000.0).contains(&args.rate_hz) {
        bail!("--rate-hz must be within 1..=10000, got {}", args.rate_hz);
    }
    let cfg = MocapConfig::for_source(SourceConfig::NatNet(NatNetSource {
        server: Ipv4Addr::LOCALHOST,
        command_port: natnet::COMMAND_PORT,
        multicast: None,
        assume_version: None,
    }));
    let mut v41 = Vec::new();
    natnet::encode_frame_of_data(&synthetic_frame(args.bodies, 1), Version::V4_1, &mut v41)?;
    let decode = vec![
        bench_decode(
            "Motive 2.1 / NatNet 3.0 fixture frame (1 body, 11 markers)",
            &args.fixture,
            Version::V3_0,
            args.iterations,
            &cfg,
        )?,
        bench_decode(
            &format!("NatNet 4.1 frame, {} bodies", args.bodies),
            &v41,
            Version::V4_1,
            args.iterations,
            &cfg,
        )?,
    ];
    let latency = bench_latency(args)?;
    Ok(BenchReport {
        iterations: args.iterations,
        frames: args.frames,
        rate_hz: args.rate_hz,
        bodies: args.bodies,
        cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
        decode,
        latency,
    })
}

impl BenchReport {
    /// One JSON object.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "config": {"iterations": self.iterations, "latency_frames": self.frames, "rate_hz": self.rate_hz,
                       "bodies": self.bodies, "cpus": self.cpus, "transport": "UDP unicast on loopback, NatNet 4.1"},
            "decode": self.decode,
            "latency_us": {"recv_to_published": self.latency.recv_to_pub_us,
                           "send_to_published": self.latency.send_to_pub_us, "missed_frames": self.latency.missed},
        })
    }

    /// A table for people.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "mocap bench: {} decode iterations per frame, {} latency frames at {} Hz, {} CPUs",
            self.iterations, self.frames, self.rate_hz, self.cpus
        );
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "{:<58} {:>6} {:>12} {:>9} {:>9} {:>15}",
            "decode (into a reused frame)",
            "bytes",
            "packets/s",
            "p50 ns",
            "p99 ns",
            "+ingest p50 ns"
        );
        for d in &self.decode {
            let _ = writeln!(
                s,
                "{:<58} {:>6} {:>12.0} {:>9.0} {:>9.0} {:>15.0}",
                d.name, d.bytes, d.packets_per_s, d.decode_ns.p50, d.decode_ns.p99, d.ingest_ns.p50
            );
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "latency, NatNet 4.1 over loopback UDP → client → Ingest → iceoryx2 publish ({} frames, {} missed)",
            self.latency.recv_to_pub_us.n, self.latency.missed
        );
        let _ = writeln!(
            s,
            "{:<42} {:>9} {:>9} {:>9}",
            "", "p50 µs", "p99 µs", "max µs"
        );
        for (name, p) in [
            (
                "packet received → MocapFrame published",
                self.latency.recv_to_pub_us,
            ),
            (
                "server send_to → MocapFrame published",
                self.latency.send_to_pub_us,
            ),
        ] {
            let _ = writeln!(
                s,
                "{:<42} {:>9.1} {:>9.1} {:>9.1}",
                name, p.p50, p.p99, p.max
            );
        }
        s
    }
}
