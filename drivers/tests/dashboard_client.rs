//! The dashboard client against a scripted dashboard server on loopback.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener};
use std::thread::JoinHandle;
use std::time::Duration;

use drivers::dashboard::protocol::{self, Command, ProgramState, RobotMode, SafetyStatus, reply};
use drivers::dashboard::{DashboardClient, DashboardError};

/// A tiny power/brake/protective-stop state machine answering with the real reply texts.
struct Sim {
    mode: RobotMode,
    safety: SafetyStatus,
    polls_until_idle: u32,
    unlock_attempts: u32,
    playing: bool,
}

impl Sim {
    fn answer(&mut self, line: &str) -> String {
        let Some(cmd) = Command::parse(line) else {
            return protocol::could_not_understand(line);
        };
        match cmd {
            Command::PowerOn => {
                self.mode = RobotMode::PowerOn;
                self.polls_until_idle = 2;
                reply::POWERING_ON.into()
            }
            Command::PowerOff => {
                self.mode = RobotMode::PowerOff;
                reply::POWERING_OFF.into()
            }
            Command::BrakeRelease => {
                self.mode = RobotMode::Running;
                reply::BRAKE_RELEASING.into()
            }
            Command::RobotMode => {
                if self.mode == RobotMode::PowerOn {
                    if self.polls_until_idle == 0 {
                        self.mode = RobotMode::Idle;
                    } else {
                        self.polls_until_idle -= 1;
                    }
                }
                protocol::format_robotmode(self.mode)
            }
            Command::SafetyStatus => protocol::format_safetystatus(self.safety),
            Command::SafetyMode => protocol::format_safetymode(self.safety),
            Command::UnlockProtectiveStop => {
                self.unlock_attempts += 1;
                if self.unlock_attempts == 1 {
                    reply::UNLOCK_TOO_SOON.into()
                } else {
                    self.safety = SafetyStatus::Normal;
                    reply::PROTECTIVE_STOP_RELEASING.into()
                }
            }
            Command::CloseSafetyPopup => reply::CLOSING_SAFETY_POPUP.into(),
            Command::ClosePopup => reply::CLOSING_POPUP.into(),
            Command::Play => {
                if self.mode == RobotMode::Running {
                    self.playing = true;
                    reply::STARTING_PROGRAM.into()
                } else {
                    protocol::failed_to_execute("play")
                }
            }
            Command::Stop => {
                self.playing = false;
                reply::STOPPED.into()
            }
            Command::Pause => reply::PAUSING_PROGRAM.into(),
            Command::ProgramState => {
                let s = if self.playing {
                    ProgramState::Playing
                } else {
                    ProgramState::Stopped
                };
                protocol::format_program_state(s, "urcem_control")
            }
            Command::PolyscopeVersion => {
                protocol::format_polyscope_version(5, 11, 1, 108318, "Mar 22 2021")
            }
            Command::IsInRemoteControl => protocol::format_bool(true).into(),
            Command::Running => protocol::format_running(self.playing),
            Command::Quit => reply::DISCONNECTED.into(),
            _ => "unsupported".into(),
        }
    }
}

fn start_sim(safety: SafetyStatus) -> (SocketAddr, JoinHandle<()>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let h = std::thread::spawn(move || {
        let (s, _) = l.accept().unwrap();
        let mut w = s.try_clone().unwrap();
        writeln!(w, "{}", protocol::WELCOME).unwrap();
        let mut sim = Sim {
            mode: RobotMode::PowerOff,
            safety,
            polls_until_idle: 0,
            unlock_attempts: 0,
            playing: false,
        };
        for line in BufReader::new(s).lines() {
            let Ok(line) = line else { return };
            let r = sim.answer(&line);
            if w.write_all(format!("{r}\n").as_bytes()).is_err() {
                return;
            }
        }
    });
    (addr, h)
}

/// A server that sends `greeting`, then answers every line with `answer` (None: stay silent; "CLOSE": close).
fn start_fixed(
    greeting: &'static str,
    answer: Option<&'static str>,
) -> (SocketAddr, JoinHandle<()>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let h = std::thread::spawn(move || {
        let (s, _) = l.accept().unwrap();
        let mut w = s.try_clone().unwrap();
        let _ = w.write_all(greeting.as_bytes());
        for line in BufReader::new(s).lines() {
            if line.is_err() {
                return;
            }
            match answer {
                Some("CLOSE") => {
                    let _ = w.shutdown(std::net::Shutdown::Both);
                    return;
                }
                Some(a) => {
                    let _ = w.write_all(a.as_bytes());
                }
                None => {}
            }
        }
    });
    (addr, h)
}

const T: Duration = Duration::from_millis(500);

#[test]
fn power_up_sequence_and_status() {
    let (addr, h) = start_sim(SafetyStatus::Normal);
    let mut d = DashboardClient::connect(addr, T).unwrap();
    assert_eq!(d.greeting(), "Connected: Universal Robots Dashboard Server");
    assert_eq!(d.robot_mode().unwrap(), RobotMode::PowerOff);
    assert!(
        matches!(d.play(), Err(DashboardError::Refused { reply, .. }) if reply == "Failed to execute: play")
    );
    d.power_on().unwrap();
    d.wait_for_robot_mode(RobotMode::Idle, Duration::from_secs(5))
        .unwrap();
    d.brake_release().unwrap();
    assert_eq!(d.robot_mode().unwrap(), RobotMode::Running);
    assert_eq!(d.safety_status().unwrap(), SafetyStatus::Normal);
    assert_eq!(d.safety_mode().unwrap(), SafetyStatus::Normal);
    d.play().unwrap();
    let ps = d.program_state().unwrap();
    assert_eq!(ps.state, ProgramState::Playing);
    assert_eq!(ps.program, "urcem_control");
    assert!(d.is_program_running().unwrap());
    d.pause().unwrap();
    d.stop().unwrap();
    assert_eq!(d.program_state().unwrap().state, ProgramState::Stopped);
    let v = d.polyscope_version().unwrap();
    assert_eq!((v.major, v.minor, v.bugfix, v.build), (5, 11, 1, 108318));
    assert!(d.is_in_remote_control().unwrap());
    d.close_popup().unwrap();
    d.close_safety_popup().unwrap();
    d.power_off().unwrap();
    let e = d.request("fly to the moon").unwrap_err();
    assert!(
        matches!(&e, DashboardError::NotUnderstood { reply, .. } if reply == "could not understand: 'fly to the moon'")
    );
    d.quit().unwrap();
    h.join().unwrap();
}

#[test]
fn protective_stop_unlock_too_soon_then_ok() {
    let (addr, h) = start_sim(SafetyStatus::ProtectiveStop);
    let mut d = DashboardClient::connect(addr, T).unwrap();
    assert_eq!(d.safety_status().unwrap(), SafetyStatus::ProtectiveStop);
    let e = d.unlock_protective_stop().unwrap_err();
    assert!(
        matches!(&e, DashboardError::UnlockTooSoon { reply } if reply.starts_with("Cannot unlock protective stop"))
    );
    d.close_safety_popup().unwrap();
    d.unlock_protective_stop().unwrap();
    d.wait_for_safety_status(SafetyStatus::Normal, Duration::from_secs(1))
        .unwrap();
    drop(d);
    h.join().unwrap();
}

#[test]
fn wrong_greeting_is_not_a_dashboard() {
    let (addr, _h) = start_fixed("SSH-2.0-OpenSSH_9.6\n", None);
    let e = DashboardClient::connect(addr, T).unwrap_err();
    assert!(
        matches!(&e, DashboardError::NotDashboard { greeting } if greeting == "SSH-2.0-OpenSSH_9.6"),
        "{e:?}"
    );
}

#[test]
fn unexpected_reply_shows_its_text() {
    let (addr, _h) = start_fixed(
        "Connected: Universal Robots Dashboard Server\n",
        Some("Robotmode: DANCING\n"),
    );
    let mut d = DashboardClient::connect(addr, T).unwrap();
    let e = d.robot_mode().unwrap_err();
    assert!(e.to_string().contains("Robotmode: DANCING"), "{e}");
    let e = d.power_on().unwrap_err();
    assert!(
        matches!(&e, DashboardError::Unexpected { source, .. } if source.reply == "Robotmode: DANCING"),
        "{e:?}"
    );
}

#[test]
fn silent_server_times_out() {
    let (addr, _h) = start_fixed("Connected: Universal Robots Dashboard Server\n", None);
    let mut d = DashboardClient::connect(addr, Duration::from_millis(100)).unwrap();
    assert!(
        matches!(d.robot_mode(), Err(DashboardError::Timeout { command }) if command == "robotmode")
    );
    // no greeting at all
    let (addr, _h2) = start_fixed("", None);
    assert!(matches!(
        DashboardClient::connect(addr, Duration::from_millis(100)),
        Err(DashboardError::Timeout { .. })
    ));
    // half a line, never finished
    let (addr, _h3) = start_fixed(
        "Connected: Universal Robots Dashboard Server\n",
        Some("Robotmode: RUN"),
    );
    let mut d = DashboardClient::connect(addr, Duration::from_millis(100)).unwrap();
    assert!(matches!(
        d.robot_mode(),
        Err(DashboardError::Timeout { .. })
    ));
}

#[test]
fn closing_server_is_disconnected() {
    let (addr, _h) = start_fixed(
        "Connected: Universal Robots Dashboard Server\n",
        Some("CLOSE"),
    );
    let mut d = DashboardClient::connect(addr, T).unwrap();
    assert!(matches!(
        d.brake_release(),
        Err(DashboardError::Disconnected { .. })
    ));
}

#[test]
fn endless_line_is_malformed_not_unbounded() {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    // The server keeps the connection open until the client has its answer (a close could reset it first).
    let (done, client_done) = std::sync::mpsc::channel::<()>();
    let _h = std::thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        let _ = s.write_all(b"Connected: Universal Robots Dashboard Server\n");
        let junk = vec![b'x'; 8192];
        let _ = s.write_all(&junk);
        let _ = client_done.recv();
    });
    let mut d = DashboardClient::connect(addr, T).unwrap();
    let e = d.robot_mode().unwrap_err();
    drop(done);
    assert!(
        matches!(
            e,
            DashboardError::Malformed {
                what: "reply line too long",
                ..
            }
        ),
        "{e:?}"
    );
}

#[test]
fn connect_to_closed_port_fails() {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    drop(l);
    assert!(matches!(
        DashboardClient::connect(addr, T),
        Err(DashboardError::Connect { .. })
    ));
}
