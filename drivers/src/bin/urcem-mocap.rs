//! `urcem-mocap`: motion capture (OptiTrack NatNet or VRPN) → `MocapFrame` in the robot base frame.
//!
//! Production: `urcem-mocap --config config/mocap.toml` publishes `MocapFrame` and `MocapStatus` over iceoryx2 in
//! the config's domain. Lab bring-up: `--natnet HOST[:PORT]` or `--vrpn DEVICE@HOST[:PORT]` (or
//! `DEVICE@tcp://HOST:PORT`) with `--print` (JSON lines on stdout); `--replay CAPTURE` feeds a pcap/pcapng capture
//! through the same parsers; `calibrate POINTS.csv` fits the mocap → robot transform.
//!
//! SIGINT/SIGTERM end it cleanly (exit 0) within one status period. Under systemd (`Type=notify`) it sends
//! `READY=1` once the source's socket is bound and the publishers exist, and `WATCHDOG=1` about once a second from
//! its loop (`shm_types::sd_notify`).

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use drivers::mocap::pcap::{self, Payload};
use drivers::mocap::source::{self, FrameInfo, Source, SourceCounters};
use drivers::mocap::{self, Ingest, MocapConfig, NatNetSource, SourceConfig};
use drivers::natnet::{self, client::Outcome, client::Session as NatNetSession};
use drivers::vrpn::{self, Event, StreamDecoder};
use shm_types::clock::monotonic_ns;
use shm_types::frames::{MocapFrame, MocapStatus};
use shm_types::ipc::{Domain, Publisher};
use shm_types::sd_notify::{Notifier, WatchdogPinger};
use shm_types::signals::StopFlag;
use std::collections::HashMap;
use std::io::Write;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(
    name = "urcem-mocap",
    version,
    about = "Motion capture (NatNet / VRPN) → MocapFrame in the robot base frame"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    /// Configuration (TOML): source, transform, health, body roles, iceoryx2 domain. With it, frames are published.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Lab bring-up: NatNet server (Motive) HOST or HOST:COMMAND_PORT, unicast unless --multicast.
    #[arg(long, value_name = "HOST[:PORT]", conflicts_with_all = ["vrpn", "replay"])]
    natnet: Option<String>,
    /// NatNet multicast: join this group's data port (239.255.42.99:1511 unless --group / --data-port).
    #[arg(long, requires = "natnet")]
    multicast: bool,
    /// Local interface address to join the multicast group on.
    #[arg(long, value_name = "IP", default_value = "0.0.0.0")]
    interface: Ipv4Addr,
    /// Lab bring-up: VRPN DEVICE@HOST or DEVICE@HOST:PORT (callback mode, UDP) or DEVICE@tcp://HOST:PORT (TCP only); DEVICE may be
    /// a comma-separated list, or * for every device.
    #[arg(long, value_name = "TARGET", conflicts_with = "replay")]
    vrpn: Option<String>,
    /// Replay a pcap/pcapng capture of NatNet or VRPN traffic through the same parsers.
    #[arg(long, value_name = "FILE")]
    replay: Option<PathBuf>,
    /// NatNet version to decode frames with before (or without) a SERVERINFO in the stream, e.g. 3.0.
    #[arg(long, value_name = "X.Y")]
    natnet_version: Option<String>,
    /// Lab bring-up: apply Motive's Y-up → Z-up rotation (no other transform).
    #[arg(long)]
    y_up: bool,
    /// Print every frame as a JSON line on stdout.
    #[arg(long)]
    print: bool,
    /// Stop after this many seconds (of capture time when replaying).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Validate the configuration and exit.
    #[arg(long, requires = "config")]
    check: bool,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Fit the mocap → robot base transform to point pairs (CSV: mocap x,y,z, robot x,y,z in m; ≥ 4 pairs).
    Calibrate {
        /// The CSV file.
        points: PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("urcem-mocap: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn parse_host_port(s: &str, default_port: u16) -> Result<(Ipv4Addr, u16)> {
    let (h, p) = match s.rsplit_once(':') {
        Some((h, p)) => (
            h,
            p.parse::<u16>()
                .with_context(|| format!("--natnet {s}: port is not a number"))?,
        ),
        None => (s, default_port),
    };
    let ip = match h.parse::<Ipv4Addr>() {
        Ok(ip) => ip,
        Err(_) => std::net::ToSocketAddrs::to_socket_addrs(&(h, p))
            .with_context(|| format!("--natnet {s}: cannot resolve {h}"))?
            .find_map(|a| match a {
                std::net::SocketAddr::V4(a) => Some(*a.ip()),
                _ => None,
            })
            .with_context(|| format!("--natnet {s}: {h} has no IPv4 address"))?,
    };
    Ok((ip, p))
}

fn run(cli: Cli) -> Result<()> {
    if let Some(Cmd::Calibrate { points }) = &cli.cmd {
        return calibrate(points);
    }
    let natnet_version = match &cli.natnet_version {
        Some(v) => Some(
            parse_version(v)
                .with_context(|| format!("--natnet-version {v}: expected 2.5 to 4.1"))?,
        ),
        None => None,
    };
    let mut cfg = match &cli.config {
        Some(p) => MocapConfig::load(p)?,
        None => MocapConfig::for_source(SourceConfig::NatNet(NatNetSource {
            server: Ipv4Addr::LOCALHOST,
            command_port: natnet::COMMAND_PORT,
            multicast: None,
            assume_version: None,
        })),
    };
    if cli.check {
        println!(
            "{}: ok ({} bodies, domain {})",
            cli.config
                .as_ref()
                .map_or(String::new(), |p| p.display().to_string()),
            cfg.bodies.len(),
            cfg.domain
        );
        return Ok(());
    }
    if let Some(n) = &cli.natnet {
        let (server, command_port) = parse_host_port(n, natnet::COMMAND_PORT)?;
        let multicast =
            cli.multicast
                .then_some((natnet::MULTICAST_GROUP, natnet::DATA_PORT, cli.interface));
        cfg.source = SourceConfig::NatNet(NatNetSource {
            server,
            command_port,
            multicast,
            assume_version: natnet_version,
        });
    } else if let Some(v) = &cli.vrpn {
        cfg.source = SourceConfig::Vrpn(v.parse()?);
    } else if cli.config.is_none() && cli.replay.is_none() {
        bail!(
            "nothing to connect to: give --config FILE, --natnet HOST, --vrpn DEVICE@HOST or --replay FILE"
        );
    }
    if cli.config.is_none() && cli.y_up {
        cfg.transform.y_up_to_z_up = true;
    }
    if cli.config.is_none() && !cli.print {
        bail!("nothing to do: give --print (lab bring-up) or --config FILE (publishes MocapFrame)");
    }
    // SIGINT/SIGTERM: the loops check it at least once per status period.
    let stop = StopFlag::install()?;
    let mut out = Output::new(&cfg, cli.config.is_some(), cli.print)?;
    let mut ingest = Ingest::new(&cfg);
    match &cli.replay {
        Some(path) => replay(
            path,
            natnet_version,
            &mut ingest,
            &mut out,
            cli.duration,
            &stop,
        ),
        None => live(&cfg, &mut ingest, &mut out, cli.duration, &stop),
    }
}

fn parse_version(s: &str) -> Option<natnet::Version> {
    let mut it = s.split('.').map(|p| p.parse::<u8>());
    let v = natnet::Version::new(it.next()?.ok()?, it.next().unwrap_or(Ok(0)).ok()?, 0, 0);
    v.is_supported().then_some(v)
}

/// Where frames go: iceoryx2 publishers and/or JSON lines.
struct Output {
    frames: Option<Publisher<MocapFrame>>,
    status: Option<Publisher<MocapStatus>>,
    _node: Option<shm_types::ipc::Node>,
    print: bool,
    stdout: std::io::BufWriter<std::io::Stdout>,
    last_publish_ns: u64,
    last_packet_ns: u64,
}

impl Output {
    fn new(cfg: &MocapConfig, publish: bool, print: bool) -> Result<Output> {
        let (node, frames, status) = if publish {
            let domain = Domain::new(&cfg.domain)?;
            let node = domain.node("urcem-mocap")?;
            let f = node.publisher::<MocapFrame>()?;
            let s = node.publisher::<MocapStatus>()?;
            tracing::info!(domain = %cfg.domain, "publishing urcem/mocap and urcem/status/mocap");
            (Some(node), Some(f), Some(s))
        } else {
            (None, None, None)
        };
        Ok(Output {
            frames,
            status,
            _node: node,
            print,
            stdout: std::io::BufWriter::new(std::io::stdout()),
            last_publish_ns: 0,
            last_packet_ns: 0,
        })
    }

    fn emit(
        &mut self,
        ingest: &Ingest,
        frame: &MocapFrame,
        c: SourceCounters,
        recv_ns: u64,
        now_ns: u64,
    ) -> Result<()> {
        if let Some(p) = &mut self.frames {
            let mut f = *frame;
            f.header.stamp_ns = recv_ns;
            p.publish(&f)
                .map_err(|e| anyhow::anyhow!("publish MocapFrame: {e}"))?;
        }
        let latency_ns = monotonic_ns().saturating_sub(recv_ns);
        if let Some(p) = &mut self.status {
            let mut s = ingest.status(
                c.drops,
                c.parse_errors,
                c.reconnects,
                latency_ns,
                now_ns.saturating_sub(self.last_packet_ns),
            );
            s.header.stamp_ns = monotonic_ns();
            p.publish(&s)
                .map_err(|e| anyhow::anyhow!("publish MocapStatus: {e}"))?;
        }
        self.last_publish_ns = now_ns;
        if self.print {
            let bodies: Vec<serde_json::Value> = frame
                .bodies()
                .iter()
                .map(|b| {
                    serde_json::json!({
                        "id": b.id, "name": b.name_str(), "pos": b.pos, "quat_wxyz": b.quat, "valid": b.is_valid(),
                        "age_ns": if b.age_ns == u64::MAX { serde_json::Value::Null } else { b.age_ns.into() },
                    })
                })
                .collect();
            let line = serde_json::json!({
                "frame": frame.frame_number, "recv_ns": recv_ns, "source_stamp_ns": frame.header.source_stamp_ns,
                "bodies": bodies,
            });
            writeln!(self.stdout, "{line}")?;
            self.stdout.flush()?;
        }
        Ok(())
    }
}

fn live(
    cfg: &MocapConfig,
    ingest: &mut Ingest,
    out: &mut Output,
    duration: Option<f64>,
    stop: &StopFlag,
) -> Result<()> {
    let notifier = Notifier::from_env().context("connecting to NOTIFY_SOCKET")?;
    let mut src = Source::open(&cfg.source).context("opening the mocap source")?;
    // Bound and publishing from here on (a quiet source is re-published every status period).
    let _ = notifier.ready();
    let mut pinger = WatchdogPinger::new(&notifier);
    let end = duration.map(|d| Instant::now() + Duration::from_secs_f64(d.max(0.0)));
    let period = cfg.health.status_period_ns;
    loop {
        pinger.tick(&notifier, monotonic_ns());
        if stop.is_set() {
            let _ = notifier.stopping();
            tracing::info!("signal: stopping");
            return Ok(());
        }
        let now = Instant::now();
        let wait = match end {
            Some(e) if now >= e => return Ok(()),
            Some(e) => (e - now).min(Duration::from_nanos(period)),
            None => Duration::from_nanos(period),
        };
        match src.next_into(ingest, wait)? {
            Some(FrameInfo {
                frame_number,
                recv_ns,
                source_stamp_ns,
            }) => {
                out.last_packet_ns = recv_ns;
                let now_ns = monotonic_ns();
                let frame = *ingest.finish(frame_number, recv_ns, source_stamp_ns, now_ns);
                out.emit(ingest, &frame, src.counters(), recv_ns, now_ns)?;
            }
            None => {
                let now_ns = monotonic_ns();
                if now_ns.saturating_sub(out.last_publish_ns) >= period {
                    // Quiet source: re-publish with ages and validity brought up to date.
                    let frame = *ingest.refresh(now_ns);
                    out.emit(ingest, &frame, src.counters(), now_ns, now_ns)?;
                }
            }
        }
    }
}

fn replay(
    path: &std::path::Path,
    natnet_version: Option<natnet::Version>,
    ingest: &mut Ingest,
    out: &mut Output,
    duration: Option<f64>,
    stop: &StopFlag,
) -> Result<()> {
    let (packets, stats) = pcap::read_capture_file(path)?;
    let is_vrpn = packets.iter().any(
        |p| matches!(&p.payload, Payload::Tcp { data, .. } if data.starts_with(vrpn::COOKIE_MAGIC)),
    );
    let t0 = packets.first().map_or(0, |p| p.ts_ns);
    let end = duration.map(|d| t0 + (d.max(0.0) * 1e9) as u64);
    let mut c = SourceCounters::default();
    let mut frames = 0u64;
    if is_vrpn {
        let mut streams: HashMap<(SocketAddrV4, SocketAddrV4), (StreamDecoder, vrpn::Session)> =
            HashMap::new();
        let mut count = 0u64;
        for p in &packets {
            if end.is_some_and(|e| p.ts_ns > e) || stop.is_set() {
                break;
            }
            let mut updated = Vec::new();
            match &p.payload {
                Payload::Tcp { src, dst, data } => {
                    let (d, s) = streams
                        .entry((*src, *dst))
                        .or_insert_with(|| (StreamDecoder::new(), vrpn::Session::new(&[])));
                    d.push(data);
                    loop {
                        match d.next_message() {
                            Ok(Some(m)) => {
                                if let Ok(Event::Pose(i)) = s.handle(m) {
                                    updated.push(i);
                                }
                            }
                            Ok(None) => break,
                            Err(_) => {
                                c.parse_errors += 1;
                                break;
                            }
                        }
                    }
                    if !updated.is_empty() {
                        count += 1;
                        ingest.begin(None);
                        let stamp = source::ingest_vrpn(ingest, s.sensors(), &updated, p.ts_ns);
                        let frame = *ingest.finish(count, p.ts_ns, stamp, p.ts_ns);
                        out.emit(ingest, &frame, c, p.ts_ns, p.ts_ns)?;
                        frames += 1;
                    }
                }
                Payload::Udp { data, .. } => {
                    for (_, (_, s)) in streams.iter_mut() {
                        updated.clear();
                        for m in vrpn::split_datagram(data) {
                            match m {
                                Ok(m) => {
                                    if let Ok(Event::Pose(i)) = s.handle(m) {
                                        updated.push(i);
                                    }
                                }
                                Err(_) => c.parse_errors += 1,
                            }
                        }
                        if !updated.is_empty() {
                            count += 1;
                            ingest.begin(None);
                            let stamp = source::ingest_vrpn(ingest, s.sensors(), &updated, p.ts_ns);
                            let frame = *ingest.finish(count, p.ts_ns, stamp, p.ts_ns);
                            out.emit(ingest, &frame, c, p.ts_ns, p.ts_ns)?;
                            frames += 1;
                        }
                    }
                }
            }
        }
    } else {
        let mut s = NatNetSession::new(natnet_version);
        for p in &packets {
            if end.is_some_and(|e| p.ts_ns > e) || stop.is_set() {
                break;
            }
            let Payload::Udp { data, .. } = &p.payload else {
                continue;
            };
            match s.handle(data) {
                Outcome::Frame(_) => {}
                Outcome::Error(_) => {
                    c.parse_errors += 1;
                    c.drops += 1;
                    continue;
                }
                Outcome::NoVersion => {
                    c.drops += 1;
                    continue;
                }
                _ => continue,
            }
            let info = source::ingest_natnet(ingest, &s, s.last_frame(), p.ts_ns);
            let frame = *ingest.finish(info.frame_number, p.ts_ns, info.source_stamp_ns, p.ts_ns);
            out.emit(ingest, &frame, c, p.ts_ns, p.ts_ns)?;
            frames += 1;
        }
    }
    tracing::info!(
        file = %path.display(),
        protocol = if is_vrpn { "VRPN" } else { "NatNet" },
        capture_frames = stats.frames,
        skipped = stats.skipped,
        frames,
        parse_errors = c.parse_errors,
        "replay done"
    );
    Ok(())
}

fn calibrate(points: &std::path::Path) -> Result<()> {
    let file = points.display().to_string();
    let text = shm_types::config_error::read(points)?;
    let pairs = mocap::read_points_csv(&file, &text)?;
    let c =
        mocap::calibrate(&pairs).with_context(|| format!("{file}: {} point pairs", pairs.len()))?;
    let (t, q) = c.transform.to_parts();
    // `+ 0.0` prints −0 as 0.
    let tidy = |v: f64| (v * 1e9).round() / 1e9 + 0.0;
    let (t, q) = (t.map(tidy), q.map(tidy));
    println!(
        "# urcem-mocap calibrate {file}: {} point pairs",
        pairs.len()
    );
    println!(
        "# RMS residual {:.4} m, max {:.4} m (pair {})",
        c.rms,
        c.max.0,
        c.max.1 + 1
    );
    for (i, r) in c.residuals.iter().enumerate() {
        println!("#   pair {:>3}: residual {:.4} m", i + 1, r);
    }
    println!(
        "# paste into the mocap config (the points are raw mocap coordinates, so no Y-up rotation on top):"
    );
    println!("[transform]");
    println!("y_up_to_z_up = false");
    println!("translation = [{:.6}, {:.6}, {:.6}]", t[0], t[1], t[2]);
    println!(
        "rotation = [{:.9}, {:.9}, {:.9}, {:.9}]",
        q[0], q[1], q[2], q[3]
    );
    Ok(())
}
