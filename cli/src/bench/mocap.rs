//! `urcem bench mocap`: NatNet decode throughput and packet-arrival → `MocapFrame`-published latency (the
//! benchmark itself is in `harness`).

use std::path::PathBuf;

use anyhow::Context;
mod harness;

use harness::BenchConfig;

/// Arguments of `urcem bench mocap`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Decode iterations per frame kind.
    #[arg(long, default_value_t = 200_000)]
    iterations: usize,
    /// Frames measured for the latency.
    #[arg(long, default_value_t = 2000)]
    frames: usize,
    /// Streaming rate of the latency server, Hz.
    #[arg(long, default_value_t = 500.0)]
    rate_hz: f64,
    /// Rigid bodies in the synthetic 4.1 frame.
    #[arg(long, default_value_t = 32)]
    bodies: usize,
    /// A recorded Motive 3.0 frame, FRAMEOFDATA datagram (default: the one built in, from the NatNet fixtures).
    #[arg(long)]
    fixture: Option<PathBuf>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<u8> {
    let fixture = match &args.fixture {
        Some(path) => std::fs::read(path)
            .with_context(|| format!("reading the NatNet 3.0 fixture {}", path.display()))?,
        None => harness::MOTIVE_V3_FRAME.to_vec(),
    };
    let report = harness::run(&BenchConfig {
        iterations: args.iterations,
        frames: args.frames,
        rate_hz: args.rate_hz,
        bodies: args.bodies,
        fixture,
    })?;
    if args.json {
        println!("{}", report.to_json());
    } else {
        print!("{}", report.table());
    }
    Ok(0)
}
