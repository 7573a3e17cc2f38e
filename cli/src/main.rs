//! `urcem`: the user's front door. Each subcommand lives in a module of its own.

use clap::{Parser, Subcommand};

mod bench;
mod check_config;
mod demo;
mod episode;
mod fit_collision;
mod grip;
mod operator;
mod ops;
mod plan;
mod record;
mod replay;
mod report;
mod task;
mod up;

/// urcem: a sampling-based model-predictive controller for a UR5e.
#[derive(Debug, Parser)]
#[command(name = "urcem", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario end to end against the simulated arm (urcem-sim, -mocap, -servo, -planner).
    Demo(demo::Args),
    /// One episode of a scene in this process, faster than real time (planner, servo tick, simulated arm).
    Episode(episode::Args),
    /// Plan offline for a scene and write the trajectory, a plot and a summary.
    Plan(plan::Args),
    /// Benchmarks: ipc, planner, servo, reaction, mocap, episode, compare, faults, precision, task, load.
    Bench(bench::Args),
    /// Record every urcem topic into an MCAP file.
    Record(record::Args),
    /// Summary table and plots from an MCAP recording.
    Report(report::Args),
    /// Republish recorded frames into shared memory.
    Replay(replay::Args),
    /// Validate config files before a start.
    CheckConfig(check_config::Args),
    /// Fit the planner's collision capsules to the official meshes (URDF) or a tool's shapes, and write them.
    FitCollision(fit_collision::Args),
    /// Start the stack as a service (with --sim, against urcem-sim) and keep it running, accepting tasks.
    Up(up::Args),
    /// Send the running controller a task (goto, sequence, follow, hold, cancel) or show the tasks' status.
    Task(task::Args),
    /// Acknowledge urcem-servo's fault: resume once nothing blocks motion (unlocks a protective stop when allowed).
    Ack(operator::Args),
    /// Operator stop: urcem-servo stops the arm and holds it until `urcem ack`.
    Stop(operator::Args),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::Episode(a) => episode::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Record(a) => record::run(a),
        Command::Report(a) => report::run(a),
        Command::Replay(a) => replay::run(a),
        Command::CheckConfig(a) => check_config::run(a),
        Command::FitCollision(a) => fit_collision::run(a),
        Command::Up(a) => up::run(a),
        Command::Task(a) => task::run(a),
        Command::Ack(a) => operator::run_ack(a),
        Command::Stop(a) => operator::run_stop(a),
    };
    match result {
        Ok(code) => std::process::ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
