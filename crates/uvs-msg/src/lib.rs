//! The samples uvs exchanges over shared memory, and the names of the topics they travel on.
//!
//! Every type is `#[repr(C)]`, self-contained (no pointers, no heap), derives iceoryx2's
//! [`ZeroCopySend`] and carries a stable `#[type_name]`, so two binaries that each compile this
//! crate agree on the type. Each sample starts with a [`Header`]: the tick, the frame it derives
//! from, the frame's capture time (CLOCK_MONOTONIC ns, propagated unchanged) and the receive and
//! publish time of every stage it passed through, so any sample carries its path.
//!
//! Frames are `[u8]` slices with a [`FrameHeader`] user header. Outside shared memory (between
//! hosts, in recordings) samples are bytes of a versioned [`layout`].

pub mod layout;
pub mod seq;

pub use iceoryx2::prelude::ZeroCopySend;
pub use layout::{Layout, SampleType};
pub use seq::SequenceTracker;
use uvs_core::delay::{Estimate, FrameFeatures, OdometryReading, Phase};
use uvs_core::{Mat2, Vec2};

/// Topic names (iceoryx2 service names) of the pipeline; each has a companion event service
/// named `<topic>/event` for wake-ups.
pub mod topic {
    /// Supervisor → all: run control (start of a run, end of the batch).
    pub const CONTROL: &str = "uvs/control";
    /// All → supervisor: a service's ports are up.
    pub const READY: &str = "uvs/ready";
    /// Supervisor → odometry (lock-step): how far the recorder has every sample.
    pub const RECORDED: &str = "uvs/recorded";
    /// The MCAP recorder (`uvs record`) → supervisor: how far it has every sample (a
    /// [`crate::Recorded`]); a lock-step run recorded with `uvs run --record` is paced by it too.
    pub const RECORDER_PROGRESS: &str = "uvs/recorder_progress";
    /// Odometry → camera, recorder: the true robot pose and target position (ground truth).
    pub const TRUTH: &str = "uvs/truth";
    /// Camera → latency: directly projected features (`features = "direct"`).
    pub const OBSERVED: &str = "uvs/observed";
    /// Latency → features: directly projected features, delayed.
    pub const OBSERVED_DELAYED: &str = "uvs/observed_delayed";
    /// Camera → latency: rendered frames.
    pub const FRAME: &str = "uvs/frame";
    /// Latency → features: frames, delayed.
    pub const FRAME_DELAYED: &str = "uvs/frame_delayed";
    /// Features → estimator, recorder.
    pub const FEATURES: &str = "uvs/features";
    /// Odometry → estimator.
    pub const ODOMETRY: &str = "uvs/odometry";
    /// Estimator → controller, recorder.
    pub const ESTIMATE: &str = "uvs/estimate";
    /// Controller → odometry, recorder.
    pub const COMMAND: &str = "uvs/command";
    /// [`FEATURES`] after a latency stage on that link (real time).
    pub const FEATURES_DELAYED: &str = "uvs/features_delayed";
    /// [`ODOMETRY`] after a latency stage on that link (real time).
    pub const ODOMETRY_DELAYED: &str = "uvs/odometry_delayed";
    /// [`ESTIMATE`] after a latency stage on that link (real time).
    pub const ESTIMATE_DELAYED: &str = "uvs/estimate_delayed";
    /// [`COMMAND`] after a latency stage on that link (real time).
    pub const COMMAND_DELAYED: &str = "uvs/command_delayed";
    /// Estimator → supervisor (real time): what the estimator took at each tick, the journal
    /// a restarted estimator replays to get its state back.
    pub const ESTIMATOR_INPUT: &str = "uvs/estimator_input";
    /// [`crate::ClockOffset`]: a bridge's measured offset to another host's clock.
    pub const CLOCK_OFFSET: &str = "uvs/clock_offset";
    /// ROS 2 robot bridge → probe: each [`crate::RobotTwist`] it sent the robot.
    pub const ROBOT_TWIST: &str = "uvs/robot_twist";

    use crate::SampleType;

    /// Every topic a run's data travels on, with the type of its samples: what an observer
    /// (the probe, the recorder) taps.
    pub const DATA: [(&str, SampleType); 16] = [
        (TRUTH, SampleType::Truth),
        (ODOMETRY, SampleType::Odometry),
        (FRAME, SampleType::Frame),
        (FRAME_DELAYED, SampleType::Frame),
        (OBSERVED, SampleType::Features),
        (OBSERVED_DELAYED, SampleType::Features),
        (FEATURES, SampleType::Features),
        (ESTIMATE, SampleType::Estimate),
        (COMMAND, SampleType::Command),
        (FEATURES_DELAYED, SampleType::Features),
        (ODOMETRY_DELAYED, SampleType::Odometry),
        (ESTIMATE_DELAYED, SampleType::Estimate),
        (COMMAND_DELAYED, SampleType::Command),
        (ROBOT_TWIST, SampleType::RobotTwist),
        (ESTIMATOR_INPUT, SampleType::EstimatorInput),
        (CLOCK_OFFSET, SampleType::ClockOffset),
    ];

    /// The type of `topic`'s samples, if it is one of [`DATA`].
    pub fn sample_type(topic: &str) -> Option<SampleType> {
        DATA.iter().find(|(t, _)| *t == topic).map(|&(_, s)| s)
    }
}

/// A sample with a [`Header`] and a run index: what a latency stage can hold back.
pub trait Stamped {
    /// The header.
    fn header(&self) -> &Header;
    /// The header, to stamp.
    fn header_mut(&mut self) -> &mut Header;
    /// The run it belongs to.
    fn run(&self) -> u64;
}

macro_rules! stamped {
    ($($t:ty),*) => {$(
        impl Stamped for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
            fn run(&self) -> u64 {
                self.run
            }
        }
    )*};
}

stamped!(
    Features,
    Odometry,
    EstimateMsg,
    CommandMsg,
    Truth,
    EstimatorInput,
    RobotTwist
);

/// A sample the bus numbers as it publishes it ([`Header::seq`]); control samples, which carry
/// no header, take the number and ignore it.
pub trait Sequenced {
    /// Sets the publisher's number for this sample.
    fn set_seq(&mut self, seq: u64);
}

impl<T: Stamped> Sequenced for T {
    fn set_seq(&mut self, seq: u64) {
        self.header_mut().seq = seq;
    }
}

macro_rules! unsequenced {
    ($($t:ty),*) => {$(
        impl Sequenced for $t {
            fn set_seq(&mut self, _seq: u64) {}
        }
    )*};
}

unsequenced!(Control, Ready, Recorded, ClockOffset);

/// The longest host name a [`ClockOffset`] carries.
pub const HOST_NAME_LEN: usize = 32;

/// A bridge's estimate of another host's clock relative to its own (the NTP exchange's
/// tightest round trip of its window): stamps from `host` are moved by `-offset_ns` as they
/// arrive. Published by each bridge every 100 ms, for the supervisor and the probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::ClockOffset")]
pub struct ClockOffset {
    /// The other host's name, UTF-8, zero-padded.
    pub host: [u8; HOST_NAME_LEN],
    /// Its clock minus this host's, ns.
    pub offset_ns: i64,
    /// The true offset is within `offset_ns ± bound_ns`, ns.
    pub bound_ns: u64,
    /// Exchanges in the estimator's window.
    pub exchanges: u32,
    /// Padding.
    pub reserved: u32,
    /// When the estimate was published (this host's CLOCK_MONOTONIC ns).
    pub measured_ns: u64,
}

impl ClockOffset {
    /// The offset to `host` (a longer name is cut at [`HOST_NAME_LEN`] bytes).
    pub fn new(host: &str, offset_ns: i64, bound_ns: u64, exchanges: u32) -> Self {
        let mut name = [0u8; HOST_NAME_LEN];
        let n = host.len().min(HOST_NAME_LEN);
        name[..n].copy_from_slice(&host.as_bytes()[..n]);
        Self {
            host: name,
            offset_ns,
            bound_ns,
            exchanges,
            reserved: 0,
            measured_ns: monotonic_ns(),
        }
    }

    /// The other host's name.
    pub fn host(&self) -> String {
        let end = self
            .host
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(HOST_NAME_LEN);
        String::from_utf8_lossy(&self.host[..end]).into_owned()
    }
}

/// `frame_seq` of a sample that derives from no frame ("no frame yet").
pub const NO_FRAME: u64 = u64::MAX;
/// Largest number of stages a sample's path records.
pub const MAX_HOPS: usize = 8;

/// The pipeline stages, as recorded in a [`Hop`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum StageId {
    /// The supervisor.
    Supervisor = 1,
    /// The odometry service.
    Odometry = 2,
    /// The camera service.
    Camera = 3,
    /// A latency stage.
    Latency = 4,
    /// The features service.
    Features = 5,
    /// The estimator service.
    Estimator = 6,
    /// The controller service.
    Controller = 7,
    /// The latency probe (an observer; it publishes nothing but `Ready`).
    Probe = 8,
    /// A bridge between hosts (its hop: received from the link, published on this host).
    Bridge = 9,
    /// A bridge encoding a frame as JPEG before it crosses (its hop: received, encoded).
    JpegEncode = 10,
    /// A bridge decoding a frame that crossed as JPEG (its hop: received from the link,
    /// decoded into this host's frame and published).
    JpegDecode = 11,
    /// The ROS 2 robot bridge sending a Twist (its hop: the command received from the bus,
    /// the Twist written to DDS).
    RobotBridge = 12,
    /// A ROS 2 robot (its hop: its odometry's stamp, on this host's clock; the robot's clock
    /// must be this host's or synchronised with it).
    Robot = 13,
    /// The recorder (an observer, like the probe: it publishes nothing but `Ready`).
    Recorder = 14,
}

impl StageId {
    /// Every stage.
    pub const ALL: [StageId; 14] = [
        StageId::Supervisor,
        StageId::Odometry,
        StageId::Camera,
        StageId::Latency,
        StageId::Features,
        StageId::Estimator,
        StageId::Controller,
        StageId::Probe,
        StageId::Bridge,
        StageId::JpegEncode,
        StageId::JpegDecode,
        StageId::RobotBridge,
        StageId::Robot,
        StageId::Recorder,
    ];

    /// The stage of a [`Hop::stage`] code.
    pub fn from_code(code: u32) -> Option<StageId> {
        Self::ALL.into_iter().find(|s| *s as u32 == code)
    }

    /// The stage's name.
    pub fn name(self) -> &'static str {
        match self {
            StageId::Supervisor => "supervisor",
            StageId::Odometry => "odometry",
            StageId::Camera => "camera",
            StageId::Latency => "latency",
            StageId::Features => "features",
            StageId::Estimator => "estimator",
            StageId::Controller => "controller",
            StageId::Probe => "probe",
            StageId::Bridge => "bridge",
            StageId::JpegEncode => "jpeg encode",
            StageId::JpegDecode => "jpeg decode",
            StageId::RobotBridge => "robot bridge",
            StageId::Robot => "robot",
            StageId::Recorder => "recorder",
        }
    }
}

/// One stage on a sample's path: when it received its input and when it published.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, bincode::Encode, bincode::Decode,
)]
#[repr(C)]
#[type_name("uvs::Hop")]
pub struct Hop {
    /// A [`StageId`] as u32.
    pub stage: u32,
    /// Padding.
    pub reserved: u32,
    /// CLOCK_MONOTONIC ns at which the stage received its input.
    pub recv_ns: u64,
    /// CLOCK_MONOTONIC ns at which the stage published.
    pub publish_ns: u64,
}

/// The header every sample starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Header")]
pub struct Header {
    /// The tick k.
    pub tick: u64,
    /// Sequence number of the frame this sample derives from, or [`NO_FRAME`].
    pub frame_seq: u64,
    /// Capture time of that frame (CLOCK_MONOTONIC ns), propagated unchanged; 0 if none.
    pub capture_ns: u64,
    /// When tick k began on the robot's clock (CLOCK_MONOTONIC ns): stamped by the odometry,
    /// carried on by the estimate and the command of the tick, so any stage can tell how old
    /// the tick a sample was computed for is; 0 if unknown.
    pub tick_ns: u64,
    /// The publisher's number for this sample: 0, 1, 2, … for every sample one publisher sends
    /// on its topic, stamped by the bus as it sends (see [`Sequenced`]). A jump is a sample lost
    /// between that publisher and the reader, whatever the tick or frame.
    pub seq: u64,
    /// Number of valid entries in `hops`.
    pub hop_count: u32,
    /// Padding.
    pub reserved: u32,
    /// The stages this sample's data passed through, oldest first.
    pub hops: [Hop; MAX_HOPS],
}

impl Default for Header {
    fn default() -> Self {
        Self::new(0)
    }
}

impl Header {
    /// A header for tick `tick` that derives from no frame.
    pub fn new(tick: u64) -> Self {
        Self {
            tick,
            frame_seq: NO_FRAME,
            capture_ns: 0,
            tick_ns: 0,
            seq: 0,
            hop_count: 0,
            reserved: 0,
            hops: [Hop::default(); MAX_HOPS],
        }
    }

    /// The frame this sample derives from, if any.
    pub fn frame(&self) -> Option<u64> {
        (self.frame_seq != NO_FRAME).then_some(self.frame_seq)
    }

    /// The recorded hops.
    pub fn hops(&self) -> &[Hop] {
        &self.hops[..(self.hop_count as usize).min(MAX_HOPS)]
    }

    /// When `stage` received the sample's input, if the path records that stage (for the
    /// odometry's hop: when the robot's tick began).
    pub fn received_at(&self, stage: StageId) -> Option<u64> {
        self.hops()
            .iter()
            .find(|h| h.stage == stage as u32)
            .map(|h| h.recv_ns)
    }

    /// Appends a hop (the oldest is dropped when the path is full).
    pub fn push_hop(&mut self, stage: StageId, recv_ns: u64, publish_ns: u64) {
        let hop = Hop {
            stage: stage as u32,
            reserved: 0,
            recv_ns,
            publish_ns,
        };
        let n = (self.hop_count as usize).min(MAX_HOPS);
        if n == MAX_HOPS {
            self.hops.copy_within(1.., 0);
            self.hops[MAX_HOPS - 1] = hop;
        } else {
            self.hops[n] = hop;
            self.hop_count = n as u32 + 1;
        }
    }

    /// Moves every stamp (capture, tick start, each hop's) by `delta_ns`: a header that
    /// arrives from another host is put on this host's clock by the measured offset between
    /// the two. A stamp of 0 ("none") stays 0.
    pub fn shift_clock(&mut self, delta_ns: i64) {
        let shift = |t: &mut u64| {
            if *t != 0 {
                *t = t.saturating_add_signed(delta_ns);
            }
        };
        shift(&mut self.capture_ns);
        shift(&mut self.tick_ns);
        let n = (self.hop_count as usize).min(MAX_HOPS);
        for hop in &mut self.hops[..n] {
            shift(&mut hop.recv_ns);
            shift(&mut hop.publish_ns);
        }
    }

    /// Carries the frame lineage (seq, capture time, path) of `input` over to this header.
    pub fn derive_from(&mut self, input: &Header) {
        self.frame_seq = input.frame_seq;
        self.capture_ns = input.capture_ns;
        self.hop_count = input.hop_count;
        self.hops = input.hops;
    }
}

/// CLOCK_MONOTONIC now, ns: the one clock every stamp uses, shared by all processes of a
/// host. [`CLOCK_SKEW_VAR`] in the environment moves it, for the processes that read it (a
/// test of a host whose clock differs from another's).
pub fn monotonic_ns() -> u64 {
    use iceoryx2_bb_posix::clock::{ClockType, Time};
    let now = Time::now_with_clock(ClockType::Monotonic)
        .map(|t| t.as_duration().as_nanos() as u64)
        .unwrap_or(0);
    now.saturating_add_signed(clock_skew_ns())
}

/// The environment variable that moves this process's [`monotonic_ns`] by that many ns.
pub const CLOCK_SKEW_VAR: &str = "UVS_CLOCK_SKEW_NS";

fn clock_skew_ns() -> i64 {
    static SKEW: std::sync::OnceLock<i64> = std::sync::OnceLock::new();
    *SKEW.get_or_init(|| {
        std::env::var(CLOCK_SKEW_VAR)
            .ok()
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0)
    })
}

/// How a run's processes should behave (published by the supervisor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Control")]
pub struct Control {
    /// [`CONTROL_START`], [`CONTROL_GO`] or [`CONTROL_EXIT`].
    pub command: u32,
    /// Index of the method in `Method::ALL`.
    pub method: u32,
    /// Index of the run in the batch.
    pub run: u64,
    /// The run's seed.
    pub seed: u64,
}

impl Control {
    /// "The batch is over" (after `runs` runs).
    pub fn exit(runs: u64) -> Self {
        Self {
            command: CONTROL_EXIT,
            method: 0,
            run: runs,
            seed: 0,
        }
    }
}

/// [`Control::command`]: start a run.
pub const CONTROL_START: u32 = 1;
/// [`Control::command`]: the batch is over.
pub const CONTROL_EXIT: u32 = 2;
/// [`Control::command`]: every service is ready for the run; begin.
pub const CONTROL_GO: u32 = 3;

/// A service reports that its ports are up (and for which run it is ready).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Ready")]
pub struct Ready {
    /// The [`StageId`] of the service, as u32.
    pub stage: u32,
    /// Which of several services of one stage (0; a latency stage on a link: the link's code).
    pub instance: u32,
    /// The run it is ready for (`u64::MAX` before the first).
    pub run: u64,
    /// When it became ready (CLOCK_MONOTONIC ns): for a restarted service, when it rejoined.
    pub ready_ns: u64,
}

/// The recorder's flow control in lock-step: the odometry publishes tick t only once the
/// recorder has every sample of tick t − `window` − 1, so no queue of the recorder can fill, every
/// data topic may drop its oldest sample when full, and no subscriber (the probe) can hold a
/// publisher back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Recorded")]
pub struct Recorded {
    /// The run.
    pub run: u64,
    /// The recorder has every sample of ticks ≤ this ([`NO_TICK`]: none yet).
    pub upto: u64,
    /// Ticks the pipeline may run ahead of the recorder.
    pub window: u64,
}

/// [`Recorded::upto`] before the first tick is recorded.
pub const NO_TICK: u64 = u64::MAX;

impl Recorded {
    /// May tick `tick` be published?
    pub fn allows(&self, tick: u64) -> bool {
        tick <= self.window || (self.upto != NO_TICK && self.upto + self.window >= tick)
    }
}

/// Ground truth of tick k (camera and recorder only).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Truth")]
pub struct Truth {
    /// The header.
    pub header: Header,
    /// The run.
    pub run: u64,
    /// True robot position, mm.
    pub robot: [f64; 2],
    /// True robot heading, rad.
    pub heading: f64,
    /// True target position, mm.
    pub target: [f64; 2],
    /// The displacement the robot executed over the period that ended at this tick, mm.
    pub executed: [f64; 2],
    /// The tick of the command it executed ([`NO_TICK`]: none).
    pub executed_tick: u64,
    /// Why: an [`Execution`] code.
    pub execution: u32,
    /// Padding.
    pub reserved: u32,
}

impl Truth {
    /// The truth of a tick with nothing executed before it (as at tick 0); the odometry sets
    /// what was executed with [`Truth::executed`].
    pub fn new(header: Header, run: u64, robot: [f64; 2], heading: f64, target: [f64; 2]) -> Self {
        Self {
            header,
            run,
            robot,
            heading,
            target,
            executed: [0.0; 2],
            executed_tick: NO_TICK,
            execution: Execution::Start as u32,
            reserved: 0,
        }
    }

    /// What the robot executed over the period that ended at this tick.
    pub fn executed(&self) -> (Execution, [f64; 2], Option<u64>) {
        (
            Execution::from_code(self.execution).unwrap_or(Execution::None),
            self.executed,
            (self.executed_tick != NO_TICK).then_some(self.executed_tick),
        )
    }
}

/// What the robot did over one period, and why ([`Truth::execution`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Execution {
    /// Tick 0: no period before it.
    Start = 0,
    /// The command computed for the tick the period began at.
    Fresh = 1,
    /// The command of an earlier tick (a slow link), younger than `robot.command_timeout_ms`.
    Late = 2,
    /// No command arrived during the period: the robot stood still.
    None = 3,
    /// Only commands older than `robot.command_timeout_ms` arrived: the robot stood still.
    Stale = 4,
    /// The ticks before this one were never taken (the odometry was stalled, or restarted):
    /// the robot stood still.
    Down = 5,
    /// No command arrived during the period: the robot went on executing the one before,
    /// computed for a tick that began within `robot.hold_ms`.
    Held = 6,
}

impl Execution {
    /// Every code.
    pub const ALL: [Execution; 7] = [
        Execution::Start,
        Execution::Fresh,
        Execution::Late,
        Execution::None,
        Execution::Stale,
        Execution::Down,
        Execution::Held,
    ];

    /// The execution of a [`Truth::execution`] code.
    pub fn from_code(code: u32) -> Option<Execution> {
        Self::ALL.into_iter().find(|e| *e as u32 == code)
    }

    /// Its name in steps.csv.
    pub fn name(self) -> &'static str {
        match self {
            Execution::Start => "start",
            Execution::Fresh => "fresh",
            Execution::Late => "late",
            Execution::None => "none",
            Execution::Stale => "stale",
            Execution::Down => "down",
            Execution::Held => "held",
        }
    }
}

/// Pixel formats of [`FrameHeader::format`].
pub mod pixel_format {
    /// One gray byte per pixel.
    pub const MONO8: u32 = 1;
    /// Three bytes R G B per pixel.
    pub const RGB8: u32 = 3;
}

/// The user header of a frame slice.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, bincode::Encode, bincode::Decode,
)]
#[repr(C)]
#[type_name("uvs::FrameHeader")]
pub struct FrameHeader {
    /// The header (its `frame_seq` is this frame's sequence number).
    pub header: Header,
    /// The run.
    pub run: u64,
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Bytes per row.
    pub stride: u32,
    /// A [`pixel_format`] constant.
    pub format: u32,
    /// 0 for "no frame yet" (the payload is empty), 1 for a frame.
    pub valid: u32,
    /// Padding.
    pub reserved: u32,
}

impl FrameHeader {
    /// The header of a valid frame of `geometry` in run `run`.
    pub fn of(header: Header, run: u64, geometry: &uvs_core::image::FrameGeometry) -> Self {
        Self {
            header,
            run,
            width: geometry.width,
            height: geometry.height,
            stride: geometry.stride,
            format: Self::format_code(geometry.format),
            valid: 1,
            reserved: 0,
        }
    }

    /// The geometry the header claims, if its format is known.
    pub fn geometry(&self) -> Option<uvs_core::image::FrameGeometry> {
        let format = match self.format {
            pixel_format::MONO8 => uvs_core::image::PixelFormat::Mono8,
            pixel_format::RGB8 => uvs_core::image::PixelFormat::Rgb8,
            _ => return None,
        };
        Some(uvs_core::image::FrameGeometry {
            width: self.width,
            height: self.height,
            stride: self.stride,
            format,
        })
    }

    /// The [`pixel_format`] code of a format.
    pub fn format_code(format: uvs_core::image::PixelFormat) -> u32 {
        match format {
            uvs_core::image::PixelFormat::Mono8 => pixel_format::MONO8,
            uvs_core::image::PixelFormat::Rgb8 => pixel_format::RGB8,
        }
    }
}

/// The markers found in one (delayed) frame, as delivered to the estimator at tick k.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Features")]
pub struct Features {
    /// The header; `frame_seq` is the frame's, [`NO_FRAME`] for "no frame yet".
    pub header: Header,
    /// The run.
    pub run: u64,
    /// Robot marker centroid, px.
    pub robot: [f64; 2],
    /// Target marker centroid, px.
    pub target: [f64; 2],
    /// 1 if the robot marker was found.
    pub robot_found: u8,
    /// 1 if the target marker was found.
    pub target_found: u8,
    /// Padding.
    pub reserved: [u8; 6],
    /// Frames whose payload did not match their header, so far.
    pub bad_frames: u64,
}

impl Features {
    /// The features as the estimator takes them (`None` for "no frame yet").
    pub fn to_frame(&self) -> Option<FrameFeatures<2>> {
        let seq = self.header.frame()?;
        Some(FrameFeatures {
            seq,
            robot: (self.robot_found != 0).then(|| Vec2::from(self.robot)),
            target: (self.target_found != 0).then(|| Vec2::from(self.target)),
            arrival: None,
        })
    }

    /// A sample from the estimator's input type.
    pub fn from_frame(header: Header, run: u64, frame: Option<&FrameFeatures<2>>) -> Self {
        let robot = frame.and_then(|f| f.robot);
        let target = frame.and_then(|f| f.target);
        Self {
            header,
            run,
            robot: robot.map_or([0.0; 2], |v| [v.x, v.y]),
            target: target.map_or([0.0; 2], |v| [v.x, v.y]),
            robot_found: robot.is_some() as u8,
            target_found: target.is_some() as u8,
            reserved: [0; 6],
            bad_frames: 0,
        }
    }
}

/// Odometry of tick k.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Odometry")]
pub struct Odometry {
    /// The header.
    pub header: Header,
    /// The run.
    pub run: u64,
    /// Measured position, mm.
    pub position: [f64; 2],
}

impl Odometry {
    /// As the estimator takes it.
    pub fn reading(&self) -> OdometryReading<2> {
        OdometryReading {
            seq: self.header.tick,
            position: Vec2::from(self.position),
        }
    }
}

/// [`EstimateMsg::phase`] values.
pub mod phase {
    /// Exploratory move (see `explore`).
    pub const EXPLORE: u32 = 1;
    /// Hold still.
    pub const HOLD: u32 = 2;
    /// Servo.
    pub const SERVO: u32 = 3;
    /// Hold still for good: the start failed.
    pub const START_FAILED: u32 = 4;
}

fn mat(j: &Mat2) -> [f64; 4] {
    [j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)]]
}

fn unmat(j: &[f64; 4]) -> Mat2 {
    Mat2::new(j[0], j[1], j[2], j[3])
}

/// The estimator's output at tick k.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Estimate")]
pub struct EstimateMsg {
    /// The header (`frame_seq`: the newest frame used).
    pub header: Header,
    /// The run.
    pub run: u64,
    /// A [`phase`] constant.
    pub phase: u32,
    /// Padding.
    pub reserved: u32,
    /// The exploratory move when `phase` is EXPLORE, mm.
    pub explore: [f64; 2],
    /// Ĵ for the controller, row-major.
    pub jacobian: [f64; 4],
    /// The newest base estimate, row-major.
    pub base_jacobian: [f64; 4],
    /// Robot image position for the controller, px.
    pub robot: [f64; 2],
    /// Target image position for the controller, px.
    pub target: [f64; 2],
    /// Predicted target motion over the next tick, px.
    pub target_motion: [f64; 2],
}

impl EstimateMsg {
    /// Packs an estimate.
    pub fn pack(header: Header, run: u64, e: &Estimate<2, 2>) -> Self {
        let (phase, explore) = match e.phase {
            Phase::Explore(dp) => (phase::EXPLORE, [dp.x, dp.y]),
            Phase::Hold => (phase::HOLD, [0.0; 2]),
            Phase::Servo => (phase::SERVO, [0.0; 2]),
            Phase::StartFailed => (phase::START_FAILED, [0.0; 2]),
        };
        Self {
            header,
            run,
            phase,
            reserved: 0,
            explore,
            jacobian: mat(&e.jacobian),
            base_jacobian: mat(&e.base_jacobian),
            robot: [e.robot.x, e.robot.y],
            target: [e.target.x, e.target.y],
            target_motion: [e.target_motion.x, e.target_motion.y],
        }
    }

    /// Unpacks it (an unknown phase reads as Hold).
    pub fn unpack(&self) -> Estimate<2, 2> {
        Estimate {
            tick: self.header.tick,
            frame_seq: self.header.frame(),
            phase: match self.phase {
                phase::EXPLORE => Phase::Explore(Vec2::from(self.explore)),
                phase::SERVO => Phase::Servo,
                phase::START_FAILED => Phase::StartFailed,
                _ => Phase::Hold,
            },
            jacobian: unmat(&self.jacobian),
            base_jacobian: unmat(&self.base_jacobian),
            robot: Vec2::from(self.robot),
            target: Vec2::from(self.target),
            target_motion: Vec2::from(self.target_motion),
        }
    }
}

/// The motion command of tick k.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::Command")]
pub struct CommandMsg {
    /// The header.
    pub header: Header,
    /// The run.
    pub run: u64,
    /// Desired displacement, mm.
    pub dp: [f64; 2],
}

/// A Twist the ROS 2 robot bridge sent the robot: the header of the command it comes from (a
/// stop the bridge decided on its own: a header of its own) with the bridge's hop.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::RobotTwist")]
pub struct RobotTwist {
    /// The header.
    pub header: Header,
    /// The run.
    pub run: u64,
    /// `linear.x`, `linear.y`, m/s (ROS 2 conventions: x forward, y left).
    pub linear: [f64; 2],
    /// `angular.z`, rad/s (counter-clockwise).
    pub angular: f64,
    /// 1 for a stop (a zero Twist), 0 otherwise.
    pub stop: u32,
    /// Padding.
    pub reserved: u32,
}

/// The most frames one [`EstimatorInput`] holds (the estimator takes no more in one tick).
pub const MAX_TICK_FRAMES: usize = 16;

/// One frame's features as the estimator took them, inside an [`EstimatorInput`].
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode,
)]
#[repr(C)]
#[type_name("uvs::FrameRecord")]
pub struct FrameRecord {
    /// The frame's sequence number.
    pub seq: u64,
    /// Robot marker, px.
    pub robot: [f64; 2],
    /// Target marker, px.
    pub target: [f64; 2],
    /// 1 if the robot marker was found.
    pub robot_found: u8,
    /// 1 if the target marker was found.
    pub target_found: u8,
    /// 1 if `arrival` holds the frame's arrival.
    pub arrival_known: u8,
    /// Padding.
    pub reserved: [u8; 5],
    /// When the frame reached the estimator, ticks (see [`FrameFeatures::arrival`]).
    pub arrival: f64,
}

impl FrameRecord {
    /// The record of a frame.
    pub fn of(f: &FrameFeatures<2>) -> Self {
        Self {
            seq: f.seq,
            robot: f.robot.map_or([0.0; 2], |v| [v.x, v.y]),
            target: f.target.map_or([0.0; 2], |v| [v.x, v.y]),
            robot_found: f.robot.is_some() as u8,
            target_found: f.target.is_some() as u8,
            arrival_known: f.arrival.is_some() as u8,
            reserved: [0; 5],
            arrival: f.arrival.unwrap_or(0.0),
        }
    }

    /// The frame, bit for bit.
    pub fn frame(&self) -> FrameFeatures<2> {
        FrameFeatures {
            seq: self.seq,
            robot: (self.robot_found != 0).then(|| Vec2::from(self.robot)),
            target: (self.target_found != 0).then(|| Vec2::from(self.target)),
            arrival: (self.arrival_known != 0).then_some(self.arrival),
        }
    }
}

/// Everything the estimator's stage took at one tick (real time): the tick's odometry, the
/// frames, and the true Jacobian for the oracle. The stage is deterministic, so replaying these
/// in order rebuilds its whole state bit for bit: the journal of a warm restart.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bincode::Encode, bincode::Decode)]
#[repr(C)]
#[type_name("uvs::EstimatorInput")]
pub struct EstimatorInput {
    /// The header (the tick).
    pub header: Header,
    /// The run.
    pub run: u64,
    /// The odometry reading of the tick, mm.
    pub position: [f64; 2],
    /// Valid entries of `frames`.
    pub frame_count: u32,
    /// 1 if `true_j` was given (the oracle).
    pub has_true_j: u32,
    /// The true Jacobian given, row-major.
    pub true_j: [f64; 4],
    /// The frames taken, oldest first.
    pub frames: [FrameRecord; MAX_TICK_FRAMES],
}

impl EstimatorInput {
    /// The record of one step: `frames` beyond [`MAX_TICK_FRAMES`] are not kept.
    pub fn of(
        header: Header,
        run: u64,
        reading: &OdometryReading<2>,
        frames: &[FrameFeatures<2>],
        true_j: Option<&Mat2>,
    ) -> Self {
        let mut records = [FrameRecord::default(); MAX_TICK_FRAMES];
        for (r, f) in records.iter_mut().zip(frames) {
            *r = FrameRecord::of(f);
        }
        Self {
            header,
            run,
            position: [reading.position.x, reading.position.y],
            frame_count: frames.len().min(MAX_TICK_FRAMES) as u32,
            has_true_j: true_j.is_some() as u32,
            true_j: true_j.map_or([0.0; 4], mat),
            frames: records,
        }
    }

    /// The odometry reading.
    pub fn reading(&self) -> OdometryReading<2> {
        OdometryReading {
            seq: self.header.tick,
            position: Vec2::from(self.position),
        }
    }

    /// The frames taken.
    pub fn frames(&self) -> impl Iterator<Item = FrameFeatures<2>> + '_ {
        self.frames[..(self.frame_count as usize).min(MAX_TICK_FRAMES)]
            .iter()
            .map(FrameRecord::frame)
    }

    /// The true Jacobian given, if any.
    pub fn true_jacobian(&self) -> Option<Mat2> {
        (self.has_true_j != 0).then(|| unmat(&self.true_j))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorder_window_bounds_how_far_the_pipeline_runs_ahead() {
        let r = |upto| Recorded {
            run: 0,
            upto,
            window: 4,
        };
        // Nothing recorded yet: ticks 0..=4 may go.
        assert!((0..=4).all(|t| r(NO_TICK).allows(t)));
        assert!(!r(NO_TICK).allows(5));
        // Ticks ≤ 10 recorded: up to 14, so at most 4 ticks are unrecorded.
        assert!(r(10).allows(14));
        assert!(!r(10).allows(15));
    }

    #[test]
    fn estimates_round_trip_bit_for_bit() {
        let e = Estimate {
            tick: 9,
            frame_seq: Some(7),
            phase: Phase::Explore(Vec2::new(30.0, -0.1)),
            jacobian: Mat2::new(0.1, 0.2, 0.3, 0.4),
            base_jacobian: Mat2::new(1.0 / 3.0, 0.2, 0.3, 0.4),
            robot: Vec2::new(1.5, 2.5),
            target: Vec2::new(3.25, 4.0),
            target_motion: Vec2::new(-0.5, f64::MIN_POSITIVE),
        };
        let mut h = Header::new(9);
        h.frame_seq = 7;
        assert_eq!(EstimateMsg::pack(h, 0, &e).unpack(), e);
    }

    #[test]
    fn features_round_trip_and_no_frame() {
        let f = FrameFeatures {
            seq: 4,
            robot: Some(Vec2::new(1.0, 2.0)),
            target: None,
            arrival: None,
        };
        let mut h = Header::new(6);
        h.frame_seq = 4;
        assert_eq!(Features::from_frame(h, 0, Some(&f)).to_frame(), Some(f));
        assert_eq!(
            Features::from_frame(Header::new(1), 0, None).to_frame(),
            None
        );
    }

    #[test]
    fn hops_accumulate_and_the_oldest_falls_off() {
        let mut h = Header::new(0);
        for i in 0..10u64 {
            h.push_hop(StageId::Latency, i, i + 1);
        }
        assert_eq!(h.hops().len(), MAX_HOPS);
        assert_eq!(h.hops()[0].recv_ns, 2);
        assert_eq!(h.hops()[MAX_HOPS - 1].publish_ns, 10);
        assert!(monotonic_ns() > 0);
    }
}
