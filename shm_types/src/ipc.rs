//! A small typed layer over iceoryx2: open a topic by its frame type, without repeating QoS.
//!
//! - A [`Domain`] is a directory of its own under the stack's private shared-memory root ([`crate::shm_root`]):
//!   parallel tests, a demo and a production stack on one host never see each other's services, and no other user
//!   can enter, read, block or squat any of them.
//! - Every iceoryx2 resource is a file under that directory ([`Service`], iceoryx2's `ipc` service with its
//!   `/dev/shm` segments replaced by the file-backed ones), never a POSIX shared-memory name in `/dev/shm`.
//! - Topics are single-writer ([`MAX_PUBLISHERS`] = 1): a second live publisher is refused.
//! - Subscribers see the latest: the service overflows safely (the oldest sample is dropped, a publisher never
//!   blocks), buffers are small, and [`Subscriber::latest`] drains the queue and returns the newest valid frame.
//! - Every topic has an event service of the same name; a [`Publisher`] notifies after each frame, a
//!   [`Subscriber::wait`] sleeps until the next one.
//! - The frame layout ([`Frame::LAYOUT`]) is a service attribute, checked on open: a peer built with another layout
//!   is refused with an error naming both layouts. Each frame's header carries it too, and is checked on receive.
//! - Creating a [`Node`] cleans up the resources of dead nodes of the domain, so a process restarted after SIGKILL
//!   gets its publisher slot back.

use core::marker::PhantomData;
use core::time::Duration;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeSpecifier, AttributeVerifier};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;

use crate::frames::Frame;
pub use crate::iox_service::Service;
use crate::shm_root::{self, ShmRootError};
use crate::validate::{FrameError, RejectCounts};
use iceoryx2::service::Service as _;

/// At most one live publisher per topic.
pub const MAX_PUBLISHERS: usize = 1;
/// Subscribers per topic (planner, recorder, CLI, tests, with room for restarts).
pub const MAX_SUBSCRIBERS: usize = 16;
/// Nodes per service.
pub const MAX_NODES: usize = 32;
/// Largest subscriber buffer a topic supports (the recorder and the truth readers use it; everyone else uses a small
/// one): 0.5 s of urcem-sim's 500 Hz `WorldTruth`, so a reader descheduled for a few hundred ms on a loaded machine
/// (a recorder compressing a chunk) loses no frame (with 64, a loaded test run lost 13 truth frames).
pub const MAX_BUFFER: usize = 256;
/// The default subscriber buffer: small, the newest frame wins.
pub const DEFAULT_BUFFER: usize = 2;
/// History delivered to a new subscriber: the last frame.
pub const HISTORY: usize = 1;
/// Notifiers and listeners per event service.
pub const MAX_EVENT_PORTS: usize = 16;

const LAYOUT_KEY: &[u8] = b"urcem.layout";

/// Errors of the IPC layer. Each names the topic (and where it applies the layouts) so a log line says what to fix.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IpcError {
    /// The domain name is not usable as a resource prefix.
    #[error("invalid iceoryx2 domain `{domain}`: {reason}")]
    InvalidDomain {
        /// The name given.
        domain: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The domain's directory, or the shared-memory root above it, cannot be used (another user's, others may
    /// enter it, or this process may not): `permission denied on <path>: why`.
    #[error("iceoryx2 domain `{domain}`: {source}")]
    ShmRoot {
        /// Domain.
        domain: String,
        /// What is wrong with which directory.
        source: ShmRootError,
    },
    /// A node could not be created.
    #[error("cannot create iceoryx2 node `{node}` in domain `{domain}`: {source:?}")]
    Node {
        /// Node name.
        node: String,
        /// Domain.
        domain: String,
        /// iceoryx2's error.
        source: NodeCreationFailure,
    },
    /// The peer that created the topic was built with another frame layout.
    #[error(
        "topic `{service}` in domain `{domain}` was created by a peer with frame layout {theirs} but this build of \
         {frame} has layout {ours:#010x}: rebuild both from the same sources"
    )]
    LayoutMismatch {
        /// Topic.
        service: String,
        /// Domain.
        domain: String,
        /// Frame type.
        frame: &'static str,
        /// This build's layout hash.
        ours: u32,
        /// The peer's layout, as found in the service's attributes (or a description when unreadable).
        theirs: String,
    },
    /// The topic exists with a payload type iceoryx2 considers incompatible (another size or type name).
    #[error(
        "topic `{service}` in domain `{domain}` carries another payload type than {frame} (layout {ours:#010x}); \
         the peer was built from other sources or another iceoryx2 version"
    )]
    IncompatibleType {
        /// Topic.
        service: String,
        /// Domain.
        domain: String,
        /// Frame type.
        frame: &'static str,
        /// This build's layout.
        ours: u32,
    },
    /// Another publisher is alive on this single-writer topic.
    #[error(
        "topic `{service}` in domain `{domain}` already has a live publisher (single-writer topic)"
    )]
    PublisherExists {
        /// Topic.
        service: String,
        /// Domain.
        domain: String,
    },
    /// Any other iceoryx2 failure, with its description.
    #[error("iceoryx2 failure on `{service}` in domain `{domain}` while {what}: {detail}")]
    Iceoryx {
        /// Topic.
        service: String,
        /// Domain.
        domain: String,
        /// What was being done.
        what: &'static str,
        /// iceoryx2's error, formatted.
        detail: String,
    },
}

/// The prefix of every iceoryx2 file in a domain's directory.
const PREFIX: &str = "iox2_";
/// The longest unix socket path (`sun_path`, 108 bytes with its NUL).
const MAX_SOCKET_PATH: usize = 107;
/// The longest file name iceoryx2 gives a unix socket in a domain's directory: an event's socket is named by a
/// listener id (a u128 in decimal, up to 39 digits) with the suffix `.event`.
const LONGEST_SOCKET_NAME: usize = PREFIX.len() + 39 + ".event".len();

/// One urcem stack's iceoryx2 resources: the directory `<root>/<name>` under the private shared-memory root
/// ([`shm_root`]), which only this user can enter.
#[derive(Debug, Clone)]
pub struct Domain {
    name: String,
    dir: PathBuf,
    config: iceoryx2::config::Config,
}

impl Domain {
    /// The default domain of a production stack.
    pub const DEFAULT: &'static str = "urcem";
    /// What a domain name may be, in the words config errors use.
    pub const ALLOWED: &'static str = "1 to 32 characters of [A-Za-z0-9_-]";

    /// A domain from a name of 1–32 characters `[A-Za-z0-9_-]`, under this process's shared-memory root
    /// ([`shm_root::resolve`]: `URCEM_SHM_ROOT`, else the user's default). Touches no file: the directories are
    /// made and checked by [`Self::node`].
    pub fn new(name: &str) -> Result<Self, IpcError> {
        Self::in_root(name, &shm_root::resolve())
    }

    /// A domain under the shared-memory root `root` (tests use a root of their own).
    pub fn in_root(name: &str, root: &Path) -> Result<Self, IpcError> {
        quiet_iceoryx_logs();
        let bad = |reason| {
            Err(IpcError::InvalidDomain {
                domain: name.to_string(),
                reason,
            })
        };
        if name.is_empty() || name.len() > 32 {
            return bad("must be 1 to 32 characters long");
        }
        if !name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            return bad("only ASCII letters, digits, `_` and `-` are allowed");
        }
        let dir = root.join(name);
        if dir.as_os_str().len() + 1 + LONGEST_SOCKET_NAME > MAX_SOCKET_PATH {
            return bad(
                "its directory under the shared-memory root is too long for a unix socket path: use a shorter \
                 name or root (URCEM_SHM_ROOT)",
            );
        }
        let mut config = iceoryx2::config::Config::global_config().clone();
        config.global.prefix =
            FileName::new(PREFIX.as_bytes()).expect("the prefix is a valid file name");
        let dir_str = dir.to_str().ok_or(IpcError::InvalidDomain {
            domain: name.to_string(),
            reason: "the shared-memory root is not valid UTF-8",
        })?;
        let root_path = iceoryx2::prelude::Path::new(dir_str.as_bytes()).map_err(|_| {
            IpcError::InvalidDomain {
                domain: name.to_string(),
                reason: "the shared-memory root is not a path iceoryx2 accepts",
            }
        })?;
        config.global.set_root_path(&root_path);
        Ok(Self {
            name: name.to_string(),
            dir,
            config,
        })
    }

    /// The directory that holds every iceoryx2 resource of this domain.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Creates the root and the domain's directory if missing (mode 0700) and checks that only this user can
    /// enter them (see [`shm_root`]).
    pub fn ensure_private(&self) -> Result<(), IpcError> {
        let wrap = |source| IpcError::ShmRoot {
            domain: self.name.clone(),
            source,
        };
        if let Some(root) = self.dir.parent() {
            shm_root::ensure_private_dir(root).map_err(wrap)?;
        }
        shm_root::ensure_private_dir(&self.dir).map_err(wrap)?;
        Ok(())
    }

    /// The domain's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Creates a node in this domain and removes the resources of the domain's dead nodes first. Makes and checks
    /// the domain's directory first ([`Self::ensure_private`]).
    pub fn node(&self, node_name: &str) -> Result<Node, IpcError> {
        let node_err = |source| IpcError::Node {
            node: node_name.to_string(),
            domain: self.name.clone(),
            source,
        };
        let name =
            NodeName::new(node_name).map_err(|_| node_err(NodeCreationFailure::InternalError))?;
        self.ensure_private()?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Service>()
            .map_err(|e| {
                permission_problem(&self.name, &self.dir, &format!("{e:?}"))
                    .unwrap_or_else(|| node_err(e))
            })?;
        let cleanup = node.try_cleanup_dead_nodes();
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            tracing::info!(
                domain = %self.name,
                cleaned = cleanup.cleanups,
                failed = cleanup.failed_cleanups,
                "removed resources of dead iceoryx2 nodes"
            );
        }
        Ok(Node {
            node,
            domain: self.name.clone(),
            dir: self.dir.clone(),
        })
    }
}

/// When an iceoryx2 operation failed for want of permission, the error naming the path: a file in the domain's
/// directory that belongs to another user (made by another account running the same domain), or the directory
/// itself when iceoryx2 says `InsufficientPermissions` of a file it names not. `None` when permissions are not the
/// cause.
fn permission_problem(domain: &str, dir: &Path, detail: &str) -> Option<IpcError> {
    let denied = |path: PathBuf, reason: String| IpcError::ShmRoot {
        domain: domain.to_string(),
        source: ShmRootError::PermissionDenied { path, reason },
    };
    let me = shm_root::euid();
    if let Some((path, uid)) = foreign_entry(dir, me, 3) {
        return Some(denied(
            path,
            format!(
                "owned by uid {uid}, not by this process's uid {me}: run every process of a stack as one user \
                 (iceoryx2 said {detail})"
            ),
        ));
    }
    detail.contains("InsufficientPermissions").then(|| {
        denied(
            dir.to_path_buf(),
            format!("iceoryx2 could not open or create a file in it ({detail})"),
        )
    })
}

/// The first entry under `dir` (down to `depth` levels) not owned by `me`, with its owner.
fn foreign_entry(dir: &Path, me: u32, depth: usize) -> Option<(PathBuf, u32)> {
    let entries = std::fs::read_dir(dir).ok()?;
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(m) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if m.uid() != me {
            return Some((path, m.uid()));
        }
        if m.is_dir()
            && depth > 1
            && let Some(found) = foreign_entry(&path, me, depth - 1)
        {
            return Some(found);
        }
    }
    None
}

fn quiet_iceoryx_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

/// A process's handle on its domain: creates publishers and subscribers.
#[derive(Debug)]
pub struct Node {
    node: iceoryx2::node::Node<Service>,
    domain: String,
    dir: PathBuf,
}

type PubSubFactory<F> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, F, ()>;

impl Node {
    /// The domain's name.
    pub fn domain(&self) -> &str {
        &self.domain
    }

    /// Removes resources of dead nodes (also done on creation); returns (cleaned, failed).
    pub fn cleanup_dead_nodes(&self) -> (u64, u64) {
        let s = self.node.try_cleanup_dead_nodes();
        (s.cleanups, s.failed_cleanups)
    }

    fn err(&self, service: &str, what: &'static str, detail: impl core::fmt::Debug) -> IpcError {
        let detail = format!("{detail:?}");
        permission_problem(&self.domain, &self.dir, &detail).unwrap_or_else(|| IpcError::Iceoryx {
            service: service.into(),
            domain: self.domain.clone(),
            what,
            detail,
        })
    }

    fn service_name(&self, service: &str) -> Result<ServiceName, IpcError> {
        ServiceName::new(service).map_err(|e| self.err(service, "naming the service", e))
    }

    /// The one place the topic QoS is set: every peer must request the same values.
    fn topic_builder<F: Frame>(
        &self,
        name: &ServiceName,
    ) -> iceoryx2::service::builder::publish_subscribe::Builder<F, (), Service> {
        self.node
            .service_builder(name)
            .publish_subscribe::<F>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(MAX_BUFFER)
            .history_size(HISTORY)
            .enable_safe_overflow(true)
    }

    fn open_topic<F: Frame>(&self) -> Result<PubSubFactory<F>, IpcError> {
        let service = F::SERVICE;
        let name = self.service_name(service)?;
        let key = AttributeKey::new(LAYOUT_KEY)
            .map_err(|e| self.err(service, "building the layout attribute", e))?;
        let value = layout_value(F::LAYOUT);
        let value = AttributeValue::new(value.as_bytes())
            .map_err(|e| self.err(service, "building the layout attribute", e))?;
        let verifier = AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| self.err(service, "building the layout attribute", e))?;
        let result = self
            .topic_builder::<F>(&name)
            .open_or_create_with_attributes(&verifier);
        match result {
            Ok(f) => Ok(f),
            Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(e)) => {
                use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as E;
                match e {
                    E::IncompatibleAttributes => Err(IpcError::LayoutMismatch {
                        service: service.into(),
                        domain: self.domain.clone(),
                        frame: F::NAME,
                        ours: F::LAYOUT,
                        theirs: self
                            .peer_layout(&name)
                            .unwrap_or_else(|| "(none recorded)".into()),
                    }),
                    E::IncompatibleTypes => Err(IpcError::IncompatibleType {
                        service: service.into(),
                        domain: self.domain.clone(),
                        frame: F::NAME,
                        ours: F::LAYOUT,
                    }),
                    other => Err(self.err(service, "opening the topic", other)),
                }
            }
            Err(e) => Err(self.err(service, "opening or creating the topic", e)),
        }
    }

    /// Reads the layout attribute of an existing topic, whatever its payload type.
    fn peer_layout(&self, name: &ServiceName) -> Option<String> {
        let details =
            Service::details(name, self.node.config(), MessagingPattern::PublishSubscribe)
                .ok()
                .flatten()?;
        let key = AttributeKey::new(LAYOUT_KEY).ok()?;
        let v = details.static_details.attributes().key_value(&key, 0)?;
        Some(String::from_utf8_lossy(v.as_bytes()).into_owned())
    }

    fn open_event(
        &self,
        service: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Service>, IpcError> {
        let name = self.service_name(service)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(MAX_EVENT_PORTS)
            .max_listeners(MAX_EVENT_PORTS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| self.err(service, "opening the wake-up event", e))
    }

    /// The single publisher of topic `F::SERVICE`. Fails with [`IpcError::PublisherExists`] while another lives.
    pub fn publisher<F: Frame>(&self) -> Result<Publisher<F>, IpcError> {
        let factory = self.open_topic::<F>()?;
        let publisher = match factory.publisher_builder().create() {
            Ok(p) => p,
            Err(iceoryx2::port::publisher::PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                // A publisher that died a moment ago may not have been cleaned yet: clean and retry once.
                self.cleanup_dead_nodes();
                factory
                    .publisher_builder()
                    .create()
                    .map_err(|_| IpcError::PublisherExists {
                        service: F::SERVICE.into(),
                        domain: self.domain.clone(),
                    })?
            }
            Err(e) => return Err(self.err(F::SERVICE, "creating the publisher", e)),
        };
        let notifier = self
            .open_event(F::SERVICE)?
            .notifier_builder()
            .create()
            .map_err(|e| self.err(F::SERVICE, "creating the notifier", e))?;
        Ok(Publisher {
            publisher,
            notifier,
            seq: 0,
            _f: PhantomData,
        })
    }

    /// A subscriber to `F::SERVICE` with the default small buffer (the newest frame wins).
    pub fn subscriber<F: Frame>(&self) -> Result<Subscriber<F>, IpcError> {
        self.subscriber_with_buffer(DEFAULT_BUFFER)
    }

    /// A subscriber with a buffer of `buffer` frames (clamped to 1..=[`MAX_BUFFER`]); the recorder uses a large one.
    pub fn subscriber_with_buffer<F: Frame>(
        &self,
        buffer: usize,
    ) -> Result<Subscriber<F>, IpcError> {
        let factory = self.open_topic::<F>()?;
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, MAX_BUFFER))
            .create()
            .map_err(|e| self.err(F::SERVICE, "creating the subscriber", e))?;
        let listener = self
            .open_event(F::SERVICE)?
            .listener_builder()
            .create()
            .map_err(|e| self.err(F::SERVICE, "creating the listener", e))?;
        Ok(Subscriber {
            subscriber,
            listener,
            stats: SubscriberStats::default(),
            last_seq: None,
        })
    }
}

fn layout_value(layout: u32) -> String {
    format!("{layout:#010x}")
}

/// Why a publish failed. Plain and `Copy`: it happens on hot paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublishError {
    /// No sample could be loaned from shared memory.
    Loan,
    /// The sample could not be delivered.
    Send,
}

impl core::fmt::Display for PublishError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Loan => write!(f, "no shared-memory sample could be loaned"),
            Self::Send => write!(f, "the sample could not be delivered"),
        }
    }
}

impl std::error::Error for PublishError {}

/// The single writer of a topic. Publishing is allocation-free and never blocks.
pub struct Publisher<F: Frame> {
    publisher: IoxPublisher<Service, F, ()>,
    notifier: Notifier<Service>,
    seq: u64,
    _f: PhantomData<F>,
}

impl<F: Frame> core::fmt::Debug for Publisher<F> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Publisher")
            .field("service", &F::SERVICE)
            .field("seq", &self.seq)
            .finish()
    }
}

impl<F: Frame> Publisher<F> {
    /// Publishes `frame`: sets `header.seq` (consecutive from 0) and `header.layout`, then wakes subscribers.
    /// Returns the sequence number used. The caller sets the stamps.
    pub fn publish(&mut self, frame: &F) -> Result<u64, PublishError> {
        let mut f = *frame;
        let seq = self.seq;
        f.header_mut().seq = seq;
        f.header_mut().layout = F::LAYOUT;
        self.publish_raw(&f)?;
        self.seq += 1;
        Ok(seq)
    }

    /// Publishes `frame` exactly as given (header untouched). For replays and tests of bad peers.
    pub fn publish_raw(&mut self, frame: &F) -> Result<(), PublishError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|_| PublishError::Loan)?;
        let sample = sample.write_payload(*frame);
        sample.send().map_err(|_| PublishError::Send)?;
        // A failed wake-up is not a lost frame: subscribers that poll still see it.
        let _ = self.notifier.notify();
        Ok(())
    }

    /// The sequence number the next frame will get.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }
}

/// What a subscriber has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubscriberStats {
    /// Valid frames handed to the caller, or skipped because a newer one was taken by [`Subscriber::latest`].
    pub received: u64,
    /// Valid frames skipped by [`Subscriber::latest`] in favour of a newer one.
    pub superseded: u64,
    /// Frames rejected, by reason.
    pub rejected: RejectCounts,
    /// Frames missing by sequence number (overflowed or never sent).
    pub gaps: u64,
    /// Times the sequence number went back (the publisher restarted).
    pub restarts: u64,
}

/// Why a receive failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReceiveError {
    /// iceoryx2 could not receive (connection to a publisher failed).
    Receive,
    /// Waiting on the wake-up event failed.
    Wait,
}

impl core::fmt::Display for ReceiveError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Receive => write!(f, "receiving from shared memory failed"),
            Self::Wait => write!(f, "waiting for the wake-up event failed"),
        }
    }
}

impl std::error::Error for ReceiveError {}

/// A subscriber: validates every frame (layout, NaN/inf, counts), counts rejections, tracks sequence gaps.
pub struct Subscriber<F: Frame> {
    subscriber: IoxSubscriber<Service, F, ()>,
    listener: Listener<Service>,
    stats: SubscriberStats,
    last_seq: Option<u64>,
}

impl<F: Frame> core::fmt::Debug for Subscriber<F> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Subscriber")
            .field("service", &F::SERVICE)
            .field("stats", &self.stats)
            .finish()
    }
}

/// Checks a received frame: layout first, then values.
pub fn check_frame<F: Frame>(frame: &F) -> Result<(), FrameError> {
    let layout = frame.header().layout;
    if layout != F::LAYOUT {
        return Err(FrameError::Layout {
            found: layout,
            expected: F::LAYOUT,
        });
    }
    frame.validate()
}

impl<F: Frame> Subscriber<F> {
    /// The next valid frame in order, if any. Invalid frames are counted and skipped.
    pub fn next_frame(&mut self) -> Result<Option<F>, ReceiveError> {
        loop {
            let Some(sample) = self
                .subscriber
                .receive()
                .map_err(|_| ReceiveError::Receive)?
            else {
                return Ok(None);
            };
            let frame = *sample.payload();
            drop(sample);
            if let Some(f) = self.accept(frame) {
                return Ok(Some(f));
            }
        }
    }

    /// Drains the queue and returns the newest valid frame, if any arrived since the last call.
    pub fn latest(&mut self) -> Result<Option<F>, ReceiveError> {
        let mut newest = None;
        while let Some(f) = self.next_frame()? {
            if newest.is_some() {
                self.stats.superseded += 1;
            }
            newest = Some(f);
        }
        Ok(newest)
    }

    fn accept(&mut self, frame: F) -> Option<F> {
        if let Err(e) = check_frame(&frame) {
            self.stats.rejected.count(&e);
            return None;
        }
        let seq = frame.header().seq;
        if let Some(last) = self.last_seq {
            if seq > last + 1 {
                self.stats.gaps += seq - last - 1;
            } else if seq <= last {
                self.stats.restarts += 1;
            }
        }
        self.last_seq = Some(seq);
        self.stats.received += 1;
        Some(frame)
    }

    /// Sleeps until a publisher signals a new frame, a signal arrives or `timeout` passes; returns whether a
    /// wake-up arrived.
    /// Frames are then taken with [`Self::latest`] or [`Self::next_frame`].
    pub fn wait(&mut self, timeout: Duration) -> Result<bool, ReceiveError> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(n) => Ok(n > 0),
            // A signal (SIGTERM, SIGINT, SIGCHLD) woke us: not an error, the caller checks its own flags.
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
            Err(_) => Err(ReceiveError::Wait),
        }
    }

    /// Consumes pending wake-ups without sleeping.
    pub fn clear_wakeups(&mut self) -> Result<(), ReceiveError> {
        self.listener
            .try_wait(|_| {})
            .map(|_| ())
            .map_err(|_| ReceiveError::Wait)
    }

    /// What this subscriber has seen so far.
    pub fn stats(&self) -> SubscriberStats {
        self.stats
    }

    /// The listener, for a custom iceoryx2 WaitSet over several topics ([`wait_any`]).
    pub fn listener(&self) -> &Listener<Service> {
        &self.listener
    }
}

/// Sleeps until the publisher of any of `listeners` (the [`Subscriber::listener`]s of several topics) signals a new
/// frame, a signal arrives or `timeout` passes; returns whether a wake-up arrived. The wake-ups stay pending: take
/// the frames, then consume them with [`Subscriber::clear_wakeups`] on each subscriber before the next wait (else it
/// returns at once). For a process that must act on whichever topic speaks first (the planner: a new state or a new
/// mocap frame); one topic alone is [`Subscriber::wait`].
pub fn wait_any(listeners: &[&Listener<Service>], timeout: Duration) -> Result<bool, ReceiveError> {
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Service>()
        .map_err(|_| ReceiveError::Wait)?;
    let guards = listeners
        .iter()
        .map(|l| waitset.attach_notification(*l))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| ReceiveError::Wait)?;
    let mut woke = false;
    let run = waitset.wait_and_process_once_with_timeout(
        |_| {
            woke = true;
            CallbackProgression::Continue
        },
        timeout,
    );
    drop(guards);
    match run {
        Ok(_) => Ok(woke),
        Err(_) => Err(ReceiveError::Wait),
    }
}

/// Creates a topic with an arbitrary layout attribute, as a peer built from other sources would. For tests of the
/// layout check only.
#[doc(hidden)]
pub fn create_topic_with_foreign_layout<F: Frame>(
    node: &Node,
    layout: &str,
) -> Result<PubSubFactory<F>, IpcError> {
    let service = F::SERVICE;
    let name = node.service_name(service)?;
    let key = AttributeKey::new(LAYOUT_KEY)
        .map_err(|e| node.err(service, "building the layout attribute", e))?;
    let value = AttributeValue::new(layout.as_bytes())
        .map_err(|e| node.err(service, "building the attribute", e))?;
    let spec = AttributeSpecifier::new()
        .define(&key, &value)
        .map_err(|e| node.err(service, "building the attribute", e))?;
    node.topic_builder::<F>(&name)
        .create_with_attributes(&spec)
        .map_err(|e| node.err(service, "creating the topic", e))
}

use iceoryx2::service::attribute::AttributeValue;
