//! The bridge service of one host: every topic that leaves this host (published here, read on
//! another, [`uvs_service::routes`]) is read off the local iceoryx2 bus and put on Zenoh under
//! `uvs/HOST/TOPIC`; every topic that arrives (published on another host, read here) is taken
//! off Zenoh and published on the local bus, its stamps moved onto this host's clock by the
//! measured offset ([`crate::clock`]) and a bridge hop added.
//!
//! * Out (the main thread): waits on the local subscribers (iceoryx2 events) and a 100 ms
//!   clock; each frame goes from its shared-memory sample straight into the message Zenoh
//!   sends (one copy, no buffer between). Every 100 ms it sends a clock probe.
//! * In (a thread of its own: iceoryx2 ports stay on the thread that made them): Zenoh's
//!   callbacks hand each message over a bounded channel (its payload, not a copy); a frame's
//!   pixels are copied once, into a loaned sample. A full channel drops the newest message
//!   and counts it.
//!
//! The bridge ends on `EXIT` (seen in either direction) or SIGINT/SIGTERM.

use crate::clock::{ClockProbe, Exchange, OffsetEstimator};
use crate::wire::{self, Kind, WireError};
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use uvs_bus::{Bus, Flow, FramePublisher, FrameSubscriber, Publisher, Subscriber, WaitMode};
use uvs_config::Scenario;
use uvs_msg::{
    CONTROL_EXIT, ClockOffset, CommandMsg, Control, EstimateMsg, EstimatorInput, Features,
    Odometry, Ready, Recorded, StageId, Truth, monotonic_ns,
};
use uvs_service::routes::{Carries, Route, routes};
use zenoh::Wait;

/// Exchanges in the clock estimator's window (at one probe each 100 ms: the last 3.2 s).
pub const CLOCK_WINDOW: usize = 32;
/// How often a clock probe goes out.
pub const CLOCK_PERIOD: Duration = Duration::from_millis(100);
/// How long the bridge waits for the other hosts' bridges to read what leaves this one.
pub const LINK_TIMEOUT: Duration = Duration::from_secs(60);
/// Messages the in-thread may have waiting.
pub const INBOUND_QUEUE: usize = 256;

/// `uvs-bridge`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct BridgeArgs {
    /// The pipeline config (its `[hosts]` and `pipeline.hosts`).
    #[arg(long)]
    pub config: std::path::PathBuf,
    /// This host's run prefix (its iceoryx2 bus).
    #[arg(long)]
    pub prefix: String,
    /// This host's name in `[hosts]`.
    #[arg(long)]
    pub host: String,
    /// A config override, as for `uvs run` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// The Zenoh key of `topic` as sent by `host`: `uvs/HOST/NAME` for topic `uvs/NAME`.
pub fn key(host: &str, topic: &str) -> String {
    format!("uvs/{host}/{}", topic.trim_start_matches("uvs/"))
}

/// The sending host of a key made by [`key`].
pub fn sender(key: &str) -> Option<&str> {
    key.strip_prefix("uvs/")?.split('/').next()
}

/// The Zenoh configuration of host `me`: peer mode, listening on its endpoint, connecting to
/// every other host's, multicast scouting as `[hosts.ME] scouting` says (default off).
pub fn zenoh_config(scenario: &Scenario, me: &str) -> Result<zenoh::Config> {
    let this = scenario
        .hosts
        .get(me)
        .with_context(|| format!("--host {me}: not a host of [hosts]"))?;
    let others: Vec<String> = scenario
        .hosts
        .iter()
        .filter(|(name, _)| name.as_str() != me)
        .map(|(_, h)| format!("{:?}", h.endpoint))
        .collect();
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(
        &mut c,
        "listen/endpoints",
        &format!("[{:?}]", this.endpoint),
    )?;
    set(
        &mut c,
        "connect/endpoints",
        &format!("[{}]", others.join(",")),
    )?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        if this.scouting { "true" } else { "false" },
    )?;
    Ok(c)
}

/// The offsets to the other hosts' clocks, by host name.
#[derive(Default)]
struct Clocks {
    peers: Mutex<BTreeMap<String, OffsetEstimator>>,
}

impl Clocks {
    fn add(&self, peer: &str, e: Exchange) {
        let mut peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
        peers
            .entry(peer.to_owned())
            .or_insert_with(|| OffsetEstimator::new(CLOCK_WINDOW))
            .add(e);
    }

    /// Every peer's estimate so far.
    fn estimates(&self) -> Vec<(String, crate::clock::OffsetEstimate)> {
        let peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
        peers
            .iter()
            .filter_map(|(p, e)| Some((p.clone(), e.estimate()?)))
            .collect()
    }

    /// The offset to add to a stamp of `peer`'s clock to read it on this host's, ns.
    fn to_local(&self, peer: &str) -> Option<i64> {
        let peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
        peers
            .get(peer)
            .and_then(OffsetEstimator::estimate)
            .map(|e| -e.offset_ns)
    }
}

/// A sample type that crosses hosts.
trait Crossing: bincode::Encode + bincode::Decode<()> + Copy + std::fmt::Debug + 'static {
    /// Moves its stamps by `delta_ns` and records the bridge's hop.
    fn arrive(&mut self, delta_ns: i64, recv_ns: u64);
    /// Is it the run's end?
    fn is_exit(&self) -> bool {
        false
    }
}

macro_rules! stamped_crossing {
    ($($t:ty),*) => {$(
        impl Crossing for $t {
            fn arrive(&mut self, delta_ns: i64, recv_ns: u64) {
                self.header.shift_clock(delta_ns);
                self.header.push_hop(StageId::Bridge, recv_ns, monotonic_ns());
            }
        }
    )*};
}
stamped_crossing!(
    Truth,
    Features,
    Odometry,
    EstimateMsg,
    CommandMsg,
    EstimatorInput
);

impl Crossing for Control {
    fn arrive(&mut self, _: i64, _: u64) {}
    fn is_exit(&self) -> bool {
        self.command == CONTROL_EXIT
    }
}

impl Crossing for Ready {
    fn arrive(&mut self, delta_ns: i64, _: u64) {
        if self.ready_ns != 0 {
            self.ready_ns = self.ready_ns.saturating_add_signed(delta_ns);
        }
    }
}

impl Crossing for Recorded {
    fn arrive(&mut self, _: i64, _: u64) {}
}

/// What the bridge counted.
#[derive(Debug, Default)]
pub struct Counts {
    /// Messages put on Zenoh.
    pub sent: AtomicU64,
    /// Bytes of the frames put on Zenoh.
    pub frame_bytes: AtomicU64,
    /// Frames put on Zenoh.
    pub frames: AtomicU64,
    /// Messages published on this host's bus.
    pub received: AtomicU64,
    /// Messages dropped: the in-thread's queue was full.
    pub dropped: AtomicU64,
    /// Messages refused: they did not decode ([`wire::WireError`]).
    pub refused: AtomicU64,
    /// Messages forwarded before any clock offset to their host was known (their stamps are
    /// on the sender's clock).
    pub unaligned: AtomicU64,
}

fn qos(scenario: &Scenario, route: &Route) -> uvs_bus::Qos {
    match route.carries {
        c if c.is_control() => uvs_service::control_qos(),
        Carries::Frame => uvs_service::frame_qos(scenario),
        _ => uvs_service::data_qos(scenario),
    }
}

/// What Zenoh does with a message of `route` that finds its transmission queue full: the run's
/// control always waits for room, and so does every sample in lock-step (a lost truth or frame
/// stalls a lock-step run for good); real-time data is dropped instead (after Zenoh's
/// `wait_before_drop`, 1 ms): a late sample is worth less than a publisher that keeps up.
pub fn congestion_control(scenario: &Scenario, route: &Route) -> zenoh::qos::CongestionControl {
    if route.carries.is_control() || !scenario.realtime() {
        zenoh::qos::CongestionControl::Block
    } else {
        zenoh::qos::CongestionControl::Drop
    }
}

/// One topic leaving this host: its local subscriber.
enum Outbound {
    Control(Subscriber<Control>),
    Ready(Subscriber<Ready>),
    Recorded(Subscriber<Recorded>),
    Truth(Subscriber<Truth>),
    Features(Subscriber<Features>),
    Odometry(Subscriber<Odometry>),
    Estimate(Subscriber<EstimateMsg>),
    Command(Subscriber<CommandMsg>),
    EstimatorInput(Subscriber<EstimatorInput>),
    Frame(FrameSubscriber),
}

impl Outbound {
    fn open(bus: &Bus, scenario: &Scenario, route: &Route) -> Result<Self> {
        let q = qos(scenario, route);
        let t = route.topic;
        Ok(match route.carries {
            Carries::Control => Self::Control(bus.subscriber(t, &q)?),
            Carries::Ready => Self::Ready(bus.subscriber(t, &q)?),
            Carries::Recorded => Self::Recorded(bus.subscriber(t, &q)?),
            Carries::Truth => Self::Truth(bus.subscriber(t, &q)?),
            Carries::Features => Self::Features(bus.subscriber(t, &q)?),
            Carries::Odometry => Self::Odometry(bus.subscriber(t, &q)?),
            Carries::Estimate => Self::Estimate(bus.subscriber(t, &q)?),
            Carries::Command => Self::Command(bus.subscriber(t, &q)?),
            Carries::EstimatorInput => Self::EstimatorInput(bus.subscriber(t, &q)?),
            Carries::Frame => Self::Frame(bus.frame_subscriber(t, &q)?),
        })
    }

    fn listener(&self) -> &uvs_bus::Wakeup {
        match self {
            Self::Control(s) => s.listener(),
            Self::Ready(s) => s.listener(),
            Self::Recorded(s) => s.listener(),
            Self::Truth(s) => s.listener(),
            Self::Features(s) => s.listener(),
            Self::Odometry(s) => s.listener(),
            Self::Estimate(s) => s.listener(),
            Self::Command(s) => s.listener(),
            Self::EstimatorInput(s) => s.listener(),
            Self::Frame(s) => s.listener(),
        }
    }

    /// Puts every queued sample on Zenoh; true if one was `EXIT`.
    /// `jpeg`: frames cross as JPEG of this quality.
    fn drain(
        &self,
        publisher: &zenoh::pubsub::Publisher<'_>,
        counts: &Counts,
        jpeg: Option<u8>,
    ) -> Result<bool> {
        fn each<T: Crossing + uvs_msg::ZeroCopySend>(
            sub: &Subscriber<T>,
            publisher: &zenoh::pubsub::Publisher<'_>,
            counts: &Counts,
        ) -> Result<bool> {
            let mut exit = false;
            while let Some(s) = sub.receive()? {
                let mut msg = Vec::new();
                wire::encode(Kind::Sample, &s, &mut msg);
                put(publisher, msg)?;
                counts.sent.fetch_add(1, Ordering::Relaxed);
                exit |= s.is_exit();
            }
            Ok(exit)
        }
        match self {
            Self::Control(s) => each(s, publisher, counts),
            Self::Ready(s) => each(s, publisher, counts),
            Self::Recorded(s) => each(s, publisher, counts),
            Self::Truth(s) => each(s, publisher, counts),
            Self::Features(s) => each(s, publisher, counts),
            Self::Odometry(s) => each(s, publisher, counts),
            Self::Estimate(s) => each(s, publisher, counts),
            Self::Command(s) => each(s, publisher, counts),
            Self::EstimatorInput(s) => each(s, publisher, counts),
            Self::Frame(s) => {
                while let Some(frame) = s.receive()? {
                    let recv_ns = monotonic_ns();
                    let mut header = *frame.user_header();
                    let pixels = frame.payload();
                    let n = wire::pixel_bytes(&header).min(pixels.len());
                    let mut msg = Vec::with_capacity(wire::PREFIX_LEN + 256 + n);
                    let geometry = header.geometry().filter(|_| header.valid != 0);
                    let mut coded = Vec::new();
                    let jpeg = match (jpeg, geometry) {
                        (Some(q), Some(g)) => {
                            match uvs_jpeg::encode(&g, &pixels[..n], q, &mut coded) {
                                Ok(()) => true,
                                Err(e) => {
                                    tracing::warn!("frame {} crosses raw: {e}", header.header.seq);
                                    false
                                }
                            }
                        }
                        _ => false,
                    };
                    if jpeg {
                        header
                            .header
                            .push_hop(StageId::JpegEncode, recv_ns, monotonic_ns());
                        wire::encode_jpeg_frame(&header, &coded, &mut msg);
                    } else {
                        wire::encode_frame(&header, &pixels[..n], &mut msg);
                    }
                    drop(frame);
                    counts.frames.fetch_add(1, Ordering::Relaxed);
                    counts
                        .frame_bytes
                        .fetch_add(msg.len() as u64, Ordering::Relaxed);
                    put(publisher, msg)?;
                    counts.sent.fetch_add(1, Ordering::Relaxed);
                }
                Ok(false)
            }
        }
    }
}

fn put(publisher: &zenoh::pubsub::Publisher<'_>, msg: Vec<u8>) -> Result<()> {
    publisher
        .put(msg)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh put on {}: {e}", publisher.key_expr()))
}

/// One topic arriving on this host: its local publisher.
enum Inbound {
    Control(Publisher<Control>),
    Ready(Publisher<Ready>),
    Recorded(Publisher<Recorded>),
    Truth(Publisher<Truth>),
    Features(Publisher<Features>),
    Odometry(Publisher<Odometry>),
    Estimate(Publisher<EstimateMsg>),
    Command(Publisher<CommandMsg>),
    EstimatorInput(Publisher<EstimatorInput>),
    /// Frames, with the most bytes one may have (the config's frame size).
    Frame(FramePublisher, usize),
}

impl Inbound {
    fn open(bus: &Bus, scenario: &Scenario, route: &Route) -> Result<Self> {
        let q = qos(scenario, route);
        let t = route.topic;
        Ok(match route.carries {
            Carries::Control => Self::Control(bus.publisher(t, &q)?),
            Carries::Ready => Self::Ready(bus.publisher(t, &q)?),
            Carries::Recorded => Self::Recorded(bus.publisher(t, &q)?),
            Carries::Truth => Self::Truth(bus.publisher(t, &q)?),
            Carries::Features => Self::Features(bus.publisher(t, &q)?),
            Carries::Odometry => Self::Odometry(bus.publisher(t, &q)?),
            Carries::Estimate => Self::Estimate(bus.publisher(t, &q)?),
            Carries::Command => Self::Command(bus.publisher(t, &q)?),
            Carries::EstimatorInput => Self::EstimatorInput(bus.publisher(t, &q)?),
            Carries::Frame => {
                let len = scenario.frame_geometry().byte_len()?;
                Self::Frame(bus.frame_publisher(t, len, &q)?, len)
            }
        })
    }

    /// Publishes one message on the local bus; `Ok(true)` if it was `EXIT`.
    fn publish(
        &self,
        msg: &[u8],
        delta_ns: i64,
        recv_ns: u64,
    ) -> Result<Result<bool, wire::WireError>> {
        fn one<T: Crossing + uvs_msg::ZeroCopySend + uvs_msg::Sequenced>(
            p: &Publisher<T>,
            msg: &[u8],
            delta_ns: i64,
            recv_ns: u64,
        ) -> Result<Result<bool, wire::WireError>> {
            let mut s: T = match wire::decode(Kind::Sample, msg) {
                Ok(s) => s,
                Err(e) => return Ok(Err(e)),
            };
            s.arrive(delta_ns, recv_ns);
            p.forward(s)?;
            Ok(Ok(s.is_exit()))
        }
        match self {
            Self::Control(p) => one(p, msg, delta_ns, recv_ns),
            Self::Ready(p) => one(p, msg, delta_ns, recv_ns),
            Self::Recorded(p) => one(p, msg, delta_ns, recv_ns),
            Self::Truth(p) => one(p, msg, delta_ns, recv_ns),
            Self::Features(p) => one(p, msg, delta_ns, recv_ns),
            Self::Odometry(p) => one(p, msg, delta_ns, recv_ns),
            Self::Estimate(p) => one(p, msg, delta_ns, recv_ns),
            Self::Command(p) => one(p, msg, delta_ns, recv_ns),
            Self::EstimatorInput(p) => one(p, msg, delta_ns, recv_ns),
            Self::Frame(p, max_len) => {
                let too_long = |len: usize| WireError::Pixels {
                    width: 0,
                    height: 0,
                    stride: 0,
                    expected: *max_len,
                    found: len,
                };
                if wire::kind_of(msg) == Some(Kind::JpegFrame as u8) {
                    // Decoded straight into the loaned frame.
                    let (mut header, jpeg) = match wire::decode_jpeg_frame(msg) {
                        Ok(f) => f,
                        Err(e) => return Ok(Err(e)),
                    };
                    let len = wire::pixel_bytes(&header);
                    let Some(g) = header.geometry() else {
                        return Ok(Err(WireError::Sample(format!(
                            "unknown pixel format {}",
                            header.format
                        ))));
                    };
                    if len > *max_len {
                        return Ok(Err(too_long(len)));
                    }
                    let mut loan = p.loan(len)?;
                    if let Err(e) = uvs_jpeg::decode_into(jpeg, &g, loan.payload_mut()) {
                        return Ok(Err(WireError::Jpeg(e.to_string())));
                    }
                    header.header.shift_clock(delta_ns);
                    header
                        .header
                        .push_hop(StageId::JpegDecode, recv_ns, monotonic_ns());
                    *loan.user_header_mut() = header;
                    p.forward(loan)?;
                    return Ok(Ok(false));
                }
                let (mut header, pixels) = match wire::decode_frame(msg) {
                    Ok(f) => f,
                    Err(e) => return Ok(Err(e)),
                };
                if pixels.len() > *max_len {
                    return Ok(Err(too_long(pixels.len())));
                }
                header.header.shift_clock(delta_ns);
                header
                    .header
                    .push_hop(StageId::Bridge, recv_ns, monotonic_ns());
                let mut loan = p.loan_copy(pixels)?;
                *loan.user_header_mut() = header;
                p.forward(loan)?;
                Ok(Ok(false))
            }
        }
    }
}

/// A message from Zenoh for the in-thread.
struct Message {
    route: usize,
    from: String,
    recv_ns: u64,
    payload: zenoh::bytes::ZBytes,
}

/// Runs the bridge of host `args.host` until `EXIT` or a signal.
pub fn run(args: &BridgeArgs) -> Result<()> {
    uvs_service::init_logging();
    uvs_service::die_with_parent(&args.prefix)?;
    let scenario = Scenario::load(&args.config, &args.set)
        .map_err(|e| uvs_service::UsageError(e.to_string()))?;
    let me = args.host.as_str();
    let config = zenoh_config(&scenario, me).map_err(|e| uvs_service::UsageError(e.to_string()))?;
    let all = routes(&scenario);
    let leaving: Vec<Route> = all
        .iter()
        .filter(|r| r.leaves(&scenario, me))
        .cloned()
        .collect();
    let arriving: Vec<Route> = all
        .iter()
        .filter(|r| r.arrives(&scenario, me))
        .cloned()
        .collect();
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh session of host {me}: {e}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let counts = Arc::new(Counts::default());
    let clocks = Arc::new(Clocks::default());

    // In: Zenoh's callbacks hand the messages to the in-thread, which publishes them here.
    let (tx, rx) = crossbeam_channel::bounded::<Message>(INBOUND_QUEUE);
    let mut subscribers = Vec::new();
    for (i, route) in arriving.iter().enumerate() {
        let tx = tx.clone();
        let counts = counts.clone();
        let sub = session
            .declare_subscriber(format!("uvs/*/{}", route.topic.trim_start_matches("uvs/")))
            .callback(move |sample| {
                let recv_ns = monotonic_ns();
                let from = sender(sample.key_expr().as_str()).unwrap_or("").to_owned();
                let m = Message {
                    route: i,
                    from,
                    recv_ns,
                    payload: sample.payload().clone(),
                };
                if tx.try_send(m).is_err() {
                    counts.dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber for {}: {e}", route.topic))?;
        subscribers.push(sub);
    }
    drop(tx);
    // The clock exchange: answer the other hosts' probes at once; take the answers to ours.
    let answers = {
        let session = session.clone();
        let me = me.to_owned();
        session
            .clone()
            .declare_subscriber("uvs/*/clock/probe")
            .callback(move |sample| {
                let t1 = monotonic_ns();
                let Some(from) = sender(sample.key_expr().as_str()) else {
                    return;
                };
                if from == me {
                    return;
                }
                let Ok(probe) =
                    wire::decode::<ClockProbe>(Kind::Clock, &sample.payload().to_bytes())
                else {
                    return;
                };
                let mut msg = Vec::new();
                wire::encode(Kind::Clock, &probe.answer(t1, monotonic_ns()), &mut msg);
                let _ = session
                    .put(format!("uvs/{me}/clock/answer/{from}"), msg)
                    .wait();
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh clock subscriber: {e}"))?
    };
    let returns = {
        let clocks = clocks.clone();
        session
            .declare_subscriber(format!("uvs/*/clock/answer/{me}"))
            .callback(move |sample| {
                let t3 = monotonic_ns();
                let Some(from) = sender(sample.key_expr().as_str()) else {
                    return;
                };
                if let Ok(p) = wire::decode::<ClockProbe>(Kind::Clock, &sample.payload().to_bytes())
                    && let Some(e) = Exchange::of(&p, t3)
                {
                    clocks.add(from, e);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh clock subscriber: {e}"))?
    };
    let inbound = {
        let (prefix, scenario, stop, counts, clocks) = (
            args.prefix.clone(),
            scenario.clone(),
            stop.clone(),
            counts.clone(),
            clocks.clone(),
        );
        let host = me.to_owned();
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || -> Result<()> {
                let bus = Bus::open(&prefix, &format!("bridge-in-{host}"))?;
                let outlets: Vec<Inbound> = arriving
                    .iter()
                    .map(|r| Inbound::open(&bus, &scenario, r))
                    .collect::<Result<_>>()?;
                while !stop.load(Ordering::Relaxed) {
                    let Ok(m) = rx.recv_timeout(CLOCK_PERIOD) else {
                        continue;
                    };
                    let delta = clocks.to_local(&m.from);
                    if delta.is_none() {
                        counts.unaligned.fetch_add(1, Ordering::Relaxed);
                    }
                    let bytes = m.payload.to_bytes();
                    match outlets[m.route].publish(&bytes, delta.unwrap_or(0), m.recv_ns)? {
                        Ok(exit) => {
                            counts.received.fetch_add(1, Ordering::Relaxed);
                            if exit {
                                stop.store(true, Ordering::Relaxed);
                            }
                        }
                        Err(e) => {
                            counts.refused.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!(from = %m.from, topic = arriving[m.route].topic, "refused: {e}");
                        }
                    }
                }
                Ok(())
            })
            .context("cannot start the bridge's in-thread")?
    };

    // Out: the local subscribers, each with its Zenoh publisher, and the clock's probes.
    let bus = Bus::open(&args.prefix, &format!("bridge-out-{me}"))?;
    let outbound: Vec<Outbound> = leaving
        .iter()
        .map(|r| Outbound::open(&bus, &scenario, r))
        .collect::<Result<_>>()?;
    let publishers: Vec<zenoh::pubsub::Publisher<'_>> = leaving
        .iter()
        .map(|r| {
            session
                .declare_publisher(key(me, r.topic))
                .congestion_control(congestion_control(&scenario, r))
                .express(true)
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh publisher for {}: {e}", r.topic))
        })
        .collect::<Result<_>>()?;
    let probes = session
        .declare_publisher(format!("uvs/{me}/clock/probe"))
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh clock publisher: {e}"))?;
    // Ready once every topic that leaves has a reader on the other side: what is put before
    // that is lost (a START, the first truths).
    let linked = std::time::Instant::now();
    loop {
        let mut waiting = Vec::new();
        for (r, p) in leaving.iter().zip(&publishers) {
            let matched = p
                .matching_status()
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh matching status of {}: {e}", r.topic))?
                .matching();
            if !matched {
                waiting.push(r.topic);
            }
        }
        if waiting.is_empty() {
            break;
        }
        if uvs_bus::termination_requested() {
            return Err(uvs_service::Interrupted.into());
        }
        if linked.elapsed() > LINK_TIMEOUT {
            anyhow::bail!(
                "host {me}: no bridge on the other hosts reads {} after {LINK_TIMEOUT:?} (is their bridge running, and its endpoint reachable?)",
                waiting.join(", ")
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let ready = bus.publisher::<Ready>(uvs_msg::topic::READY, &uvs_service::control_qos())?;
    ready.send(Ready {
        stage: StageId::Bridge as u32,
        instance: 0,
        run: u64::MAX,
        ready_ns: monotonic_ns(),
    })?;
    tracing::info!(
        host = me,
        leaving = leaving.len(),
        arriving = subscribers.len(),
        "bridge up"
    );
    let offsets =
        bus.publisher::<ClockOffset>(uvs_msg::topic::CLOCK_OFFSET, &uvs_service::clock_qos())?;
    let listeners: Vec<&uvs_bus::Wakeup> = outbound.iter().map(Outbound::listener).collect();
    let this = &scenario.hosts[me];
    let jpeg = (this.frames == uvs_config::FrameCodec::Jpeg).then_some(this.jpeg_quality);
    let mut next_probe = 0u64;
    let mut probe_id = 0u64;
    let stopped =
        uvs_bus::serve::<anyhow::Error>(&listeners, WaitMode::Block, CLOCK_PERIOD, || {
            for (o, p) in outbound.iter().zip(&publishers) {
                if o.drain(p, &counts, jpeg)? {
                    stop.store(true, Ordering::Relaxed);
                }
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(Flow::Stop);
            }
            let now = monotonic_ns();
            if now >= next_probe {
                probe_id += 1;
                let mut msg = Vec::new();
                wire::encode(
                    Kind::Clock,
                    &ClockProbe {
                        id: probe_id,
                        t0: monotonic_ns(),
                        t1: 0,
                        t2: 0,
                    },
                    &mut msg,
                );
                put(&probes, msg)?;
                next_probe = now + CLOCK_PERIOD.as_nanos() as u64;
                for (peer, e) in clocks.estimates() {
                    offsets.send(ClockOffset::new(
                        &peer,
                        e.offset_ns,
                        e.bound_ns,
                        e.exchanges as u32,
                    ))?;
                }
            }
            Ok(Flow::WakeIn(Duration::from_nanos(
                next_probe.saturating_sub(now),
            )))
        })?;
    stop.store(true, Ordering::Relaxed);
    let inbound = inbound.join();
    drop((subscribers, answers, returns));
    let _ = session.close().wait();
    let peers = clocks.peers.lock().unwrap_or_else(|p| p.into_inner());
    for (peer, est) in peers.iter() {
        if let Some(e) = est.estimate() {
            tracing::info!(
                peer,
                offset_ns = e.offset_ns,
                bound_ns = e.bound_ns,
                "clock offset"
            );
        }
    }
    tracing::info!(
        sent = counts.sent.load(Ordering::Relaxed),
        frames = counts.frames.load(Ordering::Relaxed),
        frame_bytes = counts.frame_bytes.load(Ordering::Relaxed),
        received = counts.received.load(Ordering::Relaxed),
        dropped = counts.dropped.load(Ordering::Relaxed),
        refused = counts.refused.load(Ordering::Relaxed),
        unaligned = counts.unaligned.load(Ordering::Relaxed),
        "bridge done"
    );
    match inbound {
        Ok(r) => r?,
        Err(_) => anyhow::bail!("the bridge's in-thread panicked"),
    }
    if stopped == uvs_bus::Stopped::Signal {
        return Err(uvs_service::Interrupted.into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(extra: &[&str]) -> Scenario {
        let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/two-hosts.toml");
        let set: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        Scenario::load(std::path::Path::new(config), &set).expect("valid")
    }

    #[test]
    fn a_host_listens_on_its_endpoint_connects_to_the_others_and_does_not_scout() {
        let s = scenario(&[]);
        let c = zenoh_config(&s, "cam").expect("config");
        let json = |key: &str| c.get_json(key).expect(key);
        assert_eq!(json("mode"), "\"peer\"");
        assert_eq!(json("listen/endpoints"), "[\"tcp/10.77.0.2:7447\"]");
        assert_eq!(json("connect/endpoints"), "[\"tcp/10.77.0.1:7447\"]");
        assert_eq!(json("scouting/multicast/enabled"), "false");
        assert!(zenoh_config(&s, "nowhere").is_err());
    }

    #[test]
    fn lockstep_samples_wait_for_room_and_real_time_data_is_dropped() {
        use zenoh::qos::CongestionControl::{Block, Drop};
        for (mode, data) in [("lockstep", Block), ("realtime", Drop)] {
            let s = scenario(&[&format!("pipeline.mode=\"{mode}\"")]);
            let all = routes(&s);
            assert!(!all.is_empty());
            for r in &all {
                let want = if r.carries.is_control() { Block } else { data };
                assert_eq!(congestion_control(&s, r), want, "{} ({mode})", r.topic);
            }
            assert!(
                all.iter()
                    .any(|r| matches!(r.carries, Carries::Frame | Carries::Truth))
            );
        }
    }

    #[test]
    fn keys_name_their_sending_host_and_topic() {
        assert_eq!(key("cam", uvs_msg::topic::FRAME), "uvs/cam/frame");
        assert_eq!(sender("uvs/cam/frame"), Some("cam"));
        assert_eq!(sender("other/cam/frame"), None);
    }
}
