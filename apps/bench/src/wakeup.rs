//! `uvs bench wakeup`: how late this machine wakes a sleeping thread (what cyclictest
//! measures), one thread pinned to each core, with nothing else of uvs running. It is the floor
//! under every hop of a blocking pipeline, whose stages are sleeping threads woken by their
//! inputs or clocks: a machine that wakes a thread 3 ms late now and then puts those 3 ms into
//! the pipeline's tail, whatever the pipeline does.
//!
//! Each thread sleeps to absolute deadlines `interval` apart and records how late it woke; a
//! wake-up later than a whole interval skips the deadlines it missed (one sample per wake-up).
//! Measured twice per core: with the kernel's default timer slack (what a service's timed
//! sleep gets; 50 µs for normal threads) and with the slack at 1 ns.

use anyhow::Result;
use serde::Serialize;
use std::time::{Duration, Instant};
use uvs_probe::{Latency, Quantiles};

/// One core's figures under one timer slack.
#[derive(Debug, Clone, Serialize)]
pub struct CoreRow {
    /// The core the thread was pinned to.
    pub cpu: usize,
    /// Timer slack, ns (`None`: the kernel's default for the thread).
    pub slack_ns: Option<u64>,
    /// How late the thread woke, µs.
    pub late: Quantiles,
    /// Wake-ups more than 200 µs late.
    pub over_200us: u64,
    /// Wake-ups more than 1 ms late.
    pub over_1ms: u64,
}

/// What `uvs bench wakeup` reports.
#[derive(Debug, Clone, Serialize)]
pub struct WakeupReport {
    /// Between deadlines, µs.
    pub interval_us: f64,
    /// Per core and slack, s.
    pub duration_s: f64,
    /// Every core's rows, the default slack first.
    pub cores: Vec<CoreRow>,
}

/// Sleeps to deadlines `interval` apart for `duration` on `cpu`, recording how late it woke.
fn measure(cpu: usize, slack_ns: Option<u64>, interval: Duration, duration: Duration) -> CoreRow {
    let pinned = uvs_service::pin_to(&[cpu]).is_ok();
    if let Some(ns) = slack_ns {
        let _ = nix::sys::prctl::set_timerslack(ns as _);
    }
    let mut late = Latency::new();
    let (mut over_200us, mut over_1ms) = (0, 0);
    let start = Instant::now() + interval;
    let end = start + duration;
    let mut deadline = start;
    while deadline < end {
        if let Some(d) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let woke = Instant::now();
        let ns = woke.duration_since(deadline).as_nanos() as u64;
        late.record(ns);
        over_200us += u64::from(ns > 200_000);
        over_1ms += u64::from(ns > 1_000_000);
        while deadline <= woke {
            deadline += interval;
        }
    }
    CoreRow {
        cpu: if pinned { cpu } else { usize::MAX },
        slack_ns,
        late: late.quantiles(),
        over_200us,
        over_1ms,
    }
}

/// Measures every core at once (one thread each), first with the default timer slack, then
/// with 1 ns.
pub fn run(interval: Duration, duration: Duration) -> Result<WakeupReport> {
    let mut cores = uvs_service::allowed_cpus();
    if cores.is_empty() {
        cores.push(0);
    }
    let mut rows = Vec::new();
    for slack in [None, Some(1)] {
        let threads: Vec<_> = cores
            .iter()
            .map(|&cpu| std::thread::spawn(move || measure(cpu, slack, interval, duration)))
            .collect();
        for t in threads {
            rows.push(
                t.join()
                    .map_err(|_| anyhow::anyhow!("a wakeup thread panicked"))?,
            );
        }
    }
    Ok(WakeupReport {
        interval_us: interval.as_secs_f64() * 1e6,
        duration_s: duration.as_secs_f64(),
        cores: rows,
    })
}

impl WakeupReport {
    /// The table `uvs bench wakeup` prints.
    pub fn table(&self) -> String {
        let mut out = format!(
            "wake-up lateness of a sleeping thread, every {:.0} µs for {:.0} s per core and slack, µs\n",
            self.interval_us, self.duration_s
        );
        out += &format!(
            "{:<6}{:<10}{:>8}{:>9}{:>9}{:>9}{:>9}{:>10}{:>9}{:>8}\n",
            "core", "slack", "count", "p50", "p90", "p99", "p99.9", "max", ">200µs", ">1ms"
        );
        for r in &self.cores {
            let cpu = if r.cpu == usize::MAX {
                "any".to_owned()
            } else {
                r.cpu.to_string()
            };
            let slack = r
                .slack_ns
                .map_or("default".to_owned(), |ns| format!("{ns} ns"));
            let q = &r.late;
            out += &format!(
                "{cpu:<6}{slack:<10}{:>8}{:>9.1}{:>9.1}{:>9.1}{:>9.1}{:>10.1}{:>9}{:>8}\n",
                q.count,
                q.p50_us,
                q.p90_us,
                q.p99_us,
                q.p999_us,
                q.max_us,
                r.over_200us,
                r.over_1ms
            );
        }
        out
    }
}
