//! The one place uvs talks to iceoryx2.
//!
//! * [`Bus`]: one iceoryx2 node per process, under a per-run prefix (so runs and tests never
//!   cross), with SIGINT/SIGTERM turned into a clean stop of the wait loop;
//! * [`Publisher`] / [`Subscriber`]: typed pub/sub of small `Copy` samples, each send followed by
//!   a notification on the topic's companion event service, so subscribers block instead of
//!   spinning;
//! * [`FramePublisher`] / [`FrameSubscriber`]: `[u8]` slices with a [`FrameHeader`], rendered
//!   into and read from the loaned shared memory in place;
//! * [`serve`]: the wait loop of a service: blocks on a WaitSet over its subscribers (or spins,
//!   for measurement) and calls back on every wake-up;
//! * [`remove_run_files`]: removes what a run's prefix left in /dev/shm and /tmp/iceoryx2.
//!
//! iceoryx2's own log goes to `tracing` (the `tracing` feature of iceoryx2), errors only unless
//! `IOX2_LOG_LEVEL` asks for more ([`quiet_iceoryx2`]); and the first [`Bus`] a process opens
//! makes its config iceoryx2's global one, so iceoryx2 never looks for a config file of its own
//! (and warns that it found none) when it cleans up after a dead node.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use std::fmt::Debug;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use thiserror::Error;
use uvs_msg::{FrameHeader, Sequenced};

type Ipc = ipc::Service;

/// A bus failure, with what was being done.
#[derive(Debug, Error)]
pub enum BusError {
    /// The run prefix is not a valid file-name prefix.
    #[error("run prefix {0:?} is invalid: use 1-32 characters of [A-Za-z0-9_-]")]
    BadPrefix(String),
    /// A live process of another run already holds this node name under this prefix.
    #[error("run prefix {prefix:?} is in use: a live process (pid {pid}) is already its {name}")]
    PrefixInUse {
        /// The prefix.
        prefix: String,
        /// The node name.
        name: String,
        /// The other process.
        pid: u32,
    },
    /// An iceoryx2 call failed.
    #[error("{what}: {detail}")]
    Ipc {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
}

fn ipc_err(what: impl Into<String>) -> impl FnOnce(&dyn Debug) -> BusError {
    let what = what.into();
    move |e| BusError::Ipc {
        what,
        detail: format!("{e:?}"),
    }
}

macro_rules! try_ipc {
    ($e:expr, $($what:tt)*) => {
        $e.map_err(|e| ipc_err(format!($($what)*))(&e))
    };
}

/// Sizes of one topic's queues.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a subscriber can queue.
    pub buffer: usize,
    /// Samples a subscriber can hold at once (the latency stage holds h frames).
    pub borrowed: usize,
    /// Samples a late subscriber receives on connect.
    pub history: usize,
    /// Samples a publisher can loan at once.
    pub loans: usize,
    /// Largest number of subscribers (the recorder and the probe subscribe too).
    pub subscribers: usize,
    /// Largest number of publishers.
    pub publishers: usize,
    /// When a subscriber's queue is full: `true` drops its oldest sample (real time), `false`
    /// makes the publisher wait until there is room (lock-step: no sample is ever lost).
    pub overflow: bool,
}

impl Default for Qos {
    fn default() -> Self {
        Self {
            buffer: 8,
            borrowed: 2,
            history: 0,
            loans: 2,
            subscribers: 4,
            publishers: 2,
            overflow: true,
        }
    }
}

fn backpressure(qos: &Qos) -> BackpressureStrategy {
    if qos.overflow {
        BackpressureStrategy::DiscardData
    } else {
        BackpressureStrategy::RetryUntilDelivered
    }
}

/// How a service waits for input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitMode {
    /// Block on the WaitSet (the default: the machine has two cores).
    Block,
    /// Poll in a loop (for latency measurements only).
    Spin,
}

/// One process's iceoryx2 node under a run prefix. When it closes and no node of the run is
/// left, it removes the run's management segment ([`close_if_last`]).
pub struct Bus {
    node: Node<Ipc>,
    config: Config,
    // Dropped after `node` (fields drop in order): it looks for live nodes once this one is gone.
    _last_out: LastOut,
}

/// Calls [`close_if_last`] when dropped, after the node it goes with ([`Bus`]).
struct LastOut {
    prefix: String,
}

impl Drop for LastOut {
    fn drop(&mut self) {
        close_if_last(&self.prefix);
    }
}

/// The end of the name of the per-prefix management segment that iceoryx2 makes with a run's
/// first node and leaves in /dev/shm after its last.
const MANAGEMENT_SUFFIX: &str = ".global_mgmt";

/// If no node of run `prefix` is alive or being made, removes the run's management segment,
/// which iceoryx2 leaves after the last node: so the last process of a run to close its bus
/// (the supervisor, or the services it left behind when it was killed) leaves nothing in
/// /dev/shm. A node is gone only once every port of it is dropped, so a process calls this
/// when it has dropped them all (a service's `exit`); [`Bus`] calls it when it drops. Of
/// processes closing at once, the last to look finds no node: each looks after its own is
/// gone. Returns whether it found the run empty.
pub fn close_if_last(prefix: &str) -> bool {
    let Ok(config) = run_config(prefix) else {
        return false;
    };
    let mut present = false;
    let listed = Node::<Ipc>::list(&config, |state| {
        if matches!(state, NodeState::Dead(_)) {
            return CallbackProgression::Continue;
        }
        present = true;
        CallbackProgression::Stop
    });
    if listed.is_err() || present {
        return false;
    }
    let needle = run_file_prefix(prefix);
    walk_run_files(&needle, |path, is_dir| {
        !is_dir
            && path.to_string_lossy().ends_with(MANAGEMENT_SUFFIX)
            && std::fs::remove_file(path).is_ok()
    });
    true
}

/// Checks a run prefix: 1–32 characters of `[A-Za-z0-9_-]`.
pub fn check_prefix(prefix: &str) -> Result<(), BusError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 32
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(BusError::BadPrefix(prefix.to_owned()))
    }
}

/// The start of every file name of run `prefix`: `uvs_`, the prefix, and a `.`, which no
/// prefix may contain, so no run's files begin with another's (`a` and `a_b` stay apart).
pub fn run_file_prefix(prefix: &str) -> String {
    format!("uvs_{prefix}.")
}

/// iceoryx2's built-in defaults (no config file is looked for) with the run's file prefix.
fn run_config(prefix: &str) -> Result<Config, BusError> {
    check_prefix(prefix)?;
    let mut config = Config::default();
    config.global.prefix = try_ipc!(
        FileName::new(run_file_prefix(prefix).as_bytes()),
        "prefix {prefix}"
    )?;
    Ok(config)
}

/// Lets iceoryx2 log errors only (its warnings are about its own state, which uvs reports in
/// its own words), unless the environment variable `IOX2_LOG_LEVEL` sets another level. Every
/// process of uvs calls this when it sets up its logging.
pub fn quiet_iceoryx2() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Makes `config` iceoryx2's global config, once per process. iceoryx2 falls back on its global
/// config where a call has none (cleaning up a dead node whose details are gone); left unset, it
/// would search the system for a config file, warn that there is none, and use the defaults
/// without the run's prefix. iceoryx2 takes a global config only from a file, so the config is
/// written to a private temporary file, loaded and removed.
fn set_global_config(config: &Config) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let path = std::env::temp_dir().join(format!(
            "uvs-iceoryx2-{}-{}.toml",
            std::process::id(),
            uvs_msg::monotonic_ns()
        ));
        let loaded = toml::to_string(config)
            .map_err(|e| e.to_string())
            .and_then(|text| std::fs::write(&path, text).map_err(|e| e.to_string()))
            .and_then(|()| {
                let file = FilePath::new(path.as_os_str().as_encoded_bytes())
                    .map_err(|e| format!("{e:?}"))?;
                Config::setup_global_config_from_file(&file)
                    .map(|_| ())
                    .map_err(|e| format!("{e:?}"))
            });
        let _ = std::fs::remove_file(&path);
        if let Err(e) = loaded {
            tracing::debug!(error = %e, "iceoryx2's global config left to iceoryx2");
        }
    });
}

impl Bus {
    /// Opens a node named `name` under the run prefix `prefix`.
    pub fn open(prefix: &str, name: &str) -> Result<Self, BusError> {
        let config = run_config(prefix)?;
        set_global_config(&config);
        let node_name = try_ipc!(NodeName::new(name), "node name {name}")?;
        let mut live = None;
        let _ = Node::<Ipc>::list(&config, |state| {
            if let NodeState::Alive(view) = &state {
                use iceoryx2::node::NodeView;
                if let Some(d) = view.details().as_ref().filter(|d| d.name() == &node_name) {
                    live = Some(d.process_id().value() as u32);
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        });
        if let Some(pid) = live {
            return Err(BusError::PrefixInUse {
                prefix: prefix.to_owned(),
                name: name.to_owned(),
                pid,
            });
        }
        let node = try_ipc!(
            NodeBuilder::new()
                .name(&node_name)
                .config(&config)
                .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
                .create::<Ipc>(),
            "create node {name}"
        )?;
        Ok(Self {
            node,
            config,
            _last_out: LastOut {
                prefix: prefix.to_owned(),
            },
        })
    }

    /// Removes the resources of dead nodes of this run (a crashed earlier process).
    pub fn cleanup_dead_nodes(&self) {
        let state = self.node.try_cleanup_dead_nodes();
        tracing::debug!(?state, "dead-node cleanup");
    }

    /// The iceoryx2 config in use (with the run prefix).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The wake-up service of `topic`: one listener per subscriber, one notifier per publisher.
    fn event(
        &self,
        topic: &str,
        qos: &Qos,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, BusError> {
        let name = format!("{topic}/event");
        let service_name = try_ipc!(ServiceName::new(&name), "service name {name}")?;
        try_ipc!(
            self.node
                .service_builder(&service_name)
                .event()
                .max_notifiers(qos.publishers)
                .max_listeners(qos.subscribers)
                .open_or_create(),
            "open event service {name}"
        )
    }

    fn service<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        qos: &Qos,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>, BusError>
    {
        let service_name = try_ipc!(ServiceName::new(topic), "service name {topic}")?;
        try_ipc!(
            self.node
                .service_builder(&service_name)
                .publish_subscribe::<T>()
                .subscriber_max_buffer_size(qos.buffer)
                .subscriber_max_borrowed_samples(qos.borrowed)
                .history_size(qos.history)
                .max_subscribers(qos.subscribers)
                .max_publishers(qos.publishers)
                .enable_safe_overflow(qos.overflow)
                .open_or_create(),
            "open topic {topic}"
        )
    }

    /// A publisher of `T` on `topic`.
    pub fn publisher<T: Debug + Copy + ZeroCopySend + Sequenced + 'static>(
        &self,
        topic: &str,
        qos: &Qos,
    ) -> Result<Publisher<T>, BusError> {
        let service = self.service::<T>(topic, qos)?;
        let publisher = try_ipc!(
            service
                .publisher_builder()
                .max_loaned_samples(qos.loans)
                .backpressure_strategy(backpressure(qos))
                .create(),
            "publisher on {topic}"
        )?;
        let notifier = try_ipc!(
            self.event(topic, qos)?.notifier_builder().create(),
            "notifier on {topic}"
        )?;
        Ok(Publisher {
            publisher,
            notifier,
            topic: topic.to_owned(),
            seq: AtomicU64::new(0),
        })
    }

    /// A subscriber of `T` on `topic`.
    pub fn subscriber<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        qos: &Qos,
    ) -> Result<Subscriber<T>, BusError> {
        let service = self.service::<T>(topic, qos)?;
        let subscriber = try_ipc!(
            service
                .subscriber_builder()
                .buffer_size(qos.buffer)
                .create(),
            "subscriber on {topic}"
        )?;
        let listener = try_ipc!(
            self.event(topic, qos)?.listener_builder().create(),
            "listener on {topic}"
        )?;
        Ok(Subscriber {
            subscriber,
            listener,
            topic: topic.to_owned(),
        })
    }

    /// A [`Tap`] on an existing `topic`: for an observer (the probe) that attaches to a running
    /// pipeline without its config. It takes the topic's deepest queue and no listener, so
    /// publishers send it no wake-ups. `None` if the topic does not exist (yet) or has no room
    /// for another subscriber.
    pub fn tap<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: &str,
    ) -> Result<Option<Tap<T>>, BusError> {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
        let service_name = try_ipc!(ServiceName::new(topic), "service name {topic}")?;
        let service = match self
            .node
            .service_builder(&service_name)
            .publish_subscribe::<T>()
            .open()
        {
            Ok(s) => s,
            Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(ipc_err(format!("tap topic {topic}"))(&e)),
        };
        let config = service.static_config();
        let (buffer, overflow) = (
            config.subscriber_max_buffer_size(),
            config.has_safe_overflow(),
        );
        match service.subscriber_builder().buffer_size(buffer).create() {
            Ok(subscriber) => Ok(Some(Tap {
                subscriber,
                topic: topic.to_owned(),
                buffer,
                overflow,
            })),
            Err(e) => {
                tracing::warn!(topic, error = ?e, "cannot tap topic");
                Ok(None)
            }
        }
    }

    /// A listener on an existing `topic`'s wake-ups, for an observer that paces itself by one
    /// topic (the recorder by the commands, each a lock-step tick's last sample): its publishers
    /// then notify it too, once a sample, and never wait for it. `None` if the topic's wake-up
    /// service does not exist (yet) or has no room for another listener.
    pub fn wake_on(&self, topic: &str) -> Result<Option<Listener<Ipc>>, BusError> {
        use iceoryx2::service::builder::event::EventOpenError;
        let name = format!("{topic}/event");
        let service_name = try_ipc!(ServiceName::new(&name), "service name {name}")?;
        let service = match self.node.service_builder(&service_name).event().open() {
            Ok(s) => s,
            Err(EventOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(ipc_err(format!("open event service {name}"))(&e)),
        };
        match service.listener_builder().create() {
            Ok(listener) => Ok(Some(listener)),
            Err(e) => {
                tracing::warn!(topic, error = ?e, "cannot listen on topic");
                Ok(None)
            }
        }
    }

    /// A [`FrameTap`] on an existing frame `topic`: like [`Bus::tap`], for an observer that
    /// reads only the frames' headers. `None` if the topic does not exist (yet) or has no room
    /// for another subscriber.
    pub fn frame_tap(&self, topic: &str) -> Result<Option<FrameTap>, BusError> {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
        let service_name = try_ipc!(ServiceName::new(topic), "service name {topic}")?;
        let service = match self
            .node
            .service_builder(&service_name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
        {
            Ok(s) => s,
            Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(ipc_err(format!("tap frame topic {topic}"))(&e)),
        };
        let buffer = service.static_config().subscriber_max_buffer_size();
        match service.subscriber_builder().buffer_size(buffer).create() {
            Ok(subscriber) => Ok(Some(FrameTap {
                subscriber,
                topic: topic.to_owned(),
            })),
            Err(e) => {
                tracing::warn!(topic, error = ?e, "cannot tap frame topic");
                Ok(None)
            }
        }
    }

    fn frame_service(
        &self,
        topic: &str,
        qos: &Qos,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>,
        BusError,
    > {
        let service_name = try_ipc!(ServiceName::new(topic), "service name {topic}")?;
        try_ipc!(
            self.node
                .service_builder(&service_name)
                .publish_subscribe::<[u8]>()
                .user_header::<FrameHeader>()
                .subscriber_max_buffer_size(qos.buffer)
                .subscriber_max_borrowed_samples(qos.borrowed)
                .history_size(qos.history)
                .max_subscribers(qos.subscribers)
                .max_publishers(qos.publishers)
                .enable_safe_overflow(qos.overflow)
                .open_or_create(),
            "open frame topic {topic}"
        )
    }

    /// A publisher of frames of at most `max_len` bytes on `topic`.
    pub fn frame_publisher(
        &self,
        topic: &str,
        max_len: usize,
        qos: &Qos,
    ) -> Result<FramePublisher, BusError> {
        let service = self.frame_service(topic, qos)?;
        let publisher = try_ipc!(
            service
                .publisher_builder()
                .initial_max_slice_len(max_len.max(1))
                .max_loaned_samples(qos.loans)
                .backpressure_strategy(backpressure(qos))
                .create(),
            "frame publisher on {topic}"
        )?;
        let notifier = try_ipc!(
            self.event(topic, qos)?.notifier_builder().create(),
            "notifier on {topic}"
        )?;
        Ok(FramePublisher {
            publisher,
            notifier,
            topic: topic.to_owned(),
            seq: AtomicU64::new(0),
        })
    }

    /// A subscriber of frames on `topic`.
    pub fn frame_subscriber(&self, topic: &str, qos: &Qos) -> Result<FrameSubscriber, BusError> {
        let service = self.frame_service(topic, qos)?;
        let subscriber = try_ipc!(
            service
                .subscriber_builder()
                .buffer_size(qos.buffer)
                .create(),
            "frame subscriber on {topic}"
        )?;
        let listener = try_ipc!(
            self.event(topic, qos)?.listener_builder().create(),
            "listener on {topic}"
        )?;
        Ok(FrameSubscriber {
            subscriber,
            listener,
            topic: topic.to_owned(),
        })
    }
}

/// What this process has done on the bus so far: the waits and sends whose cost iceoryx2
/// carries (in 0.10 each allocates on the heap: a send its sample's shared state, a WaitSet
/// wait its event list), so that a bench or a test can tell them from its own code's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusCounters {
    /// Samples and frames sent, by every [`Publisher`] and [`FramePublisher`] of the process.
    pub sends: u64,
    /// WaitSet waits, by every [`serve`] loop of the process.
    pub waits: u64,
}

static SENDS: AtomicU64 = AtomicU64::new(0);
static WAITS: AtomicU64 = AtomicU64::new(0);

/// This process's [`BusCounters`] so far.
pub fn counters() -> BusCounters {
    BusCounters {
        sends: SENDS.load(Ordering::Relaxed),
        waits: WAITS.load(Ordering::Relaxed),
    }
}

impl std::ops::Sub for BusCounters {
    type Output = BusCounters;

    /// What was done between two readings.
    fn sub(self, earlier: BusCounters) -> BusCounters {
        BusCounters {
            sends: self.sends - earlier.sends,
            waits: self.waits - earlier.waits,
        }
    }
}

/// Publishes `T` and wakes the subscribers; numbers every sample it sends ([`Sequenced`]).
pub struct Publisher<T: Debug + Copy + ZeroCopySend + Sequenced + 'static> {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    topic: String,
    seq: AtomicU64,
}

impl<T: Debug + Copy + ZeroCopySend + Sequenced + 'static> Publisher<T> {
    /// Numbers `value`, writes it into a loaned sample, sends it and notifies.
    pub fn send(&self, mut value: T) -> Result<(), BusError> {
        value.set_seq(self.seq.fetch_add(1, Ordering::Relaxed));
        self.forward(value)
    }

    /// Sends `value` with the number it already carries (a bridge forwarding what a publisher
    /// on another host numbered: a jump still shows a sample lost anywhere before), and
    /// notifies.
    pub fn forward(&self, value: T) -> Result<(), BusError> {
        let sample = try_ipc!(self.publisher.loan_uninit(), "loan on {}", self.topic)?;
        SENDS.fetch_add(1, Ordering::Relaxed);
        try_ipc!(sample.write_payload(value).send(), "send on {}", self.topic)?;
        try_ipc!(self.notifier.notify(), "notify on {}", self.topic)?;
        Ok(())
    }

    /// Counts `n` samples this publisher was due to send and did not make (a clocked stage
    /// that skipped ticks): their numbers are never sent, so subscribers count them as gaps.
    pub fn skip(&self, n: u64) {
        self.seq.fetch_add(n, Ordering::Relaxed);
    }
}

/// Receives `T`.
pub struct Subscriber<T: Debug + Copy + ZeroCopySend + 'static> {
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    topic: String,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Subscriber<T> {
    /// The next queued sample, copied out (the small samples are a few hundred bytes).
    pub fn receive(&self) -> Result<Option<T>, BusError> {
        Ok(try_ipc!(self.subscriber.receive(), "receive on {}", self.topic)?.map(|s| *s.payload()))
    }

    /// The listener that wakes on this topic.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

/// An observer's subscriber: no wake-ups, drained on its own clock (see [`Bus::tap`]).
pub struct Tap<T: Debug + Copy + ZeroCopySend + 'static> {
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    topic: String,
    buffer: usize,
    overflow: bool,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Tap<T> {
    /// The next queued sample, copied out.
    pub fn receive(&self) -> Result<Option<T>, BusError> {
        Ok(try_ipc!(self.subscriber.receive(), "receive on {}", self.topic)?.map(|s| *s.payload()))
    }

    /// The topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Its queue depth.
    pub fn buffer(&self) -> usize {
        self.buffer
    }

    /// True if a full queue drops its oldest sample (the tap can then never hold a publisher
    /// back); false if publishers wait for room (lock-step), so the tap must be drained.
    pub fn overflows(&self) -> bool {
        self.overflow
    }
}

/// An observer's subscriber on a frame topic: no wake-ups; reads each frame's header and
/// releases the frame at once (see [`Bus::frame_tap`]).
pub struct FrameTap {
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, [u8], FrameHeader>,
    topic: String,
}

impl FrameTap {
    /// The header of the next queued frame (the frame itself is released).
    pub fn receive(&self) -> Result<Option<FrameHeader>, BusError> {
        Ok(
            try_ipc!(self.subscriber.receive(), "receive on {}", self.topic)?
                .map(|s| *s.user_header()),
        )
    }

    /// Hands the next queued frame's header and pixels to `read` (in place, in shared memory;
    /// released when `read` returns); `None` if no frame is queued.
    pub fn receive_with<R>(
        &self,
        read: impl FnOnce(&FrameHeader, &[u8]) -> R,
    ) -> Result<Option<R>, BusError> {
        Ok(
            try_ipc!(self.subscriber.receive(), "receive on {}", self.topic)?
                .map(|s| read(s.user_header(), s.payload())),
        )
    }

    /// The topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// What a subscriber wakes a service with (attached to its wait loop).
pub type Wakeup = Listener<Ipc>;

/// A loaned frame slice being written.
pub type FrameLoan = SampleMut<Ipc, [u8], FrameHeader>;
/// A received frame slice, read in place.
pub type FrameSample = Sample<Ipc, [u8], FrameHeader>;

/// Publishes frames rendered in place.
pub struct FramePublisher {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, [u8], FrameHeader>,
    notifier: Notifier<Ipc>,
    topic: String,
    seq: AtomicU64,
}

impl FramePublisher {
    /// Loans a zero-filled slice of `len` bytes in shared memory.
    pub fn loan(&self, len: usize) -> Result<FrameLoan, BusError> {
        try_ipc!(
            self.publisher.loan_slice(len),
            "loan {len} bytes on {}",
            self.topic
        )
    }

    /// Loans a slice of `src.len()` bytes and copies `src` into it (one copy, no zero-fill):
    /// how a frame is forwarded from one topic to another.
    pub fn loan_copy(&self, src: &[u8]) -> Result<FrameLoan, BusError> {
        let loan = try_ipc!(
            self.publisher.loan_slice_uninit(src.len()),
            "loan {} bytes on {}",
            src.len(),
            self.topic
        )?;
        Ok(loan.write_from_slice(src))
    }

    /// Numbers a loaned frame ([`Header::seq`](uvs_msg::Header::seq)), sends it and notifies.
    pub fn send(&self, mut frame: FrameLoan) -> Result<(), BusError> {
        frame.user_header_mut().header.seq = self.seq.fetch_add(1, Ordering::Relaxed);
        self.forward(frame)
    }

    /// Sends a loaned frame with the number its header already carries (a bridge forwarding a
    /// frame numbered on another host), and notifies.
    pub fn forward(&self, frame: FrameLoan) -> Result<(), BusError> {
        SENDS.fetch_add(1, Ordering::Relaxed);
        try_ipc!(frame.send(), "send on {}", self.topic)?;
        try_ipc!(self.notifier.notify(), "notify on {}", self.topic)?;
        Ok(())
    }

    /// Counts `n` frames this publisher was due to send and did not make (a camera that skipped
    /// exposures): their numbers are never sent, so subscribers count them as gaps.
    pub fn skip(&self, n: u64) {
        self.seq.fetch_add(n, Ordering::Relaxed);
    }
}

/// Receives frames.
pub struct FrameSubscriber {
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, [u8], FrameHeader>,
    listener: Listener<Ipc>,
    topic: String,
}

impl FrameSubscriber {
    /// The next queued frame, held in shared memory until dropped.
    pub fn receive(&self) -> Result<Option<FrameSample>, BusError> {
        try_ipc!(self.subscriber.receive(), "receive on {}", self.topic)
    }

    /// The listener that wakes on this topic.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

/// What the callback of [`serve`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep serving.
    Continue,
    /// Keep serving, and call back again after this long at the latest even if no input
    /// arrives (a timer: the period of a clocked stage, a latency stage's next release).
    WakeIn(Duration),
    /// Stop the loop.
    Stop,
}

/// Spin mode: passes between the loop's chores (signal check, draining wake-up sockets).
const SPIN_CHORES: u32 = 1024;

/// Why [`serve`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// The callback asked to stop.
    Done,
    /// SIGINT or SIGTERM.
    Signal,
}

/// The wait loop of a service: wakes whenever one of `listeners` is notified (none: a loop driven
/// by its timer), when the time the callback asked for ([`Flow::WakeIn`]) has come, and at the
/// latest every `idle` when blocking,
/// and calls `on_wake`, which drains the subscribers. In spin mode it never sleeps and calls
/// `on_wake` continuously. Returns on [`Flow::Stop`], on SIGINT/SIGTERM, or on the callback's
/// error.
pub fn serve<E: From<BusError>>(
    listeners: &[&Listener<Ipc>],
    mode: WaitMode,
    idle: Duration,
    mut on_wake: impl FnMut() -> Result<Flow, E>,
) -> Result<Stopped, E> {
    // Something may already be queued from before the first wait.
    let mut flow = on_wake()?;
    match mode {
        WaitMode::Spin => {
            // The signal check and draining the wake-up sockets (a syscall each) are done every
            // SPIN_CHORES passes only, so that a pass costs what a receive costs.
            let mut pass = 0u32;
            loop {
                if flow == Flow::Stop {
                    return Ok(Stopped::Done);
                }
                pass = pass.wrapping_add(1);
                if pass.is_multiple_of(SPIN_CHORES) {
                    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
                        return Ok(Stopped::Signal);
                    }
                    for l in listeners {
                        let _ = l.try_wait(|_| {});
                    }
                }
                std::hint::spin_loop();
                flow = on_wake()?;
            }
        }
        WaitMode::Block => {
            let waitset = try_ipc!(
                WaitSetBuilder::new()
                    .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
                    .create::<Ipc>(),
                "create waitset"
            )?;
            let mut guards = Vec::with_capacity(listeners.len());
            for l in listeners {
                guards.push(try_ipc!(
                    waitset.attach_notification(*l),
                    "attach listener"
                )?);
            }
            // A loop woken by its timer only still needs one attachment to wait on.
            let _interval = if listeners.is_empty() {
                Some(try_ipc!(waitset.attach_interval(idle), "attach interval")?)
            } else {
                None
            };
            loop {
                let (timeout, deadline) = match flow {
                    Flow::Stop => return Ok(Stopped::Done),
                    Flow::Continue => (idle, None),
                    Flow::WakeIn(d) => {
                        let d = d.min(idle);
                        (d, Some(std::time::Instant::now() + d))
                    }
                };
                // epoll waits in whole milliseconds, rounding up, so a clocked service would
                // wake up to 1 ms late: wait for the whole milliseconds before a deadline and
                // sleep the rest (µs precision), unless an input wakes the loop first.
                let coarse = match deadline {
                    Some(_) => Duration::from_millis(timeout.as_millis() as u64),
                    None => timeout,
                };
                let mut notified = false;
                let run = if coarse.is_zero() {
                    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
                        return Ok(Stopped::Signal);
                    }
                    Ok(iceoryx2::waitset::WaitSetRunResult::AllEventsHandled)
                } else {
                    WAITS.fetch_add(1, Ordering::Relaxed);
                    waitset.wait_and_process_once_with_timeout(
                        |_id| {
                            notified = true;
                            for l in listeners {
                                let _ = l.try_wait(|_| {});
                            }
                            CallbackProgression::Continue
                        },
                        coarse,
                    )
                };
                if let Some(deadline) = deadline
                    && !notified
                {
                    let now = std::time::Instant::now();
                    if deadline > now {
                        std::thread::sleep(deadline - now);
                    }
                }
                match try_ipc!(run, "wait")? {
                    iceoryx2::waitset::WaitSetRunResult::TerminationRequest => {
                        return Ok(Stopped::Signal);
                    }
                    // Any other signal (SIGCONT after a stop, a debugger attaching, SIGWINCH)
                    // only interrupts the wait.
                    iceoryx2::waitset::WaitSetRunResult::Interrupt
                        if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() =>
                    {
                        return Ok(Stopped::Signal);
                    }
                    _ => {}
                }
                flow = on_wake()?;
            }
        }
    }
}

/// Has SIGINT or SIGTERM arrived? (iceoryx2's signal handler, the one [`serve`] obeys.)
pub fn termination_requested() -> bool {
    iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}

/// The live nodes (name, pid) under a run prefix: another run that is still going.
pub fn live_nodes(prefix: &str) -> Result<Vec<(String, u32)>, BusError> {
    let config = run_config(prefix)?;
    let mut live = Vec::new();
    let _ = Node::<Ipc>::list(&config, |state| {
        if let NodeState::Alive(view) = &state {
            use iceoryx2::node::NodeView;
            if let Some(d) = view.details().as_ref() {
                live.push((d.name().to_string(), d.process_id().value() as u32));
            }
        }
        CallbackProgression::Continue
    });
    Ok(live)
}

/// Removes every file the run prefix `prefix` left in /dev/shm and below /tmp/iceoryx2, and
/// each node directory below /tmp/iceoryx2 this leaves empty. Call it only when no process of
/// the run is alive. Returns how many files were removed.
pub fn remove_run_files(prefix: &str) -> std::io::Result<usize> {
    check_prefix(prefix)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()))?;
    let mut removed = 0;
    walk_run_files(&run_file_prefix(prefix), |path, is_dir| {
        let gone = if is_dir {
            std::fs::remove_dir_all(path)
        } else {
            std::fs::remove_file(path)
        }
        .is_ok();
        removed += usize::from(gone);
        gone
    });
    Ok(removed)
}

/// Lists the files the run prefix `prefix` has in /dev/shm and below /tmp/iceoryx2.
pub fn run_files(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    walk_run_files(&run_file_prefix(prefix), |path, _| {
        found.push(path.to_path_buf());
        false
    });
    found
}

/// Calls `visit(path, is_dir)` on each entry of /dev/shm and of the tree below /tmp/iceoryx2
/// whose name begins with `needle`; `visit` says whether it removed it. A directory below
/// /tmp/iceoryx2's own (a node's) that `visit` emptied is removed too. An entry that does not
/// match costs no allocation (the walk reads names in place), so the cost of a call is the
/// run's own files, not everything else on the machine.
fn walk_run_files(needle: &str, mut visit: impl FnMut(&std::path::Path, bool) -> bool) {
    use rustix::fs::{FileType, Mode, OFlags, RawDir};
    use std::mem::MaybeUninit;
    use std::os::unix::ffi::OsStrExt;
    use std::path::PathBuf;
    const TREE: &str = "/tmp/iceoryx2";
    // (directory, its depth below TREE; None for /dev/shm, which is flat)
    let mut stack: Vec<(PathBuf, Option<usize>)> = vec![
        (PathBuf::from("/dev/shm"), None),
        (PathBuf::from(TREE), Some(0)),
    ];
    let flags = OFlags::RDONLY | OFlags::DIRECTORY | OFlags::CLOEXEC;
    // getdents64 into this buffer: names are read where the kernel put them.
    let mut buf = [MaybeUninit::<u8>::uninit(); 4096];
    while let Some((dir, depth)) = stack.pop() {
        let Ok(fd) = rustix::fs::open(dir.as_path(), flags, Mode::empty()) else {
            continue;
        };
        let mut entries = RawDir::new(fd, &mut buf);
        let mut emptied = false;
        while let Some(Ok(entry)) = entries.next() {
            let name = entry.file_name().to_bytes();
            let matches = name.starts_with(needle.as_bytes());
            if !matches && (depth.is_none() || name == b"." || name == b"..") {
                continue;
            }
            let path = || dir.join(std::ffi::OsStr::from_bytes(name));
            let is_dir = match entry.file_type() {
                FileType::Unknown => path().symlink_metadata().is_ok_and(|m| m.is_dir()),
                t => t == FileType::Directory,
            };
            if !matches && !is_dir {
                continue;
            }
            let path = path();
            if matches {
                emptied |= visit(&path, is_dir);
            } else {
                stack.push((path, depth.map(|d| d + 1)));
            }
        }
        if emptied && depth.is_some_and(|d| d >= 2) {
            // Fails, as it should, while the directory holds another run's files.
            let _ = std::fs::remove_dir(&dir);
        }
    }
}
