//! `urcem report FILE.mcap [--out DIR] [--json]`: the summary table and PNG plots of a run, from its recording
//! alone (the raw `/urcem/...` frame channels; see `urcem record`).
//!
//! Collisions, mesh clearance and the simulated controller's protective stops come from `/urcem/truth` (urcem-sim's
//! `WorldTruth`) when the recording has it; a recording without it (a real arm, or urcem-sim without `--domain`)
//! says so and reports no collision count. The planner's own figures are reported as what they are: planned.
//!
//! The computation is [`analyze`]; [`print_table`] and
//! [`write_plots`] present it. A recording cut off by SIGKILL is reported up to its last complete chunk.
//!
//! - `analysis`: reading the MCAP into the [`Summary`](analysis::Summary) and the plots' time series.
//! - `table`: the summary as printed text.
//! - `plots`: the PNG plots (plotters).

mod analysis;
mod plots;
mod table;

use std::path::PathBuf;

use anyhow::Context as _;
use sim_backend::world::Scene;

use crate::ops::reader;

pub(crate) use analysis::analyze;
use plots::write_plots;
pub(crate) use plots::{Area, legend, line_chart, plotting, png};
use table::print_table;

/// Arguments of `urcem report`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub file: PathBuf,
    /// Directory for summary.json and the PNG plots. Default: `<file stem>-report/` beside the file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Scene file (its robot model draws the TCP path, its goals are marked on it).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Robot URDF when no scene is given (default: assets/ur5e.urdf).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Only the summary, no plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// `urcem report`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let rec = reader::read(&args.file)?;
    let scene = match &args.scene {
        Some(p) => Some(Scene::load(p).map_err(|e| anyhow::anyhow!("{e}"))?),
        None => None,
    };
    let robot = if args.no_plots {
        None
    } else {
        match crate::ops::kin::load_robot(scene.as_ref(), args.urdf.as_deref()) {
            Ok(r) => Some(r),
            Err(e) if args.urdf.is_none() => {
                tracing::warn!("no robot model, no TCP path plot: {e:#}");
                None
            }
            Err(e) => return Err(e),
        }
    };
    let (summary, series) = analyze(&rec, &args.file, robot.as_ref(), scene.as_ref());
    let dir = args.out.clone().unwrap_or_else(|| {
        let stem = args
            .file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        args.file.with_file_name(format!("{stem}-report"))
    });
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(dir.join("summary.json"), &json)
        .with_context(|| format!("cannot write {}", dir.join("summary.json").display()))?;
    let plots = if args.no_plots {
        Vec::new()
    } else {
        write_plots(&series, &dir)?
    };
    if args.json {
        println!("{json}");
    } else {
        print_table(&summary);
        println!(
            "summary.json and {} plots in {}",
            plots.len(),
            dir.display()
        );
    }
    Ok(0)
}
