//! `urcem replay` republishes exactly the recorded frames, in order, with stamps rewritten to the replay's time.
//! (Determinism with the real planner is tested by the demo's tests.)

mod ops_common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ops_common::*;
use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use shm_types::{JointState, MocapFrame};

/// Recorded messages of `topic`, as bytes, in file order.
fn recorded(file: &std::path::Path, topic: &str) -> Vec<Vec<u8>> {
    let buf = std::fs::read(file).unwrap();
    mcap::MessageStream::new(&buf)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| m.data.into_owned())
        .collect()
}

fn bytes_of<T: Copy>(f: &T) -> Vec<u8> {
    // SAFETY: urcem frames are #[repr(C)] plain old data without padding; the slice lives only inside this call.
    unsafe { std::slice::from_raw_parts((f as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
        .to_vec()
}

/// Bytes with the header's stamp_ns (offset 8..16) blanked.
fn without_stamp(mut b: Vec<u8>) -> Vec<u8> {
    b[8..16].fill(0);
    b
}

#[test]
fn replay_republishes_the_recorded_frames_in_order() {
    let dir = temp_dir("replay");
    let domain = unique_domain("rsrc");
    let file = dir.join("rec.mcap");
    let (mut rec, _n) = start_recorder(
        &dir,
        &[
            "--domain",
            &domain,
            "--out",
            file.to_str().unwrap(),
            "--no-viz",
        ],
    );
    let mut publisher = Publisher::start(&domain, Rates::REAL);
    // One second of frames; the recorder drains what is in flight when it is stopped.
    publisher.wait_joint_states(125, Duration::from_secs(20));
    publisher.stop();
    rec.signal(libc::SIGTERM);
    assert!(rec.wait(Duration::from_secs(20)).success());
    let want_mocap = recorded(&file, "/urcem/mocap");
    let want_js = recorded(&file, "/urcem/joint_state");
    assert!(want_mocap.len() > 50 && want_js.len() > 50);

    // Replay into a fresh domain, listening with the recorder's buffer size.
    let target = unique_domain("rdst");
    let d = Domain::new(&target).unwrap();
    let node = d.node("listener").unwrap();
    let mut sub_m = node.subscriber_with_buffer::<MocapFrame>(64).unwrap();
    let mut sub_j = node.subscriber_with_buffer::<JointState>(64).unwrap();
    let t_start = monotonic_ns();
    let mut child = ChildGuard(Some(
        Command::new(urcem_bin())
            .args([
                "replay",
                "--speed",
                "2",
                "--joint-states",
                "--domain",
                &target,
            ])
            .arg(&file)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    ));
    let mut got_m = Vec::new();
    let mut got_j = Vec::new();
    let t0 = Instant::now();
    loop {
        let exited = child.child().try_wait().unwrap().is_some();
        while let Some(f) = sub_m.next_frame().unwrap() {
            got_m.push(f);
        }
        while let Some(f) = sub_j.next_frame().unwrap() {
            got_j.push(f);
        }
        if exited {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "replay did not finish"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let status = child.wait(Duration::from_secs(1));
    assert!(status.success(), "urcem replay exited with {status:?}");
    let t_end = monotonic_ns();
    assert_eq!(sub_m.stats().gaps, 0);
    assert_eq!(got_m.len(), want_mocap.len(), "MocapFrames replayed");
    assert_eq!(got_j.len(), want_js.len(), "JointStates replayed");
    for (i, (g, w)) in got_m.iter().zip(&want_mocap).enumerate() {
        assert_eq!(
            without_stamp(bytes_of(g)),
            without_stamp(w.clone()),
            "MocapFrame {i} differs"
        );
        assert!(
            (t_start..=t_end).contains(&g.header.stamp_ns),
            "MocapFrame {i}: stamp not rewritten to now"
        );
    }
    for (i, (g, w)) in got_j.iter().zip(&want_js).enumerate() {
        assert_eq!(
            without_stamp(bytes_of(g)),
            without_stamp(w.clone()),
            "JointState {i} differs"
        );
    }
    // Recorded timing, at twice the speed: the replay takes about half the recorded span (at least).
    let span = |v: &[Vec<u8>]| {
        let s = |b: &Vec<u8>| u64::from_le_bytes(b[8..16].try_into().unwrap());
        s(v.last().unwrap()) - s(&v[0])
    };
    let replayed = got_m.last().unwrap().header.stamp_ns - got_m[0].header.stamp_ns;
    assert!(
        replayed >= span(&want_mocap) / 2 - 1_000_000,
        "replay faster than --speed 2"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn replay_refuses_bad_speed_and_missing_file() {
    let o = Command::new(urcem_bin())
        .args(["replay", "--speed", "0", "/nonexistent.mcap"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--speed"));
    let o = Command::new(urcem_bin())
        .args(["replay", "/nonexistent/x.mcap"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/x.mcap"));
}
