//! `urcem replay FILE.mcap [--speed X] [--domain NAME] [--joint-states]`: republishes the recorded `MocapFrame`s
//! (and with `--joint-states` the `JointState`s) into shared memory at their recorded timing, scaled by `--speed`,
//! so a planner can be re-run on recorded lab data.
//!
//! Each frame is republished exactly as recorded (sequence numbers, bodies, poses, ages, source stamps) except
//! `header.stamp_ns`, which is rewritten to the replay's CLOCK_MONOTONIC time: consumers' staleness checks see fresh
//! frames. Frames are sent in the order of their recorded stamps. The topics are single-writer: stop `urcem-mocap`
//! (and `urcem-servo` for `--joint-states`) in that domain first, or replay into a domain of its own.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Domain, Publisher};
use shm_types::{Frame, JointState, MocapFrame, VelocitySegment};

use crate::ops::codec::{self, from_bytes};
use crate::ops::reader;
use shm_types::signals::StopFlag;

/// Arguments of `urcem replay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub file: PathBuf,
    /// Playback speed: 2 plays twice as fast, 0.5 at half speed. Allowed (0, 100].
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// iceoryx2 domain to publish into.
    #[arg(long, default_value = Domain::DEFAULT)]
    pub domain: String,
    /// Also republish the recorded JointStates (no urcem-servo may run in the domain).
    #[arg(long)]
    pub joint_states: bool,
    /// Re-run the recorded planner in lock step and compare: publish each JointState a recorded segment was
    /// planned from (recorded stamps kept, after every MocapFrame stamped at or before it), wait for the planner's
    /// segment, and compare it with the recorded one field by field. Needs `--joint-states` and an urcem-planner
    /// started in the domain with `--recorded-clock` and the recorded run's scene, seed and threads.
    #[arg(long, requires = "joint_states")]
    pub lockstep: bool,
    /// With --lockstep: seconds to wait for each segment before counting it missing.
    #[arg(long, default_value_t = 5.0)]
    pub segment_timeout: f64,
    /// With --lockstep: re-run the planner node in this process, built from this planner config (the recorded
    /// run's `planner.toml`: scene, seed, threads), instead of an urcem-planner in the domain. Nothing is published.
    #[arg(long, requires = "lockstep")]
    pub planner_config: Option<PathBuf>,
    /// Print one JSON object with the statistics on stdout.
    #[arg(long)]
    pub json: bool,
}

/// One frame to send. Boxing the large variant would allocate per frame; a replay holds few at a time.
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)]
enum Item {
    Mocap(MocapFrame),
    Joint(JointState),
}

impl Item {
    fn stamp(&self) -> u64 {
        match self {
            Item::Mocap(f) => f.header.stamp_ns,
            Item::Joint(f) => f.header.stamp_ns,
        }
    }
}

/// What a replay sent (and, in lock step, how the re-run planner compared).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReplayStats {
    /// MocapFrames republished.
    pub mocap: u64,
    /// JointStates republished.
    pub joint_states: u64,
    /// Whether a signal stopped it early.
    pub interrupted: bool,
    /// Lock step: recorded segments compared with the re-run planner's.
    pub segments_compared: u64,
    /// Lock step: segments identical in every field but the publish stamp (bit for bit).
    pub segments_identical: u64,
    /// Lock step: recorded segments the re-run planner did not answer within the timeout.
    pub segments_missing: u64,
    /// Lock step: the first difference found, if any.
    pub first_difference: Option<String>,
}

fn republish<F: Frame>(p: &mut Publisher<F>, mut f: F) -> anyhow::Result<()> {
    f.header_mut().stamp_ns = monotonic_ns();
    f.header_mut().layout = F::LAYOUT;
    p.publish_raw(&f)
        .map_err(|e| anyhow::anyhow!("publishing {}: {e}", F::NAME))
}

/// Replays `args.file`; returns what was sent.
pub fn replay(args: &Args) -> anyhow::Result<ReplayStats> {
    if !(args.speed > 0.0 && args.speed <= 100.0) {
        anyhow::bail!("--speed {}: allowed range is (0, 100]", args.speed);
    }
    let stop = StopFlag::install()?;
    let rec = reader::read(&args.file)?;
    if rec.truncated {
        tracing::warn!(
            "{} was not finalised; replaying it up to its last complete chunk",
            args.file.display()
        );
    }
    let mut items: Vec<Item> = Vec::new();
    let mut bad = 0usize;
    for m in rec.topic(&codec::topic::<MocapFrame>()) {
        match from_bytes::<MocapFrame>(&m.data) {
            Ok(f) => items.push(Item::Mocap(f)),
            Err(_) => bad += 1,
        }
    }
    if args.joint_states {
        for m in rec.topic(&codec::topic::<JointState>()) {
            match from_bytes::<JointState>(&m.data) {
                Ok(f) => items.push(Item::Joint(f)),
                Err(_) => bad += 1,
            }
        }
    }
    if bad > 0 {
        tracing::warn!("{bad} recorded frames could not be decoded (other layout) and are skipped");
    }
    if items.is_empty() {
        anyhow::bail!(
            "{} has no {} to replay",
            args.file.display(),
            if args.joint_states {
                "MocapFrame or JointState"
            } else {
                "MocapFrame"
            }
        );
    }
    // Stable: frames of one topic keep their recorded order when stamps tie.
    items.sort_by_key(Item::stamp);
    if let Some(cfg) = &args.planner_config {
        return lockstep_in_process(args, &rec, &items, cfg, &stop);
    }

    let domain = Domain::new(&args.domain)?;
    let node = domain.node("urcem-replay")?;
    let mut pub_mocap = node.publisher::<MocapFrame>().with_context(|| {
        format!(
            "replaying MocapFrames into domain `{}` (is urcem-mocap running?)",
            args.domain
        )
    })?;
    let mut pub_js = if args.joint_states {
        Some(node.publisher::<JointState>().with_context(|| {
            format!(
                "replaying JointStates into domain `{}` (is urcem-servo running?)",
                args.domain
            )
        })?)
    } else {
        None
    };

    if args.lockstep {
        return lockstep(
            args,
            &rec,
            &items,
            &node,
            &mut pub_mocap,
            pub_js.as_mut(),
            &stop,
        );
    }
    let rec0 = items[0].stamp();
    // The schedule is anchored on the first publish and moves with any frame published late (this process
    // descheduled, a slow subscriber) by more than 2 ms: frames keep their recorded spacing scaled by --speed and never bunch up to
    // catch a schedule they fell behind.
    let mut start = Instant::now();
    let mut stats = ReplayStats::default();
    for item in &items {
        let offset = item.stamp().saturating_sub(rec0) as f64 / args.speed;
        let due = start + Duration::from_secs_f64(offset * 1e-9);
        loop {
            if stop.is_set() {
                stats.interrupted = true;
                return Ok(stats);
            }
            let now = Instant::now();
            if now >= due {
                // Sleep overshoot (tens of µs) is not lateness; only a real stall moves the schedule.
                if now - due > Duration::from_millis(2) {
                    start += now - due;
                }
                break;
            }
            std::thread::sleep((due - now).min(Duration::from_millis(50)));
        }
        match item {
            Item::Mocap(f) => {
                republish(&mut pub_mocap, *f)?;
                stats.mocap += 1;
            }
            Item::Joint(f) => {
                if let Some(p) = &mut pub_js {
                    republish(p, *f)?;
                    stats.joint_states += 1;
                }
            }
        }
    }
    Ok(stats)
}

/// The lock-step re-run (`--lockstep`): see [`Args::lockstep`].
fn lockstep(
    args: &Args,
    rec: &reader::Recording,
    items: &[Item],
    node: &shm_types::ipc::Node,
    pub_mocap: &mut Publisher<MocapFrame>,
    pub_js: Option<&mut Publisher<JointState>>,
    stop: &StopFlag,
) -> anyhow::Result<ReplayStats> {
    let pub_js = pub_js.context("--lockstep needs --joint-states")?;
    if !(args.segment_timeout > 0.0 && args.segment_timeout <= 600.0) {
        anyhow::bail!(
            "--segment-timeout {}: allowed range is (0, 600] s",
            args.segment_timeout
        );
    }
    let mut seg_sub = node
        .subscriber_with_buffer::<VelocitySegment>(64)
        .context("subscribing to the re-run planner's segments")?;
    let timeout = Duration::from_secs_f64(args.segment_timeout);
    walk_lockstep(args, rec, items, stop, true, |want, js, mocap, reacted| {
        for m in mocap {
            pub_mocap
                .publish_raw(m)
                .map_err(|e| anyhow::anyhow!("publishing MocapFrame: {e}"))?;
        }
        // A segment a mocap frame started is planned from the state the previous one was: already sent.
        if !reacted {
            pub_js
                .publish_raw(js)
                .map_err(|e| anyhow::anyhow!("publishing JointState: {e}"))?;
        }
        let deadline = Instant::now() + timeout;
        loop {
            // Both planners number their segments from 0: the answer is the one with the recorded number.
            if let Some(s) = seg_sub.next_frame()?
                && s.header.seq >= want.header.seq
            {
                return Ok(Ok(s));
            }
            if Instant::now() >= deadline || stop.is_set() {
                return Ok(Err(format!(
                    "no answer from the planner within {:.1} s (is urcem-planner running in domain `{}` with \
                     --recorded-clock?)",
                    args.segment_timeout, args.domain
                )));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    })
}

/// A re-run's answer to one recorded segment: its own segment, or why it has none.
type Answer = Result<VelocitySegment, String>;

/// The walk both lock-step re-runs share: for each recorded segment in order, the JointState it was planned from
/// and the mocap frames it had folded in since the previous one go to `rerun`, with whether a mocap frame started
/// it (its state is the previous segment's: the planner reacted to the last of those frames, `PlannerNode::
/// react_into`), and the answer is compared with the recorded segment bit for bit. With `give_up`, three segments
/// without an answer before any identical one end the run (nothing is re-running).
fn walk_lockstep(
    args: &Args,
    rec: &reader::Recording,
    items: &[Item],
    stop: &StopFlag,
    give_up: bool,
    mut rerun: impl FnMut(&VelocitySegment, &JointState, &[&MocapFrame], bool) -> anyhow::Result<Answer>,
) -> anyhow::Result<ReplayStats> {
    let Recorded {
        segments: recorded,
        joint,
        mocap,
        by_seq,
    } = recorded(args, rec, items)?;
    let mut stats = ReplayStats::default();
    let mut next_mocap = 0usize;
    let mut previous: Option<u64> = None;
    for want in &recorded {
        if stop.is_set() {
            stats.interrupted = true;
            break;
        }
        let Some(js) = joint.get(&want.planned_from) else {
            anyhow::bail!(
                "{}: segment {} was planned from JointState {}, which is not in the recording",
                args.file.display(),
                want.header.seq,
                want.planned_from
            );
        };
        let upto = frames_upto(want, js, &mocap, next_mocap, by_seq);
        let reacted = previous == Some(want.planned_from);
        previous = Some(want.planned_from);
        let answer = rerun(want, js, &mocap[next_mocap..upto], reacted)?;
        stats.mocap += (upto - next_mocap) as u64;
        next_mocap = upto;
        stats.joint_states += 1;
        stats.segments_compared += 1;
        let difference = match answer {
            Err(why) => {
                stats.segments_missing += 1;
                Some(why)
            }
            Ok(s) => segment_difference(want, &s),
        };
        match difference {
            None => stats.segments_identical += 1,
            Some(d) => {
                if stats.first_difference.is_none() {
                    stats.first_difference = Some(format!("segment {}: {d}", want.header.seq));
                }
            }
        }
        if give_up && stats.segments_missing >= 3 && stats.segments_identical == 0 {
            anyhow::bail!("{}", stats.first_difference.clone().unwrap_or_default());
        }
    }
    Ok(stats)
}

/// What a lock-step comparison needs from a recording.
struct Recorded<'a> {
    /// The recorded segments, by seq (consecutive from 0).
    segments: Vec<VelocitySegment>,
    /// JointStates by seq.
    joint: std::collections::HashMap<u64, JointState>,
    /// MocapFrames in stamp order.
    mocap: Vec<&'a MocapFrame>,
    /// Whether the segments name the newest mocap frame they folded in (`mocap_seq`).
    by_seq: bool,
}

fn recorded<'a>(
    args: &Args,
    rec: &reader::Recording,
    items: &'a [Item],
) -> anyhow::Result<Recorded<'a>> {
    let mut recorded: Vec<VelocitySegment> = Vec::new();
    for m in rec.topic(&codec::topic::<VelocitySegment>()) {
        if let Ok(f) = from_bytes::<VelocitySegment>(&m.data) {
            recorded.push(f);
        }
    }
    recorded.sort_by_key(|s| s.header.seq);
    if recorded.is_empty() {
        anyhow::bail!(
            "{} has no VelocitySegment: nothing to compare",
            args.file.display()
        );
    }
    // The re-run planner numbers its segments from 0 like the recorded one did; a gap would desynchronise which
    // segment a recorded JointState says the servo follows.
    if let Some((k, s)) = recorded
        .iter()
        .enumerate()
        .find(|(k, s)| s.header.seq != *k as u64)
    {
        anyhow::bail!(
            "{}: the recorded segments are not numbered 0, 1, 2, ... (segment {k} has seq {}): the recording \
             started after the planner, or the recorder dropped segments; a lock-step comparison needs them all",
            args.file.display(),
            s.header.seq
        );
    }
    for (key, v) in rec
        .metadata
        .get("urcem.recorder_stats")
        .into_iter()
        .flatten()
    {
        if key.starts_with("dropped") && v != "0" {
            tracing::warn!(
                "the recorder dropped {v} frames of {}: the re-run may differ",
                &key["dropped".len()..]
            );
        }
    }
    let joint = items
        .iter()
        .filter_map(|i| match i {
            Item::Joint(j) => Some((j.header.seq, *j)),
            Item::Mocap(_) => None,
        })
        .collect();
    let mocap: Vec<&MocapFrame> = items
        .iter()
        .filter_map(|i| match i {
            Item::Mocap(m) => Some(m),
            Item::Joint(_) => None,
        })
        .collect();
    let by_seq = recorded.iter().any(|s| s.mocap_seq != 0);
    Ok(Recorded {
        segments: recorded,
        joint,
        mocap,
        by_seq,
    })
}

/// The end (exclusive) of the mocap frames the recorded plan `want` (from state `js`) had folded in, from
/// `next`: up to the one its segment names (the live planner may not yet have seen a frame stamped just before its
/// state); recordings without that name, by stamp.
fn frames_upto(
    want: &VelocitySegment,
    js: &JointState,
    mocap: &[&MocapFrame],
    next: usize,
    by_seq: bool,
) -> usize {
    if by_seq {
        (next..mocap.len())
            .find(|&k| planner::node::mocap_tag(mocap[k]) == want.mocap_seq)
            .map_or(next, |k| k + 1)
    } else {
        let mut k = next;
        while k < mocap.len() && mocap[k].header.stamp_ns <= js.header.stamp_ns {
            k += 1;
        }
        k
    }
}

/// The lock-step re-run in this process (`--lockstep --planner-config`): the planner node the recorded process
/// ran, fed the recorded states and mocap frames, each segment compared with the recorded one.
fn lockstep_in_process(
    args: &Args,
    rec: &reader::Recording,
    items: &[Item],
    config: &std::path::Path,
    stop: &StopFlag,
) -> anyhow::Result<ReplayStats> {
    let cfg = planner::config::PlannerConfig::load(config)?;
    let scene = sim_backend::world::Scene::load(&cfg.scene)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .build()
        .context("starting the rollout threads")?;
    let mut node = planner::PlannerNode::new(&scene, &cfg.node_config())?;
    let mut out = Box::new(planner::NodeTick {
        segment: VelocitySegment::default(),
        status: shm_types::PlannerStatus::default(),
        kind: planner::SegmentKind::Plan,
    });
    walk_lockstep(args, rec, items, stop, false, |_, js, mocap, reacted| {
        // As urcem-planner: each frame at its arrival (a reaction ends the frames of this segment), then the
        // state's own tick.
        for m in mocap {
            match pool.install(|| node.react_into(m, &mut out)) {
                Ok(true) => return Ok(Ok(out.segment)),
                Ok(false) => {}
                Err(e) => {
                    return Ok(Err(format!(
                        "the re-run planned none on a mocap frame ({e})"
                    )));
                }
            }
        }
        if reacted {
            return Ok(Err(
                "the re-run did not react to the mocap frame the recorded segment reacted to"
                    .into(),
            ));
        }
        Ok(pool
            .install(|| node.tick_into(js, &[], None, &mut out))
            .map(|()| out.segment)
            .map_err(|e| format!("the re-run planned none ({e})")))
    })
}

/// The first field in which two segments differ (bit for bit; the publish stamp is the re-run's own and is not
/// compared).
fn segment_difference(a: &VelocitySegment, b: &VelocitySegment) -> Option<String> {
    let scalar = [
        ("seq", a.header.seq, b.header.seq),
        ("t0_ns", a.t0_ns, b.t0_ns),
        ("dt_ns", a.dt_ns, b.dt_ns),
        ("n", u64::from(a.n), u64::from(b.n)),
        ("mocap_seq", u64::from(a.mocap_seq), u64::from(b.mocap_seq)),
        ("planned_from", a.planned_from, b.planned_from),
        (
            "planned_from_stamp_ns",
            a.planned_from_stamp_ns,
            b.planned_from_stamp_ns,
        ),
        ("cost", a.cost.to_bits(), b.cost.to_bits()),
    ];
    for (name, x, y) in scalar {
        if x != y {
            return Some(format!("{name}: recorded {x}, re-run {y}"));
        }
    }
    for (name, x, y) in [
        ("q", &a.q, &b.q),
        ("qd", &a.qd, &b.qd),
        ("qdd", &a.qdd, &b.qdd),
    ] {
        for k in 0..a.n as usize {
            for j in 0..6 {
                if x[k][j].to_bits() != y[k][j].to_bits() {
                    return Some(format!(
                        "{name}[{k}][{j}]: recorded {}, re-run {}",
                        x[k][j], y[k][j]
                    ));
                }
            }
        }
    }
    None
}

/// `urcem replay`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let s = replay(&args)?;
    if args.json {
        println!("{}", serde_json::to_string(&s)?);
        return Ok(if s.interrupted {
            130
        } else {
            exit_code(&args, &s)
        });
    }
    if args.lockstep {
        println!(
            "lock step: {} of {} segments identical to the recording, {} missing{}",
            s.segments_identical,
            s.segments_compared,
            s.segments_missing,
            s.first_difference
                .as_deref()
                .map_or(String::new(), |d| format!("; first difference: {d}"))
        );
    }
    println!(
        "replayed {} MocapFrames and {} JointStates from {} into domain `{}`{}",
        s.mocap,
        s.joint_states,
        args.file.display(),
        args.domain,
        if s.interrupted { " (interrupted)" } else { "" }
    );
    Ok(if s.interrupted {
        130
    } else {
        exit_code(&args, &s)
    })
}

/// 0, or 1 when a lock-step comparison found a difference.
fn exit_code(args: &Args, s: &ReplayStats) -> u8 {
    if args.lockstep && s.segments_identical != s.segments_compared {
        1
    } else {
        0
    }
}
