//! `urcem bench ...`: benchmarks that print median/p99/max and their configuration.

mod compare;
mod episode;
mod faults;
mod ipc;
mod load;
mod mocap;
mod planner;
mod precision;
mod reaction;
mod reaction_truth;
mod servo;
pub mod stats;
mod task;

/// Which benchmark to run.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Debug, clap::Subcommand)]
enum Which {
    /// One-way JointState latency between two processes over iceoryx2.
    Ipc(ipc::Args),
    /// MPC-style planner ticks on a scene (and `--sweep` for the thesis' performance study).
    Planner(planner::Args),
    /// The 125 Hz servo loop against urcem-sim: period error, overruns, command latency.
    Servo(servo::Args),
    /// Obstacle-to-command reaction latency, end to end.
    Reaction(reaction::Args),
    /// Mocap decode throughput and packet-to-frame latency.
    Mocap(mocap::Args),
    /// Episodes in one process: simulated seconds per wall-clock second.
    Episode(episode::Args),
    /// CEM, iCEM and MPPI side by side: lock-step episodes over scenes × methods × seeds × a parameter grid.
    Compare(compare::Args),
    /// The fault-injection suite against urcem-sim: detection, stopping time and distance, resumption on ack.
    Faults(faults::Args),
    /// Goal precision per scene and seed: the truth's final pose error at tight tolerances, time to goal against
    /// the old tolerances.
    Precision(precision::Args),
    /// Task round trip on `urcem up --sim`: a published task to the first servo command of it (p50/p99/max).
    Task(task::Args),
    /// `urcem demo` beside busy loops, with and without the stack's real-time scheduling: servo period error p99,
    /// overruns, planner tick p99 per run.
    Load(load::Args),
}

pub fn run(args: Args) -> anyhow::Result<u8> {
    match args.which {
        Which::Ipc(a) => ipc::run(a),
        Which::Planner(a) => planner::run(a),
        Which::Servo(a) => servo::run(a),
        Which::Reaction(a) => reaction::run(a),
        Which::Mocap(a) => mocap::run(a),
        Which::Episode(a) => episode::run(a),
        Which::Compare(a) => compare::run(a),
        Which::Faults(a) => faults::run(a),
        Which::Precision(a) => precision::run(a),
        Which::Task(a) => task::run(a),
        Which::Load(a) => load::run(a),
    }
}
