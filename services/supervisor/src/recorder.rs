//! The recorder of a run: it reads every tick's truth, features, estimate and command off the
//! bus as the pipeline publishes them (and, in real time, the odometry and the estimator's
//! journal, which a restarted service's resume file is made from), paces a lock-step pipeline
//! (the odometry may run [`RECORDER_WINDOW`] ticks ahead of it), and turns the ticks into the
//! run's [`RunRecord`] with the very [`record_step`] `uvs sim` uses.
//!
//! Lock-step, every tick must be complete, in order (a missing sample can never come: once the
//! service that lost it is restarted the run starts again from tick 0, or it ends, `failed`,
//! with the ticks complete so far). Real time, a tick that lacks a sample
//! is a gap: it is counted and recorded as it is (a tick without truth holds the robot where it
//! last was: its plant was down with its odometry, so it stood still).

use anyhow::Result;
use std::time::Instant;
use uvs_bus::{Publisher, Subscriber};
use uvs_config::Scenario;
use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::delay::Method;
use uvs_core::metrics::summarize;
use uvs_msg::{
    CommandMsg, Control, EstimateMsg, EstimatorInput, Execution, Features, Odometry, Ready,
    Recorded, StageId, Truth,
};
use uvs_report::{FrameDelay, Gaps, RunRecord, StepInputs, record_step};
use uvs_service::resume::JournalStep;
use uvs_service::{Resume, RobotState};

/// Ticks a run's record reserves room for at its start; a longer run's grows by doubling.
pub const PREALLOCATED_TICKS: usize = 1 << 16;

/// Makes `v` long enough to hold index `k` (`Vec::resize` grows its capacity by doubling).
fn grow<T: Default + Clone>(v: &mut Vec<T>, k: usize) {
    if k >= v.len() {
        v.resize(k + 1, T::default());
    }
}

/// Ticks either side of the tick a frame was given where the recorder looks for its own.
const FRAME_SEARCH_TICKS: u64 = 32;

/// The tick of the frame captured at `capture_ns` (its features are filed under their own
/// tick), looked for near `given`, the tick it was given; `None` if it is not there.
fn frame_of_capture(ticks: &[Partial], given: u64, capture_ns: u64) -> Option<u64> {
    let lo = given.saturating_sub(FRAME_SEARCH_TICKS);
    let hi = (given + FRAME_SEARCH_TICKS + 1).min(ticks.len() as u64);
    (lo..hi).find(|&k| {
        ticks[k as usize]
            .features
            .is_some_and(|f| f.header.capture_ns == capture_ns && f.header.frame().is_some())
    })
}

/// Lock-step: ticks the pipeline may run ahead of the recorder (its queues hold 64).
pub const RECORDER_WINDOW: u64 = 4;

/// The supervisor's ports: run control and flow control out, readiness and the recorded
/// topics in.
pub(crate) struct Ports {
    pub(crate) control: Publisher<Control>,
    pub(crate) recorded: Publisher<Recorded>,
    pub(crate) ready: Subscriber<Ready>,
    pub(crate) truth: Subscriber<Truth>,
    pub(crate) features: Subscriber<Features>,
    pub(crate) estimate: Subscriber<EstimateMsg>,
    pub(crate) command: Subscriber<CommandMsg>,
    /// Across hosts: the bridge's measured offsets to the other hosts' clocks.
    pub(crate) clock: Option<Subscriber<uvs_msg::ClockOffset>>,
    /// Lock-step with `--record`: how far the MCAP recorder has every sample.
    pub(crate) recorder: Option<Subscriber<Recorded>>,
    /// Real time: the odometry (the direct topic) and the estimator's journal.
    pub(crate) odometry: Option<Subscriber<Odometry>>,
    pub(crate) journal: Option<Subscriber<EstimatorInput>>,
}

/// The supervisor's view of one tick.
#[derive(Default, Clone, Copy)]
pub(crate) struct Partial {
    truth: Option<Truth>,
    features: Option<Features>,
    estimate: Option<EstimateMsg>,
    command: Option<CommandMsg>,
}

impl Partial {
    fn complete(&self, realtime: bool) -> bool {
        self.truth.is_some()
            && (realtime || self.features.is_some())
            && self.estimate.is_some()
            && self.command.is_some()
    }

    /// Which samples the tick has, for a message.
    pub(crate) fn describe(&self) -> String {
        format!(
            "truth {}, features {}, estimate {}, command {}",
            self.truth.is_some(),
            self.features.is_some(),
            self.estimate.is_some(),
            self.command.is_some()
        )
    }
}

/// Everything recorded of one run so far.
pub(crate) struct RunState {
    /// The run's index in the batch (its place in the records and in `summary.json`).
    pub(crate) index: u64,
    /// The run's id on the bus (a lock-step run started again after a restart gets a new one).
    pub(crate) run: u64,
    pub(crate) method: Method,
    pub(crate) seed: u64,
    /// The run's length, ticks.
    steps: usize,
    /// The ticks seen so far (grown as they come: a run of a million ticks that is stopped
    /// early holds only what it saw).
    pub(crate) ticks: Vec<Partial>,
    /// Real time: each tick's odometry reading.
    odometry: Vec<Option<[f64; 2]>>,
    /// Real time: the estimator's journal, in the order it came.
    journal: Vec<EstimatorInput>,
    /// The newest truth.
    last_truth: Option<Truth>,
    /// When tick 0 began (from the first truth).
    origin_ns: Option<u64>,
    /// Lock-step: ticks complete, in order. Real time: ticks complete, in any order.
    pub(crate) complete: usize,
    /// When a tick last became complete (or the run began).
    pub(crate) last_progress: Instant,
    /// Real time: the machine's steal time when the run began ([`crate::steal`]).
    steal_from: Option<u64>,
}

impl RunState {
    /// An empty record of run `run` (its buffers sized for the whole run, up to
    /// [`PREALLOCATED_TICKS`]; beyond, they grow by doubling: never an allocation per sample).
    pub(crate) fn new(
        scenario: &Scenario,
        index: u64,
        run: u64,
        method: Method,
        seed: u64,
    ) -> Self {
        let steps = scenario.run.steps as usize;
        let realtime = scenario.realtime();
        Self {
            index,
            run,
            method,
            seed,
            steps,
            ticks: Vec::with_capacity(steps.min(PREALLOCATED_TICKS)),
            odometry: Vec::with_capacity(if realtime {
                steps.min(PREALLOCATED_TICKS)
            } else {
                0
            }),
            journal: Vec::with_capacity(if realtime {
                steps.min(PREALLOCATED_TICKS)
            } else {
                0
            }),
            last_truth: None,
            origin_ns: None,
            complete: 0,
            last_progress: Instant::now(),
            steal_from: realtime.then(crate::steal::steal_ticks).flatten(),
        }
    }

    /// The newest tick the robot's clock has reached.
    pub(crate) fn newest_tick(&self) -> Option<u64> {
        self.last_truth.map(|t| t.header.tick)
    }

    /// The tick of the robot's clock at `ns` (CLOCK_MONOTONIC), if the clock's origin is
    /// known yet.
    pub(crate) fn tick_at(&self, scenario: &Scenario, ns: u64) -> Option<u64> {
        let period_ns = uvs_service::millis(scenario.pipeline.period_ms).as_nanos() as u64;
        self.origin_ns
            .map(|o| ns.saturating_sub(o) / period_ns.max(1))
            .or(self.newest_tick())
    }

    /// Drains every recorded topic; returns true if a tick became complete.
    pub(crate) fn drain(&mut self, ports: &Ports, realtime: bool) -> Result<bool> {
        let steps = self.steps;
        let run = self.run;
        let mut newly = 0usize;
        macro_rules! drain {
            ($sub:expr, $field:ident) => {
                while let Some(s) = $sub.receive()? {
                    let k = s.header.tick as usize;
                    if s.run == run && k < steps {
                        grow(&mut self.ticks, k);
                        let was = self.ticks[k].complete(realtime);
                        self.ticks[k].$field = Some(s);
                        if !was && self.ticks[k].complete(realtime) {
                            newly += 1;
                        }
                    }
                }
            };
        }
        while let Some(t) = ports.truth.receive()? {
            let k = t.header.tick as usize;
            if t.run != run || k >= steps {
                continue;
            }
            if self.origin_ns.is_none() && t.header.tick_ns != 0 {
                self.origin_ns = Some(t.header.tick_ns);
            }
            if self
                .last_truth
                .is_none_or(|l| t.header.tick >= l.header.tick)
            {
                self.last_truth = Some(t);
            }
            grow(&mut self.ticks, k);
            let was = self.ticks[k].complete(realtime);
            self.ticks[k].truth = Some(t);
            if !was && self.ticks[k].complete(realtime) {
                newly += 1;
            }
        }
        drain!(ports.features, features);
        drain!(ports.estimate, estimate);
        drain!(ports.command, command);
        if let Some(sub) = &ports.odometry {
            while let Some(o) = sub.receive()? {
                let k = o.header.tick as usize;
                if o.run == run && k < steps {
                    grow(&mut self.odometry, k);
                    self.odometry[k] = Some(o.position);
                }
            }
        }
        if let Some(sub) = &ports.journal {
            while let Some(j) = sub.receive()? {
                if j.run == run && self.journal.len() < steps {
                    self.journal.push(j);
                }
            }
        }
        let before = self.complete;
        if realtime {
            self.complete += newly;
        } else {
            while self
                .ticks
                .get(self.complete)
                .is_some_and(|p| p.complete(false))
            {
                self.complete += 1;
            }
        }
        if self.complete > before {
            self.last_progress = Instant::now();
        }
        Ok(self.complete > before)
    }

    /// Real time: the run is over once its last tick has its truth and either its estimate
    /// and command, or `linger` has passed since.
    pub(crate) fn finished(&self, realtime: bool, linger: std::time::Duration) -> bool {
        let steps = self.steps;
        if !realtime {
            return self.complete == steps;
        }
        let Some(last) = self.ticks.get(steps - 1) else {
            return false;
        };
        last.truth.is_some()
            && (last.complete(true)
                || last.truth.is_some_and(|t| {
                    uvs_msg::monotonic_ns().saturating_sub(t.header.tick_ns)
                        > linger.as_nanos() as u64
                }))
    }

    /// The resume file's contents for a service restarted now: the run, the clock's origin,
    /// the robot as last published, and (for the estimator) the journal and the odometry of
    /// the ticks after it.
    pub(crate) fn resume(&self, scenario: &Scenario, with_journal: bool) -> Resume {
        let method = Method::ALL
            .iter()
            .position(|&m| m == self.method)
            .unwrap_or(0) as u32;
        let period_ns = uvs_service::millis(scenario.pipeline.period_ms).as_nanos() as u64;
        let origin_ns = self.origin_ns.unwrap_or_else(|| {
            self.last_truth.map_or(uvs_msg::monotonic_ns(), |t| {
                t.header.tick_ns.saturating_sub(t.header.tick * period_ns)
            })
        });
        let robot = self.last_truth.map(|t| RobotState {
            tick: t.header.tick,
            position: t.robot,
            heading: t.heading,
            measured: self
                .odometry
                .get(t.header.tick as usize)
                .copied()
                .flatten()
                .unwrap_or(t.robot),
        });
        let (journal, missed) = if with_journal {
            let mut steps: Vec<&EstimatorInput> = self.journal.iter().collect();
            steps.sort_by_key(|j| j.header.tick);
            steps.dedup_by_key(|j| j.header.tick);
            let next = steps.last().map_or(0, |j| j.header.tick + 1);
            let missed = self
                .odometry
                .iter()
                .enumerate()
                .skip(next as usize)
                .filter_map(|(k, p)| p.map(|p| (k as u64, p)))
                .collect();
            (steps.into_iter().map(JournalStep::of).collect(), missed)
        } else {
            (Vec::new(), Vec::new())
        };
        Resume {
            run: self.run,
            method,
            seed: self.seed,
            origin_ns,
            robot,
            journal,
            missed,
        }
    }

    /// The record of the run: lock-step, its ticks complete in order; real time, every tick
    /// up to the newest with a sample, gaps counted. `complete` says whether the run ran to its
    /// end.
    pub(crate) fn record(
        &self,
        scenario: &Scenario,
        camera: &Camera,
        complete: bool,
    ) -> Result<RunRecord> {
        let realtime = scenario.realtime();
        let upto = if realtime {
            self.ticks
                .iter()
                .rposition(|p| p.truth.is_some() || p.estimate.is_some() || p.command.is_some())
                .map_or(0, |k| k + 1)
        } else {
            self.complete
        };
        let ticks = &self.ticks[..upto];
        let steps = scenario.run.steps as usize;
        let path = scenario.target_path();
        let mut rows = Vec::with_capacity(upto);
        let mut errors = Vec::with_capacity(upto);
        let mut frames = Vec::new();
        let mut gaps = Gaps::default();
        let mut start = uvs_report::StartRecord::default();
        let mut last_seq = None;
        let mut sighted = Vec::new();
        // A tick without truth: the robot where it last was (its plant was down).
        let mut robot = Vec2::from(scenario.robot.start);
        for (k, p) in ticks.iter().enumerate() {
            match p.truth {
                Some(t) => robot = Vec2::from(t.robot),
                None => gaps.truth += 1,
            }
            let target = p
                .truth
                .map_or_else(|| path.position(k as u64), |t| Vec2::from(t.target));
            gaps.estimate += p.estimate.is_none() as u64;
            gaps.command += p.command.is_none() as u64;
            // Lock-step: the features of tick k. Real time: the frame the estimator took at
            // tick k, if it took a new one (features are filed under their frame's tick).
            // With useless numbers the frame is the one of the estimate's capture time, found
            // near the tick the estimator gave it: its own tick, whatever it was given.
            let counted = scenario.camera.sequence.is_counted();
            let (features, frame_tick) = if realtime {
                let seq = p
                    .estimate
                    .and_then(|e| e.header.frame())
                    .filter(|&s| Some(s) != last_seq);
                if let Some(e) = p.estimate {
                    last_seq = e.header.frame();
                }
                let own = match (seq, p.estimate) {
                    (Some(s), _) if counted => Some(s),
                    (Some(s), Some(e)) => frame_of_capture(ticks, s, e.header.capture_ns),
                    _ => None,
                };
                let f = own
                    .or(seq)
                    .and_then(|s| ticks.get(s as usize))
                    .and_then(|p| p.features);
                (f, own)
            } else {
                // Lock-step files the features the estimator took under the tick it took them
                // (the latency stage is upstream): their own tick is not found here.
                (p.features, None)
            };
            let delivered = features.and_then(|f| f.to_frame());
            // The camera's own view of the error: in each new frame, the robot's marker to
            // the target's, at the frame's own tick.
            if let Some(d) = delivered.as_ref().filter(|_| realtime)
                && let (Some(r), Some(t)) = (d.robot, d.target)
            {
                sighted.push((frame_tick.unwrap_or(d.seq), (r - t).norm()));
            }
            let arrival_ns = p.estimate.and_then(|e| {
                e.header
                    .hops()
                    .iter()
                    .find(|h| h.stage == StageId::Features as u32)
                    .map(|h| h.publish_ns.saturating_sub(e.header.capture_ns))
            });
            // A frame's lag by its number; a camera that numbers uselessly (`camera.sequence`)
            // leaves the capture tick the estimator gave it.
            let numbered = if counted {
                delivered.as_ref().map(|d| d.seq)
            } else {
                delivered.and(p.estimate.and_then(|e| e.header.frame()))
            };
            if let (Some(seq), Some(hop)) = (
                numbered,
                p.estimate.and_then(|e| {
                    e.header
                        .hops()
                        .iter()
                        .find(|h| h.stage == StageId::Estimator as u32)
                        .map(|h| (e.header.capture_ns, *h))
                }),
            ) {
                frames.push(FrameDelay {
                    tick: k as u64,
                    given_tick: seq,
                    frame_tick,
                    lag_ticks: k as i64 - seq as i64,
                    age_ns: hop.1.recv_ns.saturating_sub(hop.0),
                    arrival_ns,
                })
            }
            let estimate = p.estimate.map(|e| e.unpack());
            start.observe(k as u64, estimate.as_ref().map(|e| &e.phase));
            let command = p.command.map(|c| Vec2::from(c.dp));
            let executed = if !realtime {
                // Lock-step executes every command, over the period after its tick.
                (command, "fresh")
            } else if k + 1 >= steps {
                (None, "end")
            } else {
                match self.ticks.get(k + 1).and_then(|n| n.truth) {
                    Some(next) => {
                        let (how, dp, _) = next.executed();
                        (Some(Vec2::from(dp)), how.name())
                    }
                    None => (None, Execution::Down.name()),
                }
            };
            // A period whose robot executed no command at all (a held or late one is one).
            let moved_on =
                [Execution::Fresh, Execution::Late, Execution::Held].map(Execution::name);
            if realtime && k + 1 < steps && !moved_on.contains(&executed.1) {
                gaps.stood_still += 1;
            }
            let (err, row) = record_step(
                camera,
                StepInputs {
                    seed: self.seed,
                    method: self.method,
                    tick: k as u64,
                    robot,
                    target,
                    delivered: delivered.as_ref(),
                    estimate: estimate.as_ref(),
                    command,
                    executed,
                },
            );
            errors.push(err);
            rows.push(row);
        }
        let summary = summarize(&errors, &scenario.metrics);
        let end_to_end_ns = ticks
            .iter()
            .filter_map(|p| p.command)
            .filter_map(|c| uvs_probe::end_to_end(&c.header))
            .collect();
        Ok(RunRecord {
            frames,
            sighted,
            end_to_end_ns,
            method: self.method,
            seed: self.seed,
            rows,
            errors,
            summary,
            complete,
            gaps,
            start,
            steal_ms: self
                .steal_from
                .zip(crate::steal::steal_ticks())
                .map(|(from, to)| crate::steal::steal_ms(from, to)),
        })
    }
}
