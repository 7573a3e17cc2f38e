//! Another local user can neither command, read nor block a running stack, nor squat a domain before it starts
//! (issue 28, "Another local user can block the operator").
//!
//! The attacker is this test binary re-run as `nobody` (uid/gid 65534, set by the parent, which must be root) with
//! `--exact attacker_entry` and an environment variable naming its targets. It reports what each attempt did, one
//! line each, and the parent judges. Every attack is run against iceoryx2's stock `ipc` service too (the domain as
//! urcem had it before: a prefix in `/dev/shm`), where it must still work: that is the proof that the attack is real
//! and that urcem's [`Domain`] is what stops it.
//!
//! Without root there is no second user to be: the tests print why and pass.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use iceoryx2::prelude::*;
use shm_types::ipc::{Domain, IpcError};
use shm_types::{JointState, TaskCommand};
use test_support::wait_until;

const ATTACKER_ENV: &str = "URCEM_SHM_ATTACKER";
const PUBLISHER_ENV: &str = "URCEM_SHM_PUBLISHER";
/// `nobody`: the second, unprivileged user.
const ATTACKER_UID: u32 = 65534;
const WAIT: Duration = Duration::from_secs(20);

/// The original attack's payload: 16 bytes over the node counter (and its version word).
const GARBAGE: [u8; 16] = [0xA5; 16];

fn skip_unless_root(test: &str) -> bool {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        return false;
    }
    println!(
        "SKIPPED {test}: it runs an attacker as another user (uid {ATTACKER_UID}), which only root may do; run the \
         tests as root (CI does) to check that another user cannot command, read, block or squat a stack"
    );
    true
}

/// A fresh parent directory (mode 0755, root's) for the roots of one test.
fn scratch(tag: &str) -> PathBuf {
    let d = PathBuf::from(format!("/tmp/urcem-{tag}{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir(&d).unwrap();
    std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o755)).unwrap();
    d
}

// --- iceoryx2's stock `ipc` service, configured as urcem's domains were before: a prefix in /dev/shm ---------------

fn stock_config(prefix: &str) -> iceoryx2::config::Config {
    let mut c = iceoryx2::config::Config::global_config().clone();
    c.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
    c
}

fn stock_node(prefix: &str) -> Result<iceoryx2::node::Node<ipc::Service>, String> {
    NodeBuilder::new()
        .config(&stock_config(prefix))
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| format!("{e:?}"))
}

/// The names in /dev/shm of the stock per-domain node counter of `prefix` (what `ls /dev/shm` shows anyone).
fn stock_global_mgmt(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.starts_with(prefix) && n.contains("global_mgmt"))
        .collect()
}

fn remove_stock(prefix: &str) {
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        if e.file_name().to_string_lossy().starts_with(prefix) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

// --- the attacker -------------------------------------------------------------------------------------------------

/// What the attacker is told: the stack's root and domain (names are no secret), the /dev/shm names to overwrite or
/// create with [`GARBAGE`], and directories to try to create.
struct Targets {
    root: PathBuf,
    domain: String,
    shm: Vec<String>,
    mkdir: Vec<PathBuf>,
}

impl Targets {
    fn encode(&self) -> String {
        let paths = |v: &[PathBuf]| {
            v.iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        format!(
            "{}|{}|{}|{}",
            self.root.display(),
            self.domain,
            self.shm.join(","),
            paths(&self.mkdir)
        )
    }

    fn decode(s: &str) -> Self {
        let p: Vec<&str> = s.split('|').collect();
        let list = |x: &str| {
            x.split(',')
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect::<Vec<_>>()
        };
        Self {
            root: PathBuf::from(p[0]),
            domain: p[1].to_string(),
            shm: list(p[2]),
            mkdir: list(p[3]).into_iter().map(PathBuf::from).collect(),
        }
    }
}

fn outcome<T, E: std::fmt::Display>(r: Result<T, E>) -> String {
    match r {
        Ok(_) => "ok".into(),
        Err(e) => format!("denied: {e}"),
    }
}

/// Runs as the attacker when [`ATTACKER_ENV`] is set; prints `attack <what>: <ok|denied: why>` per attempt.
#[test]
fn attacker_entry() {
    let Ok(spec) = std::env::var(ATTACKER_ENV) else {
        return;
    };
    let t = Targets::decode(&spec);
    let domain_dir = t.root.join(&t.domain);
    let report = |what: &str, result: String| println!("attack {what}: {result}");
    // SAFETY: getuid has no preconditions.
    report("uid", format!("{}", unsafe { libc::getuid() }));
    // The original attack (and, before a domain exists, the squat): 16 bytes into the node counter.
    for name in &t.shm {
        let r = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o666)
            .open(Path::new("/dev/shm").join(name))
            .and_then(|mut f| f.write_all(&GARBAGE));
        report(&format!("shm {name}"), outcome(r));
    }
    for dir in &t.mkdir {
        report(
            &format!("mkdir {}", dir.display()),
            outcome(std::fs::create_dir_all(dir)),
        );
    }
    // Command: a node in the stack's domain, then a TaskCommand publisher.
    let node = Domain::in_root(&t.domain, &t.root).and_then(|d| d.node("attacker"));
    let command = node
        .as_ref()
        .map_err(|e| e.to_string())
        .and_then(|n| n.publisher::<TaskCommand>().map_err(|e| e.to_string()));
    report("node", outcome(node.as_ref().map_err(|e| e.to_string())));
    report("command", outcome(command));
    // Read: the domain's files, directly.
    report("list root", outcome(std::fs::read_dir(&t.root)));
    report("list domain", outcome(std::fs::read_dir(&domain_dir)));
    // Block: plant a file in the domain, take the root away, or put a directory of its own in its place.
    report(
        "create in domain",
        outcome(std::fs::File::create(domain_dir.join("iox2_planted"))),
    );
    report(
        "create in root",
        outcome(std::fs::create_dir(t.root.join("squatted"))),
    );
    let moved = t.root.with_extension("moved");
    report("rename root", outcome(std::fs::rename(&t.root, &moved)));
    report(
        "remove domain",
        outcome(std::fs::remove_dir_all(&domain_dir)),
    );
}

/// Runs the attacker as `nobody` and returns what each attempt did.
fn attack(t: &Targets) -> BTreeMap<String, String> {
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "attacker_entry",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(ATTACKER_ENV, t.encode())
        .env_remove("URCEM_SHM_ROOT")
        .uid(ATTACKER_UID)
        .gid(ATTACKER_UID)
        .current_dir("/")
        .stdin(Stdio::null())
        .output()
        .expect("the attacker runs as nobody (the test binary must be readable by all)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "attacker failed: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let r: BTreeMap<String, String> = stdout
        .lines()
        // The harness prints `test attacker_entry ... ` before the first line.
        .filter_map(|l| l.find("attack ").map(|i| &l[i + "attack ".len()..]))
        .filter_map(|l| l.split_once(": "))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    assert_eq!(
        r.get("uid").map(String::as_str),
        Some("65534"),
        "the attacker is not another user: {stdout}"
    );
    println!("attacker as uid {ATTACKER_UID}:");
    for (k, v) in &r {
        println!("  {k}: {v}");
    }
    r
}

fn denied(r: &BTreeMap<String, String>, what: &str) -> String {
    let v = r
        .get(what)
        .unwrap_or_else(|| panic!("no report of `{what}`: {r:?}"));
    assert!(v.starts_with("denied"), "another user could `{what}`: {v}");
    v.clone()
}

// --- the stack: a publisher process (root) ------------------------------------------------------------------------

/// Runs as the stack's publisher when [`PUBLISHER_ENV`] is set (`<root>|<domain>`): publishes JointState until its
/// stdin closes, printing `ready` once its publisher exists.
#[test]
fn publisher_entry() {
    let Ok(spec) = std::env::var(PUBLISHER_ENV) else {
        return;
    };
    let (root, domain) = spec.split_once('|').unwrap();
    let node = Domain::in_root(domain, Path::new(root))
        .unwrap()
        .node("servo")
        .unwrap();
    let mut publisher = node.publisher::<JointState>().unwrap();
    println!("ready");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s = stop.clone();
    std::thread::spawn(move || {
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
        s.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let mut js = JointState::default();
        js.header.stamp_ns = shm_types::clock::monotonic_ns();
        publisher.publish(&js).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn spawn_publisher(root: &Path, domain: &str) -> Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "publisher_entry",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(PUBLISHER_ENV, format!("{}|{domain}", root.display()))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    loop {
        match lines.next() {
            Some(Ok(l)) if l.contains("ready") => break,
            Some(Ok(_)) => continue,
            _ => panic!("the publisher exited before it was ready"),
        }
    }
    std::thread::spawn(move || for _ in lines {});
    child
}

/// Frames keep arriving at `sub`: `n` new ones within [`WAIT`].
fn frames_flow(sub: &mut shm_types::ipc::Subscriber<JointState>, n: u64, what: &str) {
    let start = sub.stats().received;
    wait_until(what, WAIT, || {
        while sub.next_frame().unwrap().is_some() {}
        sub.stats().received >= start + n
    });
}

#[test]
fn another_user_can_neither_command_read_nor_block_a_running_stack() {
    if skip_unless_root("another_user_can_neither_command_read_nor_block_a_running_stack") {
        return;
    }
    let parent = scratch("atk");
    let root = parent.join("root");
    let name = format!("atk{}", std::process::id());
    let domain = Domain::in_root(&name, &root).unwrap();

    // Before: the stock service, as urcem's domains were. Its node counter is in /dev/shm, mode 0666.
    let stock = format!("iox2_{name}_");
    let running_stock = stock_node(&stock).expect("a stock node");
    let mgmt = stock_global_mgmt(&stock);
    assert_eq!(
        mgmt.len(),
        1,
        "the stock node counter in /dev/shm: {mgmt:?}"
    );

    // The running stack: a publisher process and this subscriber; frames flow.
    let mut servo = spawn_publisher(&root, &name);
    let node = domain.node("planner").unwrap();
    let mut sub = node.subscriber::<JointState>().unwrap();
    frames_flow(&mut sub, 10, "frames before the attack");
    let in_dev_shm: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.contains(&name))
        .collect();
    assert_eq!(in_dev_shm, mgmt, "urcem's domain puts nothing in /dev/shm");

    let r = attack(&Targets {
        root: root.clone(),
        domain: name.clone(),
        shm: mgmt.clone(),
        mkdir: vec![],
    });

    // The original attack still lands on the stock service: a new node there (the old `urcem stop`) fails.
    assert_eq!(
        r.get(&format!("shm {}", mgmt[0])).map(String::as_str),
        Some("ok"),
        "the stock node counter is writable by all: {r:?}"
    );
    let before = stock_node(&stock).expect_err("the attack blocks a new stock node");
    assert!(
        before.contains("UnableToGenerateUniqueNodeId"),
        "stock failure: {before}"
    );
    println!("before (iceoryx2's stock ipc service in /dev/shm): a new node fails: {before}");
    drop(running_stock);
    remove_stock(&stock);

    // Command and read: refused, naming the root.
    let why = denied(&r, "node");
    assert!(
        why.contains(&format!("permission denied on {}", root.display())),
        "{why}"
    );
    denied(&r, "command");
    denied(&r, "list root");
    denied(&r, "list domain");
    // Block: nothing planted, moved or removed.
    denied(&r, "create in domain");
    denied(&r, "create in root");
    denied(&r, "rename root");
    denied(&r, "remove domain");

    // After: the running stack still runs, and new nodes start: an operator's command (what `urcem stop` does)
    // and a restarted process.
    frames_flow(&mut sub, 10, "frames after the attack");
    let operator = domain
        .node("urcem-operator")
        .expect("an operator node after the attack");
    let mut cmd = operator.publisher::<TaskCommand>().unwrap();
    let mut task_sub = node.subscriber::<TaskCommand>().unwrap();
    cmd.publish(&TaskCommand::default()).unwrap();
    wait_until("the operator's command", WAIT, || {
        task_sub.next_frame().unwrap().is_some()
    });
    servo.kill().unwrap();
    servo.wait().unwrap();
    let mut restarted = spawn_publisher(&root, &name);
    frames_flow(&mut sub, 10, "frames of the restarted publisher");
    println!(
        "after (urcem's domain in a private root): the stack runs, an operator node and a restart work"
    );

    drop(restarted.stdin.take());
    restarted.wait().unwrap();
    let _ = std::fs::remove_dir_all(&parent);
}

#[test]
fn another_user_cannot_squat_a_domain_before_it_starts() {
    if skip_unless_root("another_user_cannot_squat_a_domain_before_it_starts") {
        return;
    }
    let parent = scratch("sq");
    let root = parent.join("root");
    let name = format!("sq{}", std::process::id());

    // The stock node counter's name is predictable: learn it from another domain, squat it for this one.
    let probe = format!("iox2_probe{}_", std::process::id());
    let probe_node = stock_node(&probe).unwrap();
    let probe_mgmt = stock_global_mgmt(&probe);
    assert_eq!(probe_mgmt.len(), 1, "{probe_mgmt:?}");
    drop(probe_node);
    remove_stock(&probe);
    let stock = format!("iox2_{name}_");
    let squat = probe_mgmt[0].replacen(&probe, &stock, 1);

    // Nothing of the stack exists yet, not even its root. The attacker goes first.
    let r = attack(&Targets {
        root: root.clone(),
        domain: name.clone(),
        shm: vec![squat.clone()],
        mkdir: vec![root.clone(), root.join(&name)],
    });
    assert_eq!(
        r.get(&format!("shm {squat}")).map(String::as_str),
        Some("ok"),
        "anyone may create names in /dev/shm: {r:?}"
    );
    let before = stock_node(&stock).expect_err("the squat blocks the stock domain");
    println!("before (iceoryx2's stock ipc service): the squatted domain cannot start: {before}");
    remove_stock(&stock);
    denied(&r, &format!("mkdir {}", root.display()));
    denied(&r, &format!("mkdir {}", root.join(&name).display()));

    // The stack starts as if nothing happened, and the attacker still cannot get in.
    let domain = Domain::in_root(&name, &root).unwrap();
    let node = domain
        .node("servo")
        .expect("the domain starts after the squat");
    let mut publisher = node.publisher::<JointState>().unwrap();
    let mut sub = domain
        .node("planner")
        .unwrap()
        .subscriber::<JointState>()
        .unwrap();
    publisher.publish(&JointState::default()).unwrap();
    wait_until("a frame in the squatted domain", WAIT, || {
        sub.next_frame().unwrap().is_some()
    });
    let mode = std::fs::metadata(&root).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o700, "the root the first process made");
    let r = attack(&Targets {
        root: root.clone(),
        domain: name.clone(),
        shm: vec![],
        mkdir: vec![],
    });
    denied(&r, "node");
    denied(&r, "list domain");
    println!(
        "after (urcem's domain in a private root): it starts and stays closed to the attacker"
    );
    let _ = std::fs::remove_dir_all(&parent);
}

#[test]
fn a_root_another_user_made_is_refused_naming_it() {
    if skip_unless_root("a_root_another_user_made_is_refused_naming_it") {
        return;
    }
    // A root in a sticky, world-writable directory (as /tmp, /dev/shm): another user can make it first. urcem
    // refuses it, saying whose it is, instead of sharing it.
    let root = PathBuf::from(format!("/tmp/urcem-theirs{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let r = attack(&Targets {
        root: PathBuf::from("/nonexistent"),
        domain: "x".into(),
        shm: vec![],
        mkdir: vec![root.clone()],
    });
    assert_eq!(
        r.get(&format!("mkdir {}", root.display()))
            .map(String::as_str),
        Some("ok")
    );
    let err = Domain::in_root("d", &root)
        .unwrap()
        .node("servo")
        .expect_err("another user's root is refused");
    assert!(matches!(err, IpcError::ShmRoot { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("permission denied on {}", root.display()))
            && msg.contains(&format!("owned by uid {ATTACKER_UID}")),
        "{msg}"
    );
    println!("refused: {msg}");
    let _ = std::fs::remove_dir_all(&root);
}
