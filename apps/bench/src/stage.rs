//! `uvs bench stage NAME`: one service's real process, alone, driven from a recorded run.
//!
//! The bench records a lock-step run of the scenario in this process (the very stages the
//! pipeline hosts, [`run_lockstep_traced`]: truths, what the camera saw, rendered frames, what
//! the latency stage delivered, odometry, estimates, commands), starts the one service under a
//! prefix of its own in lock-step mode, plays the rest of the pipeline's part (the run protocol,
//! the service's inputs, the recorder's flow control for the odometry) and replays the
//! recording to it run after run, at a fixed rate or as fast as it goes, for the duration.
//!
//! From the stamps it measures what the probe measures: the stage's **compute** (its hop's
//! receive → publish), the **transport in** (the bench's publish of the input → the stage's
//! receive), the **transport out** (the stage's publish → the bench's receive), and the
//! throughput. A latency stage is benched with zero delay (in lock-step its hop would span the
//! hold); the camera's hop starts at its exposure, so its transport in includes the wait for it.

use anyhow::{Result, bail};
use serde::Serialize;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use uvs_bus::{Bus, FramePublisher, FrameSubscriber, Publisher, Subscriber, Wakeup, serve};
use uvs_config::{FeatureSource, Scenario};
use uvs_core::delay::Method;
use uvs_inprocess::run_lockstep_traced;
use uvs_msg::{
    CONTROL_GO, CONTROL_START, CommandMsg, Control, EstimateMsg, Features, FrameHeader, Header,
    NO_TICK, Odometry, Ready, Recorded, StageId, Stamped, Truth, monotonic_ns, topic,
};
use uvs_probe::{Latency, Quantiles};
use uvs_supervisor::{Children, Launch, SERVICES, ServiceSpec, spawn, wait_ready};

/// The stages `uvs bench stage` can drive: every service of a pipeline.
pub fn stages() -> Vec<&'static str> {
    SERVICES.iter().map(|&(name, _)| name).collect()
}

/// How fast to drive the stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// One tick every 1/Hz s.
    Rate(f64),
    /// The next input as soon as fewer than [`MAX_IN_FLIGHT`] are unanswered.
    Max,
}

/// Inputs `--max` keeps in flight (so the stage never waits for the bench's round trip), but
/// for the stages that take one tick at a time in lock-step (odometry, estimator).
pub const MAX_IN_FLIGHT: u64 = 2;
/// Inputs a fixed rate may run ahead of the outputs before the bench waits (a stage slower
/// than the rate then shows as a lower achieved rate, not as lost samples).
pub const RATE_IN_FLIGHT: u64 = 4;
/// How long the bench waits for an output before it gives up on the stage.
pub const OUTPUT_TIMEOUT: Duration = Duration::from_secs(5);

/// What `uvs bench stage` is asked to do.
#[derive(Debug, Clone)]
pub struct StageBench {
    /// The service.
    pub stage: String,
    /// Its config.
    pub config: PathBuf,
    /// Config overrides.
    pub overrides: Vec<String>,
    /// The pace.
    pub pace: Pace,
    /// How long to drive it.
    pub duration: Duration,
    /// The executable that hosts the service (`uvs service NAME`).
    pub exe: PathBuf,
}

/// The figures of `uvs bench stage`.
#[derive(Debug, Clone, Serialize)]
pub struct StageReport {
    /// The service.
    pub stage: String,
    /// `direct` or `image WxH format`.
    pub input: String,
    /// The requested rate, Hz (`null`: as fast as it goes).
    pub rate_hz: Option<f64>,
    /// Outputs per second over the whole bench (run starts included).
    pub throughput_hz: f64,
    /// Outputs measured.
    pub samples: u64,
    /// Runs the recording was replayed.
    pub runs: u64,
    /// Receive → publish of the stage.
    pub compute: Quantiles,
    /// The bench's publish → the stage's receive.
    pub transport_in: Quantiles,
    /// The stage's publish → the bench's receive.
    pub transport_out: Quantiles,
    /// Ticks whose input left later than one period after its slot (fixed rate only).
    pub late_inputs: u64,
}

impl StageReport {
    /// The report as a table.
    pub fn table(&self) -> String {
        let pace = self
            .rate_hz
            .map_or_else(|| "max".to_owned(), |r| format!("{r} Hz"));
        let mut s = format!(
            "stage {} ({}), pace {pace}: {} samples over {} runs, {:.1} samples/s, {} late inputs\n",
            self.stage, self.input, self.samples, self.runs, self.throughput_hz, self.late_inputs
        );
        s += &format!(
            "{:<14} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9}   (µs)\n",
            "", "count", "p50", "p90", "p99", "p99.9", "max"
        );
        for (name, q) in [
            ("compute", &self.compute),
            ("transport in", &self.transport_in),
            ("transport out", &self.transport_out),
        ] {
            s += &format!(
                "{name:<14} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
                q.count, q.p50_us, q.p90_us, q.p99_us, q.p999_us, q.max_us
            );
        }
        s
    }
}

/// One recorded tick, as the pipeline's samples (headers are stamped when replayed).
struct Tick {
    truth: Truth,
    observed: Features,
    delivered: Features,
    odometry: Odometry,
    estimate: EstimateMsg,
    command: CommandMsg,
}

/// A recorded lock-step run of the scenario.
struct Recording {
    ticks: Vec<Tick>,
    /// Rendered frames by tick (rendered features, and only if the stage reads frames).
    frames: Vec<Vec<u8>>,
}

impl Recording {
    fn new(s: &Scenario, method: Method, keep_frames: bool) -> Result<Self> {
        let mut ticks = Vec::new();
        let mut frames = Vec::new();
        run_lockstep_traced(s, method, s.run.seed, false, &mut |t| {
            let h = Header::new(t.tick);
            let lineage = |seq: Option<u64>| {
                let mut h = h;
                h.frame_seq = seq.unwrap_or(uvs_msg::NO_FRAME);
                h
            };
            ticks.push(Tick {
                truth: Truth::new(
                    h,
                    0,
                    [t.robot.position.x, t.robot.position.y],
                    t.robot.heading,
                    [t.target.x, t.target.y],
                ),
                observed: Features::from_frame(lineage(Some(t.seen.seq)), 0, Some(t.seen)),
                delivered: Features::from_frame(
                    lineage(t.delivered.map(|d| d.seq)),
                    0,
                    t.delivered,
                ),
                odometry: Odometry {
                    header: h,
                    run: 0,
                    position: [t.reading.position.x, t.reading.position.y],
                },
                estimate: EstimateMsg::pack(lineage(t.delivered.map(|d| d.seq)), 0, t.estimate),
                command: CommandMsg {
                    header: lineage(t.delivered.map(|d| d.seq)),
                    run: 0,
                    dp: [t.command.x, t.command.y],
                },
            });
            if keep_frames && let Some(f) = t.frame {
                frames.push(f.to_vec());
            }
        })
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Self { ticks, frames })
    }
}

/// A sample of the recording, stamped for run `run` as the bench sends it at `now`: the publish
/// time as the capture time (if it derives from a frame) and as a supervisor hop.
fn stamped<T: Stamped + Copy>(x: &T, run: u64, now: u64, set_run: impl Fn(&mut T, u64)) -> T {
    let mut y = *x;
    set_run(&mut y, run);
    let h = y.header_mut();
    if h.frame().is_some() {
        h.capture_ns = now;
    }
    h.push_hop(StageId::Supervisor, now, now);
    y
}

/// What the bench publishes to the stage.
// One per bench: the size of the largest variant costs nothing.
#[allow(clippy::large_enum_variant)]
enum Feed {
    Truth(Publisher<Truth>),
    Observed(Publisher<Features>),
    Frames {
        port: FramePublisher,
        /// Send what the latency stage delivered (to the features), not what the camera saw.
        delivered: bool,
    },
    Features(Publisher<Features>),
    Estimator {
        features: Publisher<Features>,
        odometry: Publisher<Odometry>,
        truth: Publisher<Truth>,
    },
    Estimate(Publisher<EstimateMsg>),
    Command {
        command: Publisher<CommandMsg>,
        recorded: Publisher<Recorded>,
    },
}

/// What the bench reads from the stage: the header of each output.
enum Output {
    Features(Subscriber<Features>),
    Frames(FrameSubscriber),
    Odometry(Subscriber<Odometry>),
    Estimate(Subscriber<EstimateMsg>),
    Command(Subscriber<CommandMsg>),
}

impl Output {
    fn listener(&self) -> &Wakeup {
        match self {
            Output::Features(s) => s.listener(),
            Output::Frames(s) => s.listener(),
            Output::Odometry(s) => s.listener(),
            Output::Estimate(s) => s.listener(),
            Output::Command(s) => s.listener(),
        }
    }

    /// The next output's header and run.
    fn next(&self) -> Result<Option<(Header, u64)>> {
        Ok(match self {
            Output::Features(s) => s.receive()?.map(|x| (x.header, x.run)),
            Output::Frames(s) => s
                .receive()?
                .map(|f| (f.user_header().header, f.user_header().run)),
            Output::Odometry(s) => s.receive()?.map(|x| (x.header, x.run)),
            Output::Estimate(s) => s.receive()?.map(|x| (x.header, x.run)),
            Output::Command(s) => s.receive()?.map(|x| (x.header, x.run)),
        })
    }
}

fn stage_id(name: &str) -> Result<StageId> {
    match SERVICES.iter().find(|&&(n, _)| n == name) {
        Some(&(_, id)) => Ok(id),
        None => bail!("unknown stage {name:?}: allowed {}", stages().join(", ")),
    }
}

/// The prefix of a stage bench.
fn prefix(stage: &str) -> String {
    format!("bench{stage}{}", std::process::id())
}

/// Runs the bench: records, starts the service, replays, reports.
pub fn run(b: &StageBench) -> Result<StageReport> {
    let id = stage_id(&b.stage)?;
    if let Pace::Rate(hz) = b.pace
        && !(hz > 0.0 && hz <= 100_000.0)
    {
        bail!("--rate {hz}: allowed 0 < Hz ≤ 100000");
    }
    // The service runs in lock-step (one output per input), a latency stage with no hold.
    let mut overrides = b.overrides.clone();
    overrides.push("pipeline.mode=\"lockstep\"".to_owned());
    if id == StageId::Latency {
        overrides.push("run.delay_ticks=0".to_owned());
    }
    let s = Scenario::load(&b.config, &overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
    let image = s.run.features == FeatureSource::Image;
    let method = Method::Paper;
    let recording = Recording::new(
        &s,
        method,
        image && matches!(id, StageId::Latency | StageId::Features),
    )?;
    let geometry = s.frame_geometry();
    let input = if image {
        format!(
            "image {}×{} {:?}",
            geometry.width, geometry.height, geometry.format
        )
    } else {
        "direct".to_owned()
    };
    let launch = Launch {
        config: b.config.clone(),
        overrides,
        prefix: prefix(&b.stage),
        services: uvs_supervisor::ServiceExe::SelfExe(b.exe.clone()),
        ready_timeout: Duration::from_secs(10),
        probe: None,
        record: None,
        faults: Vec::new(),
        replay: None,
        host: None,
    };
    uvs_bus::check_prefix(&launch.prefix)?;
    let _ = uvs_bus::remove_run_files(&launch.prefix);
    let result = drive(b, id, &s, &recording, &launch, input);
    let _ = uvs_bus::remove_run_files(&launch.prefix);
    result
}

fn drive(
    b: &StageBench,
    id: StageId,
    s: &Scenario,
    rec: &Recording,
    launch: &Launch,
    input: String,
) -> Result<StageReport> {
    let bus = Bus::open(&launch.prefix, "bench")?;
    let cq = uvs_service::control_qos();
    let dq = uvs_service::data_qos(s);
    let fq = uvs_service::frame_qos(s);
    let image = s.run.features == FeatureSource::Image;
    let frame_len = s.frame_geometry().byte_len()?;
    let control = bus.publisher::<Control>(topic::CONTROL, &cq)?;
    let ready = bus.subscriber::<Ready>(topic::READY, &cq)?;
    let (feed, output) = match id {
        StageId::Odometry => (
            Feed::Command {
                command: bus.publisher(topic::COMMAND, &dq)?,
                recorded: bus.publisher(topic::RECORDED, &cq)?,
            },
            Output::Odometry(bus.subscriber(topic::ODOMETRY, &dq)?),
        ),
        StageId::Camera => (
            Feed::Truth(bus.publisher(topic::TRUTH, &dq)?),
            if image {
                Output::Frames(bus.frame_subscriber(topic::FRAME, &fq)?)
            } else {
                Output::Features(bus.subscriber(topic::OBSERVED, &dq)?)
            },
        ),
        StageId::Latency if image => (
            Feed::Frames {
                port: bus.frame_publisher(topic::FRAME, frame_len, &fq)?,
                delivered: false,
            },
            Output::Frames(bus.frame_subscriber(topic::FRAME_DELAYED, &fq)?),
        ),
        StageId::Latency => (
            Feed::Observed(bus.publisher(topic::OBSERVED, &dq)?),
            Output::Features(bus.subscriber(topic::OBSERVED_DELAYED, &dq)?),
        ),
        StageId::Features if image => (
            Feed::Frames {
                port: bus.frame_publisher(topic::FRAME_DELAYED, frame_len, &fq)?,
                delivered: true,
            },
            Output::Features(bus.subscriber(topic::FEATURES, &dq)?),
        ),
        StageId::Features => (
            Feed::Features(bus.publisher(topic::OBSERVED_DELAYED, &dq)?),
            Output::Features(bus.subscriber(topic::FEATURES, &dq)?),
        ),
        StageId::Estimator => (
            Feed::Estimator {
                features: bus.publisher(topic::FEATURES, &dq)?,
                odometry: bus.publisher(topic::ODOMETRY, &dq)?,
                truth: bus.publisher(topic::TRUTH, &dq)?,
            },
            Output::Estimate(bus.subscriber(topic::ESTIMATE, &dq)?),
        ),
        StageId::Controller => (
            Feed::Estimate(bus.publisher(topic::ESTIMATE, &dq)?),
            Output::Command(bus.subscriber(topic::COMMAND, &dq)?),
        ),
        other => bail!("stage {} cannot be benched", other.name()),
    };
    let specs = [ServiceSpec {
        name: b.stage.clone(),
        stage: id,
        instance: 0,
        link: None,
        binary: None,
    }];
    let mut children: Children = spawn(launch, &specs)?;
    wait_ready(
        &ready,
        &mut children,
        &specs,
        u64::MAX,
        launch.ready_timeout,
    )??;
    let steps = rec.ticks.len() as u64;
    let geometry = s.frame_geometry();
    // Sends tick k's inputs; returns their publish stamp (after a frame is copied in).
    let send = |run: u64, k: u64| -> Result<u64> {
        let t = &rec.ticks[k as usize];
        let set_f = |x: &mut Features, r| x.run = r;
        let set_t = |x: &mut Truth, r| x.run = r;
        let now = monotonic_ns();
        match &feed {
            Feed::Truth(p) => p.send(stamped(&t.truth, run, now, set_t))?,
            Feed::Observed(p) => p.send(stamped(&t.observed, run, now, set_f))?,
            Feed::Features(p) => p.send(stamped(&t.delivered, run, now, set_f))?,
            Feed::Frames { port, delivered } => {
                let src = if *delivered {
                    &t.delivered
                } else {
                    &t.observed
                };
                let frame = src
                    .header
                    .frame()
                    .and_then(|seq| rec.frames.get(seq as usize));
                let mut loan = match frame {
                    Some(f) => port.loan_copy(f)?,
                    None => port.loan(0)?,
                };
                let now = monotonic_ns();
                *loan.user_header_mut() = FrameHeader {
                    header: stamped(src, run, now, set_f).header,
                    run,
                    width: geometry.width,
                    height: geometry.height,
                    stride: geometry.stride,
                    format: FrameHeader::format_code(geometry.format),
                    valid: frame.is_some() as u32,
                    reserved: 0,
                };
                port.send(loan)?;
                return Ok(now);
            }
            Feed::Estimator {
                features,
                odometry,
                truth,
            } => {
                truth.send(stamped(&t.truth, run, now, set_t))?;
                features.send(stamped(&t.delivered, run, now, set_f))?;
                odometry.send(stamped(&t.odometry, run, now, |x, r| x.run = r))?;
            }
            Feed::Estimate(p) => p.send(stamped(&t.estimate, run, now, |x, r| x.run = r))?,
            Feed::Command { command, recorded } => {
                // Output k + 1 answers the command of tick k.
                recorded.send(Recorded {
                    run,
                    upto: k - 1,
                    window: uvs_supervisor::RECORDER_WINDOW,
                })?;
                let c = &rec.ticks[k as usize - 1].command;
                command.send(stamped(c, run, now, |x, r| x.run = r))?;
            }
        }
        Ok(now)
    };
    let in_flight = match (id, b.pace) {
        // The odometry answers a command with the next tick, and the lock-step estimator takes
        // tick k + 1 only after it answered k: one at a time by nature.
        (StageId::Odometry | StageId::Estimator, _) => 1,
        (_, Pace::Max) => MAX_IN_FLIGHT,
        (_, Pace::Rate(_)) => RATE_IN_FLIGHT,
    };
    let period = match b.pace {
        Pace::Rate(hz) => Some(Duration::from_secs_f64(1.0 / hz)),
        Pace::Max => None,
    };
    let mut compute = Latency::new();
    let mut transport_in = Latency::new();
    let mut transport_out = Latency::new();
    let mut late_inputs = 0u64;
    let mut samples = 0u64;
    let started = Instant::now();
    let mut run = 0u64;
    while started.elapsed() < b.duration {
        let c = |command| Control {
            command,
            method: Method::ALL
                .iter()
                .position(|&m| m == Method::Paper)
                .unwrap_or(0) as u32,
            run,
            seed: s.run.seed,
        };
        control.send(c(CONTROL_START))?;
        wait_ready(&ready, &mut children, &specs, run, launch.ready_timeout)??;
        if let Feed::Command { recorded, .. } = &feed {
            recorded.send(Recorded {
                run,
                upto: NO_TICK,
                window: uvs_supervisor::RECORDER_WINDOW,
            })?;
        }
        control.send(c(CONTROL_GO))?;
        // The odometry's tick 0 answers GO; every other output answers an input.
        let mut sent_ns = vec![0u64; steps as usize];
        let mut next = if id == StageId::Odometry {
            sent_ns[0] = monotonic_ns();
            1
        } else {
            0
        };
        let mut received = 0u64;
        let run_start = Instant::now();
        let mut last_output = Instant::now();
        let mut failure = None;
        let stopped = serve::<anyhow::Error>(
            &[output.listener()],
            uvs_bus::WaitMode::Block,
            Duration::from_millis(100),
            || {
                let recv_ns = monotonic_ns();
                while let Some((h, r)) = output.next()? {
                    if r != run || h.tick >= steps {
                        continue;
                    }
                    last_output = Instant::now();
                    received += 1;
                    if let Some(hop) = h.hops().iter().rev().find(|x| x.stage == id as u32) {
                        let sent = sent_ns[h.tick as usize];
                        compute.record(hop.publish_ns.saturating_sub(hop.recv_ns));
                        if id != StageId::Odometry || h.tick > 0 {
                            transport_in.record(hop.recv_ns.saturating_sub(sent));
                        }
                        transport_out.record(recv_ns.saturating_sub(hop.publish_ns));
                    }
                    samples += 1;
                }
                if received >= steps {
                    return Ok(uvs_bus::Flow::Stop);
                }
                if last_output.elapsed() > OUTPUT_TIMEOUT {
                    failure = Some(format!(
                        "stage {} sent no output for {OUTPUT_TIMEOUT:?} (run {run}, {received} of {steps} ticks)",
                        b.stage
                    ));
                    return Ok(uvs_bus::Flow::Stop);
                }
                if let Some(e) = children.exited() {
                    failure = Some(e);
                    return Ok(uvs_bus::Flow::Stop);
                }
                while next < steps && next - received < in_flight {
                    if let Some(p) = period {
                        let slot = run_start + p * next as u32;
                        let now = Instant::now();
                        if now < slot {
                            return Ok(uvs_bus::Flow::WakeIn(slot - now));
                        }
                        if now > slot + p {
                            late_inputs += 1;
                        }
                    }
                    sent_ns[next as usize] = send(run, next)?;
                    next += 1;
                }
                Ok(uvs_bus::Flow::Continue)
            },
        )?;
        if let Some(f) = failure {
            bail!(f);
        }
        run += 1;
        if stopped == uvs_bus::Stopped::Signal {
            break;
        }
    }
    let elapsed = started.elapsed().as_secs_f64();
    control.send(Control::exit(run))?;
    children.join(Duration::from_secs(3));
    Ok(StageReport {
        stage: b.stage.clone(),
        input,
        rate_hz: match b.pace {
            Pace::Rate(hz) => Some(hz),
            Pace::Max => None,
        },
        throughput_hz: samples as f64 / elapsed.max(1e-9),
        samples,
        runs: run,
        compute: compute.quantiles(),
        transport_in: transport_in.quantiles(),
        transport_out: transport_out.quantiles(),
        late_inputs,
    })
}
