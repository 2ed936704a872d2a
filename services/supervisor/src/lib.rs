//! `uvs run`: the scenario as a multi-process pipeline over iceoryx2.
//!
//! The supervisor creates the run's prefix (cleaning what a crashed earlier run with the same
//! prefix left), opens its own ports (run control, ready, and the recorder's subscribers), spawns
//! each service as a child in its own process group (each dies with the supervisor through
//! `PR_SET_PDEATHSIG`), waits until every service is ready, and then, for each (method, seed),
//! starts a run, waits for every service to be ready for it, says `GO`, and records every tick
//! from the samples that actually crossed the bus.
//!
//! A service that exits is restarted by its `pipeline.restart` policy after a back-off; in a
//! real-time run it rejoins the run at its current tick with its state from a resume file
//! ([`uvs_service::resume`]); in a lock-step run, whose tick died with it, the run starts
//! again from tick 0 and its replayed ticks are checked equal to those recorded before. A
//! service that may not restart, a stall longer than
//! `pipeline.stall_ms`, or SIGINT/SIGTERM ends the batch early: whatever ends it, the runs
//! recorded so far (the last one up to its end) come back with a [`BatchOutcome`] that says how
//! it ended. At the end it sends `EXIT`, waits for the children (SIGTERM, then SIGKILL after a
//! timeout) and removes the prefix's files.

pub mod children;
mod faults;
pub mod launch;
pub mod recorder;
pub mod steal;

pub use children::{Children, Exit, NotReady, spawn, wait_ready, wait_ready_asking};
pub use launch::{
    BRIDGE, FaultKind, FaultSpec, Launch, PipelineError, REPLAY_BINARY, Replay, SERVICES,
    ServiceExe, ServiceSpec, current_exe, local_services, services,
};

/// Across hosts, how often a `START` is sent again until every service has answered it.
pub const START_AGAIN: Duration = Duration::from_millis(500);
pub use recorder::RECORDER_WINDOW;

use crate::children::{ObserverChild, wait_observer};
use crate::faults::{Faults, Verdict};
use crate::recorder::{Ports, RunState};
use anyhow::Result;
use std::path::PathBuf;
use std::time::Duration;
use uvs_bus::{Bus, Flow, WaitMode, serve};
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_msg::{
    CONTROL_GO, CONTROL_START, CommandMsg, Control, EstimateMsg, EstimatorInput, Features, NO_TICK,
    Odometry, Ready, Recorded, StageId, Truth, topic,
};
use uvs_report::{BatchOutcome, BatchStatus, RunRecord, recovered_tick};

/// What a batch through the pipeline gave: every run recorded (the last one possibly cut
/// short) and how the batch ended.
#[derive(Debug)]
pub struct PipelineOutcome {
    /// The runs, in (method, seed) order.
    pub records: Vec<RunRecord>,
    /// How it ended, with its faults and warnings.
    pub outcome: BatchOutcome,
}

impl PipelineOutcome {
    /// The records, if every run completed (else the reason, as an error).
    pub fn into_complete(self) -> Result<Vec<RunRecord>> {
        match self.outcome.status {
            BatchStatus::Complete => Ok(self.records),
            status => anyhow::bail!(
                "the batch ended {status:?}: {}",
                self.outcome.reason.unwrap_or_default()
            ),
        }
    }
}

/// Runs every (method, seed) of `scenario` through the pipeline; prints the processes it starts.
/// Fails only before the first run starts (bad input, a prefix in use, a service that never
/// became ready); after that, every end comes back as a [`PipelineOutcome`].
pub fn run_pipeline(
    scenario: &Scenario,
    methods: &[Method],
    launch: &Launch,
) -> Result<PipelineOutcome> {
    claim_prefix(scenario, launch)?;
    let mut sup = Supervisor::new(scenario, launch);
    let result = sup.supervise(methods);
    // Whatever happened, nothing of this run stays behind.
    for path in &sup.resume_files {
        let _ = std::fs::remove_file(path);
    }
    let _ = uvs_bus::remove_run_files(&launch.prefix);
    result
}

/// Checks the launch ([`check_launch`]), refuses a prefix a live process uses, and removes what
/// a crashed earlier run with the prefix left.
fn claim_prefix(scenario: &Scenario, launch: &Launch) -> Result<()> {
    check_launch(scenario, launch)?;
    let live = uvs_bus::live_nodes(&launch.prefix)?;
    if let Some((name, pid)) = live.first() {
        return Err(PipelineError::Usage(format!(
            "run prefix {:?} is in use: a live process (pid {pid}) is its {name}",
            launch.prefix
        ))
        .into());
    }
    let removed = uvs_bus::remove_run_files(&launch.prefix).unwrap_or(0);
    if removed > 0 {
        tracing::info!(removed, prefix = %launch.prefix, "removed files an earlier run left");
    }
    Ok(())
}

/// Checks what a launch can be refused for before anything starts: the prefix, the faults, and
/// the frames' shared memory.
pub fn check_launch(scenario: &Scenario, launch: &Launch) -> Result<(), PipelineError> {
    uvs_bus::check_prefix(&launch.prefix).map_err(|e| PipelineError::Usage(e.to_string()))?;
    for f in &launch.faults {
        f.check(scenario)?;
    }
    if launch.replay.is_some() {
        children::replay_exe(launch).map_err(|e| PipelineError::Usage(format!("--replay: {e}")))?;
    }
    if launch.record.is_some() {
        children::recorder_exe(launch)
            .map_err(|e| PipelineError::Usage(format!("--record: {e}")))?;
    }
    check_shared_memory(scenario)
}

/// Lock-step: the ticks the odometry may run ahead of the slowest recorder. The MCAP recorder
/// drains on a 2 ms clock and its view of a tick lags one pass; its frame queues hold 4 frames,
/// which a lead of 4 ticks overran (the run's first delayed frame was lost): 1 with it.
fn window(ports: &Ports) -> u64 {
    if ports.recorder.is_some() {
        1
    } else {
        RECORDER_WINDOW
    }
}

/// Refuses frames whose queues would not fit in /dev/shm (they would fail mid-start, or
/// crowd out every other process's shared memory).
fn check_shared_memory(scenario: &Scenario) -> Result<(), PipelineError> {
    let need = uvs_service::frame_memory_bytes(scenario);
    let Ok(fs) = nix::sys::statvfs::statvfs("/dev/shm") else {
        return Ok(());
    };
    // (Both are u64 on Linux/x86_64, narrower C types elsewhere.)
    #[allow(clippy::unnecessary_cast)]
    let free = (fs.blocks_available() as u64).saturating_mul(fs.fragment_size() as u64);
    // Half of what is free: the rest of the pipeline, and everyone else, need some too.
    if need > free / 2 {
        let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
        return Err(PipelineError::Usage(format!(
            "camera.width × camera.height = {} × {}: the frame queues need {:.1} GiB of shared memory, more than half of the {:.1} GiB free in /dev/shm (smaller frames, or a shorter pipeline.frame_queue_ms)",
            scenario.camera.width,
            scenario.camera.height,
            gib(need),
            gib(free)
        )));
    }
    Ok(())
}

/// How one run ended.
enum RunEnd {
    Complete,
    Interrupted,
    Failed(String),
    /// Lock-step: a service was restarted; the run starts again from tick 0.
    Replay,
}

impl RunEnd {
    /// The batch's status and reason, if it ends here.
    fn status(self) -> (BatchStatus, Option<String>) {
        match self {
            RunEnd::Complete => (BatchStatus::Complete, None),
            RunEnd::Interrupted => (
                BatchStatus::Interrupted,
                Some("interrupted (SIGINT or SIGTERM)".into()),
            ),
            RunEnd::Failed(why) => (BatchStatus::Failed, Some(why)),
            RunEnd::Replay => (
                BatchStatus::Failed,
                Some("a lock-step replay did not start".into()),
            ),
        }
    }
}

/// One attempt at one run of the batch.
#[derive(Clone, Copy)]
struct RunId {
    /// The run's index in the batch.
    index: u64,
    /// Its id on the bus (every attempt gets a new one, so nothing of an earlier one is taken
    /// for it).
    attempt: u64,
    method: Method,
    seed: u64,
}

struct Supervisor<'a> {
    scenario: &'a Scenario,
    launch: &'a Launch,
    faults: Faults,
    resume_files: Vec<PathBuf>,
    /// Across hosts: the newest measured offset of each other host's clock.
    clocks: std::collections::BTreeMap<String, uvs_msg::ClockOffset>,
}

impl<'a> Supervisor<'a> {
    fn new(scenario: &'a Scenario, launch: &'a Launch) -> Self {
        Self {
            scenario,
            launch,
            faults: Faults::new(launch.faults.clone()),
            resume_files: Vec::new(),
            clocks: Default::default(),
        }
    }

    fn supervise(&mut self, methods: &[Method]) -> Result<PipelineOutcome> {
        let scenario = self.scenario;
        let launch = self.launch;
        let realtime = scenario.realtime();
        let bus = Bus::open(&launch.prefix, "supervisor")?;
        bus.cleanup_dead_nodes();
        let qos = uvs_service::control_qos();
        let data = uvs_service::data_qos(scenario);
        let ports = Ports {
            control: bus.publisher::<Control>(topic::CONTROL, &qos)?,
            recorded: bus.publisher::<Recorded>(topic::RECORDED, &qos)?,
            ready: bus.subscriber::<Ready>(topic::READY, &qos)?,
            truth: bus.subscriber::<Truth>(topic::TRUTH, &data)?,
            features: bus.subscriber::<Features>(topic::FEATURES, &data)?,
            estimate: bus.subscriber::<EstimateMsg>(topic::ESTIMATE, &data)?,
            command: bus.subscriber::<CommandMsg>(topic::COMMAND, &data)?,
            clock: if launch.host.is_some() {
                Some(bus.subscriber::<uvs_msg::ClockOffset>(
                    topic::CLOCK_OFFSET,
                    &uvs_service::clock_qos(),
                )?)
            } else {
                None
            },
            recorder: if launch.record.is_some() && !realtime {
                Some(bus.subscriber::<Recorded>(
                    topic::RECORDER_PROGRESS,
                    &uvs_service::progress_qos(),
                )?)
            } else {
                None
            },
            odometry: if realtime {
                Some(bus.subscriber::<Odometry>(topic::ODOMETRY, &data)?)
            } else {
                None
            },
            journal: if realtime {
                Some(bus.subscriber::<EstimatorInput>(topic::ESTIMATOR_INPUT, &data)?)
            } else {
                None
            },
        };
        // Every service of the pipeline answers each START; only those of this host (and its
        // bridge, which is up once it reaches the other hosts' bridges) are started here.
        let specs = services(scenario);
        let local = local_services(scenario, launch.host.as_deref());
        let mut children = spawn(launch, &local)?;
        wait_ready(
            &ports.ready,
            &mut children,
            &local,
            u64::MAX,
            launch.ready_timeout,
        )??;
        // Stopped (SIGINT: they write their files) when this returns, however it returns.
        let _probe = match &launch.probe {
            Some(json) => {
                let probe = ObserverChild::probe(launch, json)?;
                wait_observer(&ports.ready, StageId::Probe, launch.ready_timeout);
                Some(probe)
            }
            None => None,
        };
        let _recorder = match &launch.record {
            Some(mcap) => {
                let recorder = ObserverChild::recorder(launch, mcap)?;
                wait_observer(&ports.ready, StageId::Recorder, launch.ready_timeout);
                Some(recorder)
            }
            None => None,
        };
        let camera = scenario.camera_model()?;
        let mut records = Vec::new();
        let mut outcome = BatchOutcome::complete();
        let mut cut_short = None;
        let mut run = 0u64;
        'batch: for &method in methods {
            for i in 0..scenario.run.seeds {
                let seed = scenario.run.seed + i;
                let index = records.len() as u64;
                // Lock-step, a restart starts the run again from tick 0; the attempt before
                // is kept, to check the ticks replayed against and to fall back on.
                let mut earlier: Option<RunState> = None;
                let (end, state) = loop {
                    let attempt = run;
                    run += 1;
                    let id = RunId {
                        index,
                        attempt,
                        method,
                        seed,
                    };
                    if let Some(end) = self.start_run(&ports, &mut children, &specs, id)? {
                        break (end, None);
                    }
                    let mut state = RunState::new(scenario, index, attempt, method, seed);
                    match self.record_run(&ports, &mut children, &mut state)? {
                        RunEnd::Replay => {
                            let failed = self.restart_for_replay(&ports, &mut children, &state)?;
                            if earlier.as_ref().is_none_or(|e| state.complete > e.complete) {
                                earlier = Some(state);
                            }
                            if let Some(end) = failed {
                                break (end, None);
                            }
                        }
                        end => break (end, Some(state)),
                    }
                };
                let (end, state) = self.settle(end, state, earlier, &camera)?;
                match (end, state) {
                    (RunEnd::Complete, Some(state)) => {
                        records.push(self.record(&state, &camera, true)?)
                    }
                    (end, state) => {
                        (outcome.status, outcome.reason) = end.status();
                        cut_short = state;
                        break 'batch;
                    }
                }
            }
        }
        // The services go first (an early end gives them 0.5 s to exit, then 0.5 s after a
        // SIGTERM, then SIGKILL: all gone within about a second); then what the last run
        // recorded is made into its record.
        let _ = ports.control.send(Control::exit(run));
        children.join(if cut_short.is_some() {
            Duration::from_millis(500)
        } else {
            Duration::from_secs(3)
        });
        if let Some(state) = cut_short {
            records.push(self.record(&state, &camera, false)?);
        }
        self.drain_clocks(&ports)?;
        outcome.clocks = self
            .clocks
            .values()
            .map(|c| uvs_report::ClockRecord {
                host: c.host(),
                offset_ms: c.offset_ns as f64 / 1e6,
                bound_ms: c.bound_ns as f64 / 1e6,
                exchanges: c.exchanges,
            })
            .collect();
        outcome.faults = std::mem::take(&mut self.faults.records);
        outcome.warnings = uvs_report::outcome::warnings(&records);
        outcome.fail_incomplete_starts(&records);
        Ok(PipelineOutcome { records, outcome })
    }

    /// Starts attempt `id` of a run: every service ready for it (one that exits meanwhile is
    /// restarted by its policy, and everyone is asked again), then `GO`. `Some`: the batch
    /// ends instead, so.
    fn start_run(
        &mut self,
        ports: &Ports,
        children: &mut Children,
        specs: &[ServiceSpec],
        id: RunId,
    ) -> Result<Option<RunEnd>> {
        let method = Method::ALL
            .iter()
            .position(|&m| m == id.method)
            .unwrap_or(0) as u32;
        let control = |command| Control {
            command,
            method,
            run: id.attempt,
            seed: id.seed,
        };
        loop {
            ports.control.send(control(CONTROL_START))?;
            // Across hosts a START may be lost before the link has carried one: ask again.
            let mut again = || -> Result<()> {
                ports.control.send(control(CONTROL_START))?;
                Ok(())
            };
            let ask = self
                .launch
                .host
                .is_some()
                .then_some((START_AGAIN, &mut again as &mut dyn FnMut() -> Result<()>));
            let ready = wait_ready_asking(
                &ports.ready,
                children,
                specs,
                id.attempt,
                self.launch.ready_timeout,
                ask,
            )?;
            match ready {
                Ok(()) => break,
                Err(NotReady::Exited(exit)) => {
                    match self
                        .faults
                        .on_exit(&exit, self.scenario, children, id.index, None)
                    {
                        Verdict::Restart => {
                            if let Err(end) = self.restart_waiting(ports, children, id.index)? {
                                return Ok(Some(end));
                            }
                        }
                        Verdict::Fatal(why) => return Ok(Some(RunEnd::Failed(why))),
                    }
                }
                Err(NotReady::Timeout(why)) => return Ok(Some(RunEnd::Failed(why))),
                Err(NotReady::Interrupted) => return Ok(Some(RunEnd::Interrupted)),
            }
        }
        if !self.scenario.realtime() {
            ports.recorded.send(Recorded {
                run: id.attempt,
                upto: NO_TICK,
                window: window(ports),
            })?;
        }
        ports.control.send(control(CONTROL_GO))?;
        Ok(None)
    }

    /// Restarts, afresh (no resume file), the services whose restart is due once their
    /// back-off has passed, and waits until each has said it is up (else it would miss the
    /// next `START`); one that exits again meanwhile is dealt with by its policy. Returns the
    /// fault records of those restarted, or how the batch ends instead (`run`: the run's
    /// index in the batch).
    fn restart_waiting(
        &mut self,
        ports: &Ports,
        children: &mut Children,
        run: u64,
    ) -> Result<Result<Vec<usize>, RunEnd>> {
        let mut restarted = Vec::new();
        while self.faults.restarts_waiting() {
            std::thread::sleep(Duration::from_millis(5));
            let mut specs = Vec::new();
            for (index, record) in self.faults.restarts_due() {
                children.restart(self.launch, index, None)?;
                specs.extend(children.spec(index).cloned());
                restarted.push(record);
            }
            if specs.is_empty() {
                continue;
            }
            let up = wait_ready(
                &ports.ready,
                children,
                &specs,
                u64::MAX,
                self.launch.ready_timeout,
            )?;
            match up {
                Ok(()) => {}
                Err(NotReady::Exited(exit)) => {
                    if let Verdict::Fatal(why) =
                        self.faults
                            .on_exit(&exit, self.scenario, children, run, None)
                    {
                        return Ok(Err(RunEnd::Failed(why)));
                    }
                }
                Err(NotReady::Timeout(why)) => return Ok(Err(RunEnd::Failed(why))),
                Err(NotReady::Interrupted) => return Ok(Err(RunEnd::Interrupted)),
            }
        }
        Ok(Ok(restarted))
    }

    /// Lock-step: restarts the services that exited during the attempt `state`, for the run
    /// to start again from tick 0 (its ticks are a function of the method and seed alone, so
    /// the replay gives the very run; the ticks recorded before the fault are checked against
    /// it, [`Self::check_replay`]).
    fn restart_for_replay(
        &mut self,
        ports: &Ports,
        children: &mut Children,
        state: &RunState,
    ) -> Result<Option<RunEnd>> {
        let newest = state.newest_tick();
        let restarted = match self.restart_waiting(ports, children, state.index)? {
            Ok(r) => r,
            Err(end) => return Ok(Some(end)),
        };
        for record in restarted {
            let f = &mut self.faults.records[record];
            f.restarted_at_tick = newest;
            f.rejoined_at_tick = Some(0);
            f.replayed_ticks = Some(state.complete as u64);
        }
        println!(
            "lock-step: run {} starts again from tick 0 ({} ticks recorded to replay)",
            state.index, state.complete
        );
        Ok(None)
    }

    /// The attempt that stands for a run and how it ended: the last one, checked against the
    /// one before a lock-step replay; if the last ended early, whichever got further.
    fn settle(
        &self,
        end: RunEnd,
        last: Option<RunState>,
        earlier: Option<RunState>,
        camera: &uvs_core::camera::Camera,
    ) -> Result<(RunEnd, Option<RunState>)> {
        Ok(match (end, last, earlier) {
            (RunEnd::Complete, Some(last), Some(earlier)) => {
                let end = self
                    .check_replay(&earlier, &last, camera)?
                    .map_or(RunEnd::Complete, RunEnd::Failed);
                (end, Some(last))
            }
            (end, Some(last), Some(earlier)) if earlier.complete > last.complete => {
                (end, Some(earlier))
            }
            (end, last, earlier) => (end, last.or(earlier)),
        })
    }

    /// Lock-step: the first tick at which a replayed run's record differs from the one the
    /// attempt before it recorded (none: the replay is the same run, to the bit).
    fn check_replay(
        &self,
        earlier: &RunState,
        replayed: &RunState,
        camera: &uvs_core::camera::Camera,
    ) -> Result<Option<String>> {
        let before = earlier.record(self.scenario, camera, false)?;
        let again = replayed.record(self.scenario, camera, true)?;
        Ok(before
            .rows
            .iter()
            .zip(&again.rows)
            .position(|(a, b)| a != b)
            .map(|k| {
                format!(
                    "run {}: its lock-step replay differs from the attempt before the restart at tick {k} (a stage is not deterministic)",
                    replayed.index
                )
            }))
    }

    /// Records one run until it is over, restarting the services that exit by their policy and
    /// injecting the faults that are due.
    fn record_run(
        &mut self,
        ports: &Ports,
        children: &mut Children,
        state: &mut RunState,
    ) -> Result<RunEnd> {
        let scenario = self.scenario;
        let realtime = scenario.realtime();
        let stall = uvs_service::millis(scenario.pipeline.stall_ms);
        let period = uvs_service::millis(scenario.pipeline.period_ms);
        // Real time: how long after the last tick its estimate and command may still come.
        let linger = (period * 20).clamp(Duration::from_millis(200), Duration::from_secs(2));
        // Lock-step: woken by every sample. Real time: nothing waits for the recorder, so it
        // wakes on a timer, every period (at least 2 ms, at most 50 ms: an exited service is
        // noticed, and restarted, within a tick or two), and drains its queues (which hold
        // ≥ 500 ms).
        let (listeners, interval) = if realtime {
            (
                vec![],
                period.clamp(Duration::from_millis(2), Duration::from_millis(50)),
            )
        } else {
            let mut listeners = vec![
                ports.truth.listener(),
                ports.features.listener(),
                ports.estimate.listener(),
                ports.command.listener(),
            ];
            listeners.extend(ports.recorder.as_ref().map(|r| r.listener()));
            (listeners, Duration::from_millis(100))
        };
        // Lock-step with `--record`: the newest tick of this run the MCAP recorder has whole.
        let mut recorder_upto = None::<u64>;
        let busy_wake = period.clamp(Duration::from_millis(1), Duration::from_millis(20));
        let mut end = None;
        let stopped = serve::<anyhow::Error>(&listeners, WaitMode::Block, interval, || {
            let progressed = state.drain(ports, realtime)?;
            let mut recorder_moved = false;
            if let Some(progress) = &ports.recorder {
                while let Some(p) = progress.receive()? {
                    if p.run == state.run && p.upto != NO_TICK {
                        recorder_moved |= recorder_upto != Some(p.upto);
                        recorder_upto = Some(p.upto);
                    }
                }
            }
            if (progressed || recorder_moved) && !realtime && state.complete > 0 {
                // Lock-step flow control: the odometry may run `window` ticks ahead of
                // this recorder, and of the MCAP recorder when the run is recorded.
                let own = state.complete as u64 - 1;
                let upto = match (&ports.recorder, recorder_upto) {
                    (None, _) => own,
                    (Some(_), Some(r)) => own.min(r),
                    (Some(_), None) => NO_TICK,
                };
                ports.recorded.send(Recorded {
                    run: state.run,
                    upto,
                    window: window(ports),
                })?;
            }
            self.drain_clocks(ports)?;
            let newest = state.newest_tick();
            self.faults.inject(children, state.index, newest);
            self.faults.continue_due(children, newest);
            for exit in children.exits() {
                // What it sent before it went is still in the queues.
                state.drain(ports, realtime)?;
                match self
                    .faults
                    .on_exit(&exit, scenario, children, state.index, newest)
                {
                    // Real time, it rejoins the run; lock-step, its tick's samples died with
                    // it, and the run starts again.
                    Verdict::Restart if !realtime => end = Some(RunEnd::Replay),
                    Verdict::Restart => {}
                    Verdict::Fatal(why) => {
                        end = Some(RunEnd::Failed(why));
                        return Ok(Flow::Stop);
                    }
                }
            }
            if end.is_some() {
                return Ok(Flow::Stop);
            }
            for (index, record) in self.faults.restarts_due() {
                let path = self.resume_file(children, index);
                let with_journal = children
                    .spec(index)
                    .is_some_and(|s| s.stage == StageId::Estimator);
                state.resume(scenario, with_journal).write(&path)?;
                children.restart(self.launch, index, Some(&path))?;
                self.faults.records[record].restarted_at_tick = state.newest_tick();
                self.faults.awaiting(index, record);
            }
            while let Some(r) = ports.ready.receive()? {
                if r.run == state.run
                    && let Some(index) = children.index_of_stage(r.stage, r.instance)
                {
                    self.faults
                        .rejoined(index, state.tick_at(scenario, r.ready_ns));
                }
            }
            if state.finished(realtime, linger) {
                end = Some(RunEnd::Complete);
                return Ok(Flow::Stop);
            }
            if state.last_progress.elapsed() > stall {
                // Lock-step: the first tick not complete; real time: the newest.
                let at = if realtime {
                    state.newest_tick().unwrap_or(0) as usize
                } else {
                    state.complete
                };
                end = Some(RunEnd::Failed(format!(
                    "run {} stalled at tick {at} for {stall:?} (pipeline.stall_ms): {}",
                    state.index,
                    state
                        .ticks
                        .get(at)
                        .map(|p| p.describe())
                        .unwrap_or_default()
                )));
                return Ok(Flow::Stop);
            }
            Ok(if self.faults.busy() {
                Flow::WakeIn(busy_wake)
            } else {
                Flow::Continue
            })
        })?;
        if stopped == uvs_bus::Stopped::Signal {
            return Ok(RunEnd::Interrupted);
        }
        Ok(end.unwrap_or(RunEnd::Complete))
    }

    /// The record of a run, and the recovery of each of its faults.
    fn record(
        &mut self,
        state: &RunState,
        camera: &uvs_core::camera::Camera,
        complete: bool,
    ) -> Result<RunRecord> {
        let record = state.record(self.scenario, camera, complete)?;
        for f in self
            .faults
            .records
            .iter_mut()
            .filter(|f| f.run == state.index)
        {
            // A service that never came back: nothing recovered.
            f.recovered_tick = f.back_tick().and_then(|back| {
                recovered_tick(&record.errors, f.tick, Some(back), &self.scenario.metrics)
            });
        }
        Ok(record)
    }

    /// Keeps the newest clock offset of each other host the bridge measured.
    fn drain_clocks(&mut self, ports: &Ports) -> Result<()> {
        if let Some(sub) = &ports.clock {
            while let Some(c) = sub.receive()? {
                self.clocks.insert(c.host(), c);
            }
        }
        Ok(())
    }

    /// Where the resume file of the service at `index` goes.
    fn resume_file(&mut self, children: &Children, index: usize) -> PathBuf {
        let name = children.spec(index).map_or("service", |s| s.name.as_str());
        let path = std::env::temp_dir().join(format!("uvs_{}.resume-{name}", self.launch.prefix));
        if !self.resume_files.contains(&path) {
            self.resume_files.push(path.clone());
        }
        path
    }
}

/// How a follower host's part of a run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FollowerEnd {
    /// The supervisor's host said `EXIT`.
    Exit,
    /// SIGINT or SIGTERM.
    Interrupted,
    /// A service here exited and may not restart (or the bridge went), with the reason.
    Failed(String),
}

/// The part of a pipeline that runs on another host than the supervisor's (`launch.host`):
/// starts the bridge and the services placed on this host, restarts them by their policy,
/// and ends when the supervisor's host says `EXIT` (which the bridge brings here), on
/// SIGINT/SIGTERM, or when a service may not restart. It records nothing: the supervisor's
/// host records the run from what crosses.
pub fn run_follower(scenario: &Scenario, launch: &Launch) -> Result<FollowerEnd> {
    let host = launch
        .host
        .clone()
        .ok_or_else(|| PipelineError::Usage("a follower needs its host".into()))?;
    claim_prefix(scenario, launch)?;
    let end = follow(scenario, launch, &host);
    let _ = uvs_bus::remove_run_files(&launch.prefix);
    end
}

fn follow(scenario: &Scenario, launch: &Launch, host: &str) -> Result<FollowerEnd> {
    let bus = Bus::open(&launch.prefix, "supervisor")?;
    bus.cleanup_dead_nodes();
    let qos = uvs_service::control_qos();
    let control = bus.subscriber::<Control>(topic::CONTROL, &qos)?;
    let ready = bus.subscriber::<Ready>(topic::READY, &qos)?;
    let local = local_services(scenario, Some(host));
    let mut children = spawn(launch, &local)?;
    match wait_ready(
        &ready,
        &mut children,
        &local,
        u64::MAX,
        launch.ready_timeout,
    )? {
        Ok(()) => {}
        Err(NotReady::Interrupted) => return Ok(FollowerEnd::Interrupted),
        Err(e) => return Ok(FollowerEnd::Failed(e.to_string())),
    }
    let main = scenario.host_of(uvs_config::SUPERVISOR).unwrap_or("?");
    println!(
        "host {host}: {} services up, following the supervisor on host {main}",
        local.len()
    );
    let mut faults = Faults::new(Vec::new());
    let mut end = None;
    let stopped = serve::<anyhow::Error>(
        &[control.listener()],
        WaitMode::Block,
        Duration::from_millis(50),
        || {
            while let Some(c) = control.receive()? {
                if c.command == uvs_msg::CONTROL_EXIT {
                    end = Some(FollowerEnd::Exit);
                    return Ok(Flow::Stop);
                }
            }
            while ready.receive()?.is_some() {}
            for exit in children.exits() {
                if exit.name == BRIDGE {
                    end = Some(FollowerEnd::Failed(format!(
                        "{} (the link to the other hosts is gone)",
                        exit.describe()
                    )));
                    return Ok(Flow::Stop);
                }
                if let Verdict::Fatal(why) = faults.on_exit(&exit, scenario, &children, 0, None) {
                    end = Some(FollowerEnd::Failed(why));
                    return Ok(Flow::Stop);
                }
            }
            for (index, _) in faults.restarts_due() {
                children.restart(launch, index, None)?;
            }
            Ok(Flow::Continue)
        },
    )?;
    children.join(Duration::from_secs(3));
    if stopped == uvs_bus::Stopped::Signal {
        return Ok(FollowerEnd::Interrupted);
    }
    Ok(end.unwrap_or(FollowerEnd::Exit))
}
