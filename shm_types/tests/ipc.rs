//! Cross-process behaviour of the typed iceoryx2 layer: ordering, newest-wins, no torn frames, crash and restart,
//! layout refusal, validation.
//!
//! The child processes are this test binary itself, re-run with `--exact child_entry` and an environment variable
//! that tells `child_entry` what to do.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use shm_types::ipc::{Domain, IpcError};
use shm_types::{Frame, JointState, MocapFrame, VelocitySegment};

const CHILD_ENV: &str = "URCEM_IPC_TEST_CHILD";

fn unique_domain(tag: &str) -> Domain {
    let name = format!("t{}{}", tag, std::process::id());
    Domain::new(&name).expect("valid domain")
}

/// A frame whose every value derives from `seq` and `gen`, so a torn frame is detectable.
fn joint_state_for(seq: u64, generation: u64) -> JointState {
    let mut js = JointState::default();
    let base = seq as f64;
    for i in 0..6 {
        js.q[i] = base + i as f64;
        js.qd[i] = -base - i as f64;
        js.q_target[i] = base * 2.0 + i as f64;
        js.qd_target[i] = base * 3.0;
        js.qd_cmd[i] = base * 0.5;
        js.qdd_cmd[i] = base * 0.25;
    }
    js.segment_seq = generation;
    js.header.source_stamp_ns = seq;
    js
}

fn is_consistent(js: &JointState) -> bool {
    let base = js.header.source_stamp_ns as f64;
    js.header.seq == js.header.source_stamp_ns
        && (0..6).all(|i| {
            js.q[i] == base + i as f64
                && js.qd[i] == -base - i as f64
                && js.q_target[i] == base * 2.0 + i as f64
                && js.qd_target[i] == base * 3.0
                && js.qd_cmd[i] == base * 0.5
                && js.qdd_cmd[i] == base * 0.25
        })
}

/// Runs as the child when the environment variable is set: `publish:<domain>:<count>:<generation>:<period_us>`.
/// count 0 publishes until killed; after `count` frames the child prints `done` and lives until its stdin closes.
#[test]
fn child_entry() {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return;
    };
    let parts: Vec<&str> = spec.split(':').collect();
    assert_eq!(parts[0], "publish");
    let domain = Domain::new(parts[1]).unwrap();
    let count: u64 = parts[2].parse().unwrap();
    let generation: u64 = parts[3].parse().unwrap();
    let period = Duration::from_micros(parts[4].parse().unwrap());
    let node = domain.node("child").unwrap();
    let mut publisher = node.publisher::<JointState>().unwrap();
    println!("ready");
    let mut seq = 0u64;
    while count == 0 || seq < count {
        let mut js = joint_state_for(seq, generation);
        js.header.stamp_ns = shm_types::clock::monotonic_ns();
        assert_eq!(publisher.publish(&js).unwrap(), seq);
        seq += 1;
        if !period.is_zero() {
            std::thread::sleep(period);
        }
    }
    println!("done");
    // Samples live in the publisher's shared memory: stay alive until the parent is done with them (it closes our
    // stdin, or exits).
    let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
}

fn spawn_child(spec: &str) -> Child {
    spawn_child_until(spec, "ready")
}

fn spawn_child_until(spec: &str, marker: &str) -> Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_entry",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(CHILD_ENV, spec)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn child");
    // Wait until the child's publisher exists.
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    loop {
        match lines.next() {
            Some(Ok(l)) if l.contains(marker) => break,
            Some(Ok(_)) => continue,
            _ => panic!("child exited before its publisher was ready"),
        }
    }
    // Keep draining stdout in the background so the child never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    child
}

#[test]
fn ten_thousand_frames_in_order_newest_wins_none_torn() {
    let domain = unique_domain("order");
    let node = domain.node("parent").unwrap();
    let mut sub = node.subscriber::<JointState>().unwrap();
    const N: u64 = 10_000;
    let mut child = spawn_child(&format!("publish:{}:{N}:1:20", domain.name()));
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut last: Option<u64> = None;
    let mut seen = 0u64;
    let mut first = None;
    while last != Some(N - 1) && Instant::now() < deadline {
        // Busy-poll: a wake-up is not needed to see frames.
        while let Some(js) = sub.next_frame().unwrap() {
            assert!(is_consistent(&js), "torn frame: {js:?}");
            if let Some(l) = last {
                assert!(
                    js.header.seq > l,
                    "out of order: {} after {l}",
                    js.header.seq
                );
            }
            first.get_or_insert(js.header.seq);
            last = Some(js.header.seq);
            seen += 1;
        }
    }
    assert_eq!(
        last,
        Some(N - 1),
        "the newest frame (seq {}) never arrived",
        N - 1
    );
    let stats = sub.stats();
    assert_eq!(stats.received, seen);
    // Frames before the first one seen were published before the subscriber connected to the new publisher.
    let first = first.unwrap();
    assert_eq!(
        stats.received + stats.gaps + first,
        N,
        "every frame is seen or counted as a gap: {stats:?}"
    );
    assert_eq!(stats.rejected.total(), 0);
    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
}

#[test]
fn latest_returns_the_newest_frame_after_a_burst() {
    let domain = unique_domain("latest");
    let node = domain.node("parent").unwrap();
    let mut sub = node.subscriber::<JointState>().unwrap();
    let mut child = spawn_child_until(&format!("publish:{}:500:1:0", domain.name()), "done");
    // All 500 were published before we look: latest must be the last one, not the oldest queued.
    let js = sub.latest().unwrap().expect("a frame");
    assert_eq!(js.header.seq, 499);
    assert!(is_consistent(&js));
    assert!(
        sub.latest().unwrap().is_none(),
        "nothing new after draining"
    );
    assert!(sub.stats().superseded > 0 || sub.stats().gaps > 0);
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn restarted_publisher_after_sigkill_reaches_subscriber_without_cleanup() {
    let domain = unique_domain("crash");
    let node = domain.node("parent").unwrap();
    let mut sub = node.subscriber::<JointState>().unwrap();

    let mut first = spawn_child(&format!("publish:{}:0:1:1000", domain.name()));
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut got_first = false;
    while !got_first && Instant::now() < deadline {
        sub.wait(Duration::from_millis(50)).unwrap();
        while let Some(js) = sub.next_frame().unwrap() {
            got_first |= js.segment_seq == 1;
        }
    }
    assert!(got_first, "no frame from the first publisher");
    first.kill().unwrap(); // SIGKILL: no destructor runs, its publisher slot stays taken
    first.wait().unwrap();

    // How long the restart takes is measured by `urcem bench ipc` (restart p50/p99/max); here: that it works.
    let mut second = spawn_child(&format!("publish:{}:0:2:1000", domain.name()));
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut got_second = false;
    while !got_second && Instant::now() < deadline {
        sub.wait(Duration::from_millis(20)).unwrap();
        while let Some(js) = sub.next_frame().unwrap() {
            assert!(is_consistent(&js), "torn frame: {js:?}");
            got_second |= js.segment_seq == 2;
        }
    }
    second.kill().unwrap();
    second.wait().unwrap();
    assert!(
        got_second,
        "the restarted publisher's frames never arrived (10 s)"
    );
    assert!(sub.stats().restarts >= 1, "the sequence restart is counted");
}

#[test]
fn second_live_publisher_is_refused() {
    let domain = unique_domain("single");
    let node = domain.node("a").unwrap();
    let _p = node.publisher::<VelocitySegment>().unwrap();
    let node_b = domain.node("b").unwrap();
    match node_b.publisher::<VelocitySegment>() {
        Err(IpcError::PublisherExists { service, .. }) => assert_eq!(service, "urcem/segment"),
        other => panic!("expected PublisherExists, got {other:?}"),
    }
}

#[test]
fn peer_with_other_layout_is_refused_naming_both_layouts() {
    let domain = unique_domain("layout");
    let node = domain.node("foreign").unwrap();
    let _foreign =
        shm_types::ipc::create_topic_with_foreign_layout::<MocapFrame>(&node, "0xdeadbeef")
            .unwrap();
    let ours = format!("{:#010x}", MocapFrame::LAYOUT);
    let node2 = domain.node("ours").unwrap();
    for result in [
        node2.subscriber::<MocapFrame>().map(|_| ()),
        node2.publisher::<MocapFrame>().map(|_| ()),
    ] {
        let err = result.expect_err("must be refused");
        let msg = err.to_string();
        assert!(matches!(err, IpcError::LayoutMismatch { .. }), "{msg}");
        assert!(msg.contains("0xdeadbeef"), "names the peer's layout: {msg}");
        assert!(msg.contains(&ours), "names our layout: {msg}");
        assert!(msg.contains("urcem/mocap"), "names the topic: {msg}");
    }
}

#[test]
fn domains_do_not_see_each_other() {
    let a = unique_domain("doma");
    let b = unique_domain("domb");
    let na = a.node("a").unwrap();
    let nb = b.node("b").unwrap();
    let mut pa = na.publisher::<JointState>().unwrap();
    let mut sb = nb.subscriber::<JointState>().unwrap();
    let _pb = nb.publisher::<JointState>().unwrap(); // a publisher in b is allowed: a's does not count
    pa.publish(&JointState::default()).unwrap();
    assert!(sb.latest().unwrap().is_none());
}

#[test]
fn invalid_domain_names_are_refused() {
    for bad in ["", "has space", "slash/x", &"x".repeat(33)] {
        let err = Domain::new(bad).expect_err(bad);
        assert!(err.to_string().contains("domain"), "{err}");
    }
}

#[test]
fn wait_any_wakes_on_whichever_topic_speaks_and_times_out_on_silence() {
    let domain = unique_domain("wa");
    let node = domain.node("wait-any").unwrap();
    let mut js_pub = node.publisher::<JointState>().unwrap();
    let mut mocap_pub = node.publisher::<MocapFrame>().unwrap();
    let mut js_sub = node.subscriber::<JointState>().unwrap();
    let mut mocap_sub = node.subscriber::<MocapFrame>().unwrap();
    let quiet = shm_types::ipc::wait_any(
        &[js_sub.listener(), mocap_sub.listener()],
        Duration::from_millis(20),
    )
    .unwrap();
    assert!(!quiet, "no publisher spoke: the wait times out");

    mocap_pub.publish(&MocapFrame::default()).unwrap();
    let woke = shm_types::ipc::wait_any(
        &[js_sub.listener(), mocap_sub.listener()],
        Duration::from_secs(5),
    )
    .unwrap();
    assert!(woke, "the second topic's frame wakes the wait");
    assert!(mocap_sub.next_frame().unwrap().is_some());
    assert!(js_sub.next_frame().unwrap().is_none());
    js_sub.clear_wakeups().unwrap();
    mocap_sub.clear_wakeups().unwrap();

    js_pub.publish(&JointState::default()).unwrap();
    let woke = shm_types::ipc::wait_any(
        &[js_sub.listener(), mocap_sub.listener()],
        Duration::from_secs(5),
    )
    .unwrap();
    assert!(woke, "the first topic's frame wakes the wait");
    assert!(js_sub.next_frame().unwrap().is_some());
    js_sub.clear_wakeups().unwrap();
    mocap_sub.clear_wakeups().unwrap();
    let again = shm_types::ipc::wait_any(
        &[js_sub.listener(), mocap_sub.listener()],
        Duration::from_millis(20),
    )
    .unwrap();
    assert!(!again, "consumed wake-ups do not wake the next wait");
}
