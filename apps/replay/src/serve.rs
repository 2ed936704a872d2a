//! The stand-ins of a replay (`uvs-replay serve odometry|camera --recording FILE`, which
//! `uvs run --replay FILE` starts in place of those two services): they publish what the
//! recording holds, under fresh stamps, and the downstream stages run as usual.
//!
//! * The odometry publishes each recorded tick's truth and odometry. Lock-step: tick 0 on `GO`,
//!   then tick k + 1 once the command of tick k came (and the recorder allows it), exactly as the
//!   odometry service paces a run; what the command says is not executed: the robot moves as
//!   recorded (open loop). Real time: each tick at its recorded time after `GO`, `--rate` times
//!   as fast; commands are drained unread.
//! * The camera publishes, on each truth of tick k, the frames recorded at tick k: their pixels
//!   (`uvs/frame`) or a direct camera's projections (`uvs/observed`), with their recorded
//!   numbers and a capture time of now. Lock-step, exactly one a tick: the newest recorded up to
//!   it, else the last one again (a real-time recording replayed with `--max` may have none of
//!   a tick).
//!
//! Recorded run r replays as run r of the batch. Frames are streamed from the file by a reader
//! thread a bounded queue ahead of the pipeline, so a long recording is never all in memory.

use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, sync_channel};
use uvs_config::FeatureSource;
use uvs_msg::{
    Features, FrameHeader, Header, Odometry, Recorded, StageId, Truth, monotonic_ns, topic,
};
use uvs_record::Recording;
use uvs_service::{Flow, RunEvent, ServiceArgs, UsageError, Wake, start};

/// Which service a stand-in replaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stand {
    /// The odometry: truth and odometry.
    Odometry,
    /// The camera: frames, or direct projections.
    Camera,
}

/// `uvs-replay serve`'s command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// The service it stands in for.
    #[arg(value_enum)]
    pub stand: Stand,
    /// The recording.
    #[arg(long)]
    pub recording: PathBuf,
    /// Real time: publish the recorded ticks this many times as fast as recorded.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// The service arguments (--config, --prefix, --set).
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// Runs the stand-in until the supervisor says `EXIT`.
pub fn run(args: &ServeArgs) -> Result<()> {
    match args.stand {
        Stand::Odometry => odometry(args),
        Stand::Camera => camera(args),
    }
}

/// One recorded tick of the robot.
#[derive(Debug, Clone, Copy)]
struct Tick {
    truth: Truth,
    odometry: Odometry,
}

/// The recorded ticks of every run, in order (truth and odometry both recorded).
fn recorded_ticks(r: &Recording) -> Result<BTreeMap<u64, Vec<Tick>>> {
    let mut odometry: BTreeMap<(u64, u64), Odometry> = BTreeMap::new();
    for s in r.samples::<Odometry>(topic::ODOMETRY)? {
        odometry
            .entry((s.sample.run, s.sample.header.tick))
            .or_insert(s.sample);
    }
    let mut runs: BTreeMap<u64, BTreeMap<u64, Tick>> = BTreeMap::new();
    for s in r.samples::<Truth>(topic::TRUTH)? {
        let t = s.sample;
        if let Some(&o) = odometry.get(&(t.run, t.header.tick)) {
            runs.entry(t.run)
                .or_default()
                .entry(t.header.tick)
                .or_insert(Tick {
                    truth: t,
                    odometry: o,
                });
        }
    }
    Ok(runs
        .into_iter()
        .map(|(run, ticks)| (run, ticks.into_values().collect()))
        .collect())
}

/// The run being replayed.
struct Replaying<'a> {
    run: u64,
    ticks: &'a [Tick],
    /// The next tick to publish (an index into `ticks`).
    next: usize,
    /// Lock-step: the recorder's flow control.
    recorded: Option<Recorded>,
    /// Lock-step: the next tick waits for the recorder.
    held: bool,
    /// Real time: `GO`'s time.
    origin_ns: Option<u64>,
}

fn odometry(args: &ServeArgs) -> Result<()> {
    let svc = start(&args.service, StageId::Odometry, "odometry")?;
    let s = &svc.scenario;
    let recording =
        Recording::open(&args.recording).map_err(|e| UsageError(format!("--recording: {e}")))?;
    let runs = recorded_ticks(&recording)?;
    drop(recording);
    let uvs_service::OdometryPorts {
        truth,
        odometry,
        commands,
        recorded,
    } = uvs_service::OdometryPorts::open(&svc)?;
    let realtime = s.realtime();
    let rate = args.rate;
    let publish = |r: &mut Replaying<'_>, tick_ns: u64| -> Result<()> {
        let Tick {
            truth: t,
            odometry: o,
        } = r.ticks[r.next];
        let recv_ns = monotonic_ns();
        let mut header = Header::new(t.header.tick);
        header.tick_ns = tick_ns;
        header.push_hop(StageId::Odometry, recv_ns, monotonic_ns());
        truth.send(Truth {
            header,
            run: r.run,
            ..t
        })?;
        odometry.send(Odometry {
            header,
            run: r.run,
            ..o
        })?;
        r.next += 1;
        Ok(())
    };
    // When recorded tick `i` is due after `GO` (real time).
    let due = |r: &Replaying<'_>, i: usize| -> u64 {
        let since = r.ticks[i].truth.header.tick_ns - r.ticks[0].truth.header.tick_ns;
        r.origin_ns.unwrap_or(0) + (since as f64 / rate) as u64
    };
    let mut current: Option<Replaying<'_>> = None;
    let inputs = if realtime {
        vec![]
    } else {
        vec![commands.listener(), recorded.listener()]
    };
    svc.serve(&inputs, |wake| {
        if let Wake::Control(event) = wake {
            match *event {
                RunEvent::Start { run, .. } => {
                    let Some(ticks) = runs.get(&run).filter(|t| !t.is_empty()) else {
                        bail!(UsageError(format!(
                            "--recording {}: has no run {run} with truth and odometry (it has {})",
                            args.recording.display(),
                            runs.len()
                        )));
                    };
                    current = Some(Replaying {
                        run,
                        ticks,
                        next: 0,
                        recorded: None,
                        held: false,
                        origin_ns: None,
                    });
                }
                RunEvent::Go { run } => {
                    if let Some(r) = current.as_mut().filter(|r| r.run == run) {
                        let now = monotonic_ns();
                        r.origin_ns = Some(now);
                        publish(r, now)?;
                        if realtime && r.next < r.ticks.len() {
                            let wait = due(r, r.next).saturating_sub(monotonic_ns());
                            return Ok(Flow::WakeIn(std::time::Duration::from_nanos(wait)));
                        }
                    }
                }
                RunEvent::Exit => {}
            }
            return Ok(Flow::Continue);
        }
        let Some(r) = current.as_mut() else {
            while commands.receive()?.is_some() || recorded.receive()?.is_some() {}
            return Ok(Flow::Continue);
        };
        if realtime {
            while commands.receive()?.is_some() {}
            if r.origin_ns.is_none() {
                return Ok(Flow::Continue);
            }
            while r.next < r.ticks.len() && due(r, r.next) <= monotonic_ns() {
                let at = due(r, r.next);
                publish(r, at)?;
            }
            return Ok(match r.next < r.ticks.len() {
                true => Flow::WakeIn(std::time::Duration::from_nanos(
                    due(r, r.next).saturating_sub(monotonic_ns()),
                )),
                false => Flow::Continue,
            });
        }
        while let Some(rec) = recorded.receive()? {
            if rec.run == r.run {
                r.recorded = Some(rec);
            }
        }
        let allowed = |r: &Replaying<'_>| {
            let tick = r.ticks[r.next].truth.header.tick;
            r.recorded.is_none_or(|rec| rec.allows(tick))
        };
        if r.held && allowed(r) {
            r.held = false;
            publish(r, monotonic_ns())?;
        }
        while let Some(cmd) = commands.receive()? {
            // The command of the newest tick published lets the next one go; what it says is
            // not executed (the robot moves as recorded).
            let newest = r.next.checked_sub(1).map(|i| r.ticks[i].truth.header.tick);
            if cmd.run != r.run || Some(cmd.header.tick) != newest || r.held {
                continue;
            }
            if r.next < r.ticks.len() {
                if allowed(r) {
                    publish(r, monotonic_ns())?;
                } else {
                    r.held = true;
                }
            }
        }
        Ok(Flow::Continue)
    })
}

/// One recorded camera sample: a frame with its pixels, or a direct camera's projection.
#[derive(Clone)]
enum Shot {
    Frame(FrameHeader, Vec<u8>),
    Direct(Features),
}

impl Shot {
    fn key(&self) -> (u64, u64) {
        match self {
            Shot::Frame(h, _) => (h.run, h.header.tick),
            Shot::Direct(f) => (f.run, f.header.tick),
        }
    }
}

/// Reads the recorded camera in a thread, a bounded queue ahead of the stand-in.
fn stream_shots(path: PathBuf, features: FeatureSource) -> Result<Receiver<Result<Shot>>> {
    let recording = Recording::open(&path).map_err(|e| UsageError(format!("--recording: {e}")))?;
    let counts = recording
        .written_summary()
        .and_then(|s| s.topics.get(topic::FRAME).cloned());
    if features == FeatureSource::Image
        && let Some(c) = &counts
        && c.pixels_kept != Some(c.messages)
    {
        bail!(UsageError(format!(
            "--recording {}: {} of its {} camera frames keep their pixels (recorded with --frames other than every): a replay needs them all",
            path.display(),
            c.pixels_kept.unwrap_or(0),
            c.messages
        )));
    }
    let (tx, rx) = sync_channel::<Result<Shot>>(8);
    std::thread::Builder::new()
        .name("replay-reader".into())
        .spawn(move || {
            let result = match features {
                FeatureSource::Image => recording.frames(topic::FRAME, |f| {
                    let shot = Shot::Frame(f.header, f.pixels.unwrap_or_default().to_vec());
                    // The stand-in gone (the batch ended): stop reading.
                    let _ = tx.send(Ok(shot));
                    Ok(())
                }),
                FeatureSource::Direct => {
                    recording.samples::<Features>(topic::OBSERVED).map(|all| {
                        for s in all {
                            if tx.send(Ok(Shot::Direct(s.sample))).is_err() {
                                break;
                            }
                        }
                    })
                }
            };
            if let Err(e) = result {
                let _ = tx.send(Err(anyhow::Error::new(e).context("reading the recording")));
            }
        })
        .context("cannot start the recording's reader")?;
    Ok(rx)
}

fn camera(args: &ServeArgs) -> Result<()> {
    let svc = start(&args.service, StageId::Camera, "camera")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let frame_len = s.frame_geometry().byte_len()?;
    let truth = svc.bus.subscriber::<Truth>(topic::TRUTH, &qos)?;
    let uvs_service::CameraPorts { observed, frames } =
        uvs_service::CameraPorts::open(&svc, frame_len)?;
    let shots = stream_shots(args.recording.clone(), s.run.features)?;
    let mut pending: Option<Shot> = None;
    let mut last: Option<Shot> = None;
    let lockstep = !s.realtime();
    let mut run = None;
    svc.serve(&[truth.listener()], |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run: r, .. } = *event {
                run = Some(r);
            }
            return Ok(Flow::Continue);
        }
        while let Some(t) = truth.receive()? {
            if Some(t.run) != run {
                continue;
            }
            let now_key = (t.run, t.header.tick);
            // The shots recorded at this tick (lock-step: up to it).
            let mut due = Vec::new();
            loop {
                let shot = match pending.take() {
                    Some(shot) => shot,
                    None => match shots.try_recv() {
                        Ok(shot) => shot?,
                        Err(std::sync::mpsc::TryRecvError::Empty) => match shots.recv() {
                            Ok(shot) => shot?,
                            Err(_) => break,
                        },
                        Err(std::sync::mpsc::TryRecvError::Disconnected) => break,
                    },
                };
                if shot.key() > now_key {
                    pending = Some(shot);
                    break;
                }
                if shot.key() == now_key || lockstep {
                    due.push(shot);
                }
            }
            if lockstep {
                // A lock-step pipeline waits for one frame a tick. A lock-step recording has
                // it; a real-time one (replayed with --max) may have two exposures numbered by
                // one pose's tick and none of the next, or none in a stall: the newest recorded
                // up to this tick, else the last one again (else, before the first, the next).
                let one = due
                    .pop()
                    .or_else(|| last.take())
                    .or_else(|| pending.clone());
                due = one.into_iter().collect();
            }
            for shot in due {
                let capture_ns = monotonic_ns();
                match &shot {
                    Shot::Frame(recorded, pixels) => {
                        let Some(p) = &frames else { continue };
                        let mut header = Header::new(t.header.tick);
                        header.frame_seq = recorded.header.frame_seq;
                        header.capture_ns = capture_ns;
                        header.push_hop(StageId::Camera, capture_ns, monotonic_ns());
                        let mut loan = p.loan_copy(pixels)?;
                        *loan.user_header_mut() = FrameHeader {
                            header,
                            ..*recorded
                        };
                        p.send(loan)?;
                    }
                    Shot::Direct(recorded) => {
                        let Some(p) = &observed else { continue };
                        let mut header = Header::new(t.header.tick);
                        header.frame_seq = recorded.header.frame_seq;
                        header.capture_ns = capture_ns;
                        header.push_hop(StageId::Camera, capture_ns, monotonic_ns());
                        p.send(Features {
                            header,
                            ..*recorded
                        })?;
                    }
                }
                if lockstep {
                    last = Some(shot);
                }
            }
        }
        Ok(Flow::Continue)
    })
}
