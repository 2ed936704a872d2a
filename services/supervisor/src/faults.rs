//! Faults and restarts: the faults `uvs run --fault` injects (a signal to a service when the
//! first run reaches a tick; a SIGSTOP is followed by SIGCONT after its time), what is done
//! when a service exits (restarted by its policy after a back-off, or the end of the run), and
//! the record of every fault for `summary.json`.

use crate::children::{Children, Exit};
use crate::launch::{FaultKind, FaultSpec};
use nix::sys::signal::Signal;
use std::os::unix::process::ExitStatusExt;
use std::time::{Duration, Instant};
use uvs_config::Scenario;
use uvs_report::FaultRecord;

/// The longest back-off between restarts of one service.
pub const MAX_BACKOFF: Duration = Duration::from_secs(2);

/// The faults of a batch: those still to inject, the signals and restarts due, and the record.
pub(crate) struct Faults {
    pending: Vec<FaultSpec>,
    /// SIGCONT due: (when, service index, index of its record).
    conts: Vec<(Instant, usize, usize)>,
    /// Restarts due: (when, service index, index of its record).
    restarts: Vec<(Instant, usize, usize)>,
    /// Restarted services not yet ready for the run: (service index, index of its record).
    rejoining: Vec<(usize, usize)>,
    /// Every fault so far, in order.
    pub(crate) records: Vec<FaultRecord>,
}

/// What to do about a service that exited.
pub(crate) enum Verdict {
    /// It restarts after its back-off.
    Restart,
    /// The run ends (`failed`) for this reason.
    Fatal(String),
}

impl Faults {
    /// The faults to inject in the batch's first run.
    pub(crate) fn new(pending: Vec<FaultSpec>) -> Self {
        Self {
            pending,
            conts: Vec::new(),
            restarts: Vec::new(),
            rejoining: Vec::new(),
            records: Vec::new(),
        }
    }

    /// Injects the pending faults of run `run` (its index in the batch) whose tick the robot's
    /// clock has reached.
    pub(crate) fn inject(&mut self, children: &Children, run: u64, newest: Option<u64>) {
        let Some(now_tick) = newest else { return };
        if run != 0 {
            return;
        }
        let (due, later): (Vec<FaultSpec>, Vec<FaultSpec>) = std::mem::take(&mut self.pending)
            .into_iter()
            .partition(|f| f.tick <= now_tick);
        self.pending = later;
        for f in due {
            let Some(index) = children.index_of(&f.service) else {
                continue;
            };
            let signal = match f.kind {
                FaultKind::Kill => Signal::SIGKILL,
                FaultKind::Term => Signal::SIGTERM,
                FaultKind::Stop(d) => {
                    self.conts
                        .push((Instant::now() + d, index, self.records.len()));
                    Signal::SIGSTOP
                }
            };
            let sent = children.signal(index, signal);
            println!(
                "fault: {} {} at tick {now_tick}{}",
                f.kind,
                f.service,
                if sent { "" } else { " (it was not running)" }
            );
            self.records.push(FaultRecord {
                service: f.service.clone(),
                run,
                tick: now_tick,
                kind: f.kind.to_string(),
                exit: None,
                restarted_at_tick: None,
                rejoined_at_tick: None,
                continued_at_tick: None,
                replayed_ticks: None,
                recovered_tick: None,
            });
        }
    }

    /// Sends the SIGCONTs that are due (`newest`: the robot's clock now).
    pub(crate) fn continue_due(&mut self, children: &Children, newest: Option<u64>) {
        let now = Instant::now();
        let records = &mut self.records;
        self.conts.retain(|&(at, index, record)| {
            if at > now {
                return true;
            }
            children.signal(index, Signal::SIGCONT);
            records[record].continued_at_tick = newest;
            false
        });
    }

    /// A service exited during run `run`: restart it by its policy (real time, it rejoins the
    /// run; lock-step, the run starts again), or end the run.
    pub(crate) fn on_exit(
        &mut self,
        exit: &Exit,
        scenario: &Scenario,
        children: &Children,
        run: u64,
        newest: Option<u64>,
    ) -> Verdict {
        let how = crate::children::describe_status(&exit.status);
        // An injected kill or term is that fault's exit; anything else is a fault of its own.
        let record = match self.records.iter().rposition(|r| {
            r.service == exit.name && r.exit.is_none() && (r.kind == "kill" || r.kind == "term")
        }) {
            Some(i) => i,
            None => {
                self.records.push(FaultRecord {
                    service: exit.name.clone(),
                    run,
                    tick: newest.unwrap_or(0),
                    kind: "exit".into(),
                    exit: None,
                    restarted_at_tick: None,
                    rejoined_at_tick: None,
                    continued_at_tick: None,
                    replayed_ticks: None,
                    recovered_tick: None,
                });
                self.records.len() - 1
            }
        };
        self.records[record].exit = Some(how.clone());
        let p = &scenario.pipeline;
        let policy = p.restart_policy(&exit.name);
        let success = exit.status.success();
        let restarts = children.restarts(exit.index);
        let fatal = |why: &str| Verdict::Fatal(format!("{} ({why})", exit.describe()));
        if !policy.restarts(success) {
            return fatal(&format!(
                "pipeline.restart = \"{policy}\" for {}",
                exit.name
            ));
        }
        if restarts >= p.max_restarts {
            return fatal(&format!(
                "it was restarted pipeline.max_restarts = {} times",
                p.max_restarts
            ));
        }
        // The first restart at once; then restart_backoff_ms, doubling.
        let backoff = match restarts {
            0 => Duration::ZERO,
            n => uvs_service::millis(p.restart_backoff_ms)
                .saturating_mul(1 << (n - 1).min(16))
                .min(MAX_BACKOFF),
        };
        tracing::warn!(
            service = %exit.name,
            status = %how,
            signal = exit.status.signal().unwrap_or(0),
            backoff_ms = backoff.as_millis() as u64,
            "service exited; restarting"
        );
        self.restarts
            .push((Instant::now() + backoff, exit.index, record));
        Verdict::Restart
    }

    /// The restarts that are due: (service index, index of its record).
    pub(crate) fn restarts_due(&mut self) -> Vec<(usize, usize)> {
        let now = Instant::now();
        let mut due = Vec::new();
        self.restarts.retain(|&(at, index, record)| {
            if at <= now {
                due.push((index, record));
                false
            } else {
                true
            }
        });
        due
    }

    /// Restarts still waiting for their back-off.
    pub(crate) fn restarts_waiting(&self) -> bool {
        !self.restarts.is_empty()
    }

    /// A restarted service (its record `record`) is waiting to say it is ready.
    pub(crate) fn awaiting(&mut self, index: usize, record: usize) {
        self.rejoining.push((index, record));
    }

    /// The service at `index` said it was ready for the run at tick `newest`.
    pub(crate) fn rejoined(&mut self, index: usize, newest: Option<u64>) {
        let records = &mut self.records;
        self.rejoining.retain(|&(i, record)| {
            if i != index {
                return true;
            }
            records[record].rejoined_at_tick = newest;
            false
        });
    }

    /// Is a fault, a SIGCONT or a restart still to come (the recorder then wakes each period)?
    pub(crate) fn busy(&self) -> bool {
        !self.pending.is_empty()
            || !self.conts.is_empty()
            || !self.restarts.is_empty()
            || !self.rejoining.is_empty()
    }
}
