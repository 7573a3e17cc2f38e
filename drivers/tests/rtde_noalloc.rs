//! The servo-tick paths of the RTDE client (`recv_into`, `poll_latest_into`, `send`) allocate nothing once
//! connected: a counting global allocator over thousands of calls.

#[path = "rtde_peer.rs"]
mod peer;

use std::time::Duration;

use drivers::rtde::client::*;
use drivers::urscript::RegisterBase;
use peer::{Peer, PeerConfig};
use test_support::alloc::{Counting, count_on_this_thread};

#[global_allocator]
static GLOBAL: Counting = Counting::new();

#[test]
fn receive_and_send_do_not_allocate() {
    let peer = Peer::start(PeerConfig {
        period: Duration::from_micros(200),
        ..PeerConfig::default()
    });
    let mut c = ConnectConfig::new(peer.addr);
    c.io_timeout = Duration::from_secs(2);
    let mut rx = RtdeReceive::connect(ReceiveConfig::new(c.clone())).unwrap();
    let mut tx = RtdeControl::connect(ControlConfig {
        connect: c,
        base: RegisterBase::High,
    })
    .unwrap();
    let mut st = RobotState::default();
    // warm up (first reads may size socket buffers etc.)
    for _ in 0..10 {
        rx.recv_into(&mut st).unwrap();
        tx.send(&Command::follow([0.01; 6], 1.0)).unwrap();
    }
    count_on_this_thread(true);
    let mut polled = 0;
    for i in 0..2000 {
        rx.recv_into(&mut st).unwrap();
        if i % 50 == 0 && rx.poll_latest_into(&mut st).unwrap() {
            polled += 1;
        }
        let _ = tx.send(&Command::follow([0.01 * (i % 7) as f64; 6], 1.0));
    }
    let _ = tx.send(&Command::follow([f64::NAN; 6], 1.0));
    count_on_this_thread(false);
    let n = GLOBAL.allocs();
    assert_eq!(n, 0, "allocations on the tick path");
    assert!(st.seq >= 2000);
    let _ = polled;
}
