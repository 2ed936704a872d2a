//! The service host of the latency stage (binary `uvs-latency`, or `uvs service latency`): the
//! network camera's delay on the camera → features edge.
//!
//! * Lock-step: republishes the input of tick k − h as the output of tick k ("no frame yet" for
//!   the first h ticks).
//! * Real time: releases each input `pipeline.latency.delay_ms` after its capture time (changed
//!   from a tick on by `pipeline.latency.changes`), with the configured jitter and drops
//!   (seeded by the run), waking exactly when the next one is due.
//!
//! Frames wait in shared memory, borrowed from the camera's publisher; republishing copies each
//! frame once into this stage's own loaned slice (iceoryx2 cannot forward a sample of one service
//! into another). The `oracle` method's camera is undelayed.

use crate::{Admission, DelayLine, TimedDelay, TimedDelayLine};
use anyhow::Result;
use uvs_bus::{FramePublisher, FrameSample, Publisher};
use uvs_config::{FeatureSource, Link};
use uvs_msg::{Features, FrameHeader, Header, StageId, Stamped, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, ServiceArgs, UsageError, Wake, start, start_instance};

/// The delay of one run, lock-step or timed.
enum Line<T> {
    /// Each sample with the time it arrived.
    Ticks(DelayLine<(u64, T)>),
    /// Each sample with the time it arrived.
    Timed(Box<TimedDelayLine<(u64, T)>>),
}

impl<T> Line<T> {
    fn wake(&self, now: u64) -> Flow {
        match self {
            Line::Timed(l) => wake_when_due(l, now),
            Line::Ticks(_) => Flow::Continue,
        }
    }
}

/// Wake when the line's next sample is due.
fn wake_when_due<T>(line: &TimedDelayLine<T>, now: u64) -> Flow {
    line.due_in(now).map_or(Flow::Continue, Flow::WakeIn)
}

/// A real-time delay's changes as (first tick, delay ns).
fn timed_changes(s: &uvs_config::Scenario, l: &uvs_config::LatencySection) -> Vec<(u64, u64)> {
    s.latency_changes(l)
        .into_iter()
        .map(|(tick, ms)| (tick, crate::ms_to_ns(ms)))
        .collect()
}

/// Republishes one frame (or "no frame yet") as the output of tick `tick`.
fn send_frame(
    out: &FramePublisher,
    frame: Option<&FrameSample>,
    mut header: FrameHeader,
    tick: u64,
    recv_ns: u64,
) -> Result<()> {
    header.header.tick = tick;
    let mut loan = match frame {
        Some(f) => {
            let copy_start = monotonic_ns();
            let loan = out.loan_copy(f.payload())?;
            tracing::debug!(
                bytes = f.payload().len(),
                loan_and_copy_ns = monotonic_ns() - copy_start,
                "frame forwarded"
            );
            loan
        }
        None => out.loan(0)?,
    };
    header
        .header
        .push_hop(StageId::Latency, recv_ns, monotonic_ns());
    *loan.user_header_mut() = header;
    out.send(loan)?;
    Ok(())
}

fn send_features(
    out: &Publisher<Features>,
    mut f: Features,
    tick: u64,
    recv_ns: u64,
) -> Result<()> {
    f.header.tick = tick;
    f.header.push_hop(StageId::Latency, recv_ns, monotonic_ns());
    out.send(f)?;
    Ok(())
}

/// A latency stage on a link (real time only): holds each sample of the link's topic back by
/// the link's delay from when its producer published it, with its jitter and drops, drawn from
/// the run's seed mixed with the link's code (so links lose different samples).
fn run_link<T>(args: &ServiceArgs, link: Link) -> Result<()>
where
    T: Stamped + std::fmt::Debug + Copy + uvs_msg::ZeroCopySend + 'static,
{
    let name = format!("latency-{}", link.name());
    let svc = start_instance(args, StageId::Latency, link.code(), &name)?;
    let s = &svc.scenario;
    let Some(l) = s.pipeline.links.get(&link).cloned() else {
        return Err(UsageError(format!(
            "--link {}: the config has no pipeline.links.{}",
            link.name(),
            link.name()
        ))
        .into());
    };
    let delay = TimedDelay::from(&l);
    let changes = timed_changes(s, &l);
    let qos = uvs_service::data_qos(s);
    let (from, to) = uvs_service::link_topics(link);
    let input = svc.bus.subscriber::<T>(from, &qos)?;
    let output = svc.bus.publisher::<T>(to, &qos)?;
    let capacity = s.samples_in_flight() + 1;
    let mut current: Option<(u64, TimedDelayLine<(u64, T)>)> = None;
    svc.serve(&[input.listener()], |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run, seed, .. } = *event {
                let seed = seed ^ (u64::from(link.code()) << 48);
                let line = TimedDelayLine::with_changes(delay, changes.clone(), seed, capacity);
                current = Some((run, line));
            }
            return Ok(Flow::Continue);
        }
        let Some((run, line)) = current.as_mut() else {
            while input.receive()?.is_some() {}
            return Ok(Flow::Continue);
        };
        while let Some(x) = input.receive()? {
            let recv_ns = monotonic_ns();
            if x.run() != *run {
                continue;
            }
            let h = x.header();
            // The link's delay runs from when the producer published the sample.
            let born = h.hops().last().map_or(recv_ns, |hop| hop.publish_ns);
            if line.push((recv_ns, x), h.tick, born) == Admission::Dropped {
                tracing::debug!(tick = h.tick, link = link.name(), "sample dropped");
            }
        }
        let now = monotonic_ns();
        while let Some((recv_ns, mut x)) = line.pop_due(now) {
            x.header_mut()
                .push_hop(StageId::Latency, recv_ns, monotonic_ns());
            output.send(x)?;
        }
        Ok(wake_when_due(line, monotonic_ns()))
    })
}

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives: the camera
/// edge's, or with `--link` one on that link.
pub fn run(args: &ServiceArgs) -> Result<()> {
    if let Some(name) = &args.link {
        let link: Link = name
            .parse()
            .map_err(|e| UsageError(format!("--link {e}")))?;
        return match link {
            Link::Features => run_link::<Features>(args, link),
            Link::Odometry => run_link::<uvs_msg::Odometry>(args, link),
            Link::Estimate => run_link::<uvs_msg::EstimateMsg>(args, link),
            Link::Command => run_link::<uvs_msg::CommandMsg>(args, link),
        };
    }
    let svc = start(args, StageId::Latency, "latency")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let image = s.run.features == FeatureSource::Image;
    let frame_len = s.frame_geometry().byte_len()?;
    let (feat_in, feat_out) = if image {
        (None, None)
    } else {
        (
            Some(svc.bus.subscriber::<Features>(topic::OBSERVED, &qos)?),
            Some(
                svc.bus
                    .publisher::<Features>(topic::OBSERVED_DELAYED, &qos)?,
            ),
        )
    };
    let (frame_in, frame_out) = if image {
        (
            Some(
                svc.bus
                    .frame_subscriber(topic::FRAME, &uvs_service::frame_qos(s))?,
            ),
            Some(svc.bus.frame_publisher(
                topic::FRAME_DELAYED,
                frame_len,
                &uvs_service::frame_qos(s),
            )?),
        )
    } else {
        (None, None)
    };
    let timed = TimedDelay::from(&s.pipeline.latency);
    let timed_changes = timed_changes(s, &s.pipeline.latency);
    let in_flight = s.frames_in_flight() + 1;
    let mut run = None;
    let mut features_line: Line<Features> = Line::Ticks(DelayLine::new(0));
    let mut frames_line: Line<FrameSample> = Line::Ticks(DelayLine::new(0));
    let mut listeners = Vec::new();
    listeners.extend(feat_in.as_ref().map(|x| x.listener()));
    listeners.extend(frame_in.as_ref().map(|x| x.listener()));
    svc.serve(&listeners, |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start {
                run: r,
                method,
                seed,
            } = *event
            {
                if s.realtime() {
                    let (delay, changes) = if method.sees_undelayed_frames() {
                        (TimedDelay::NONE, Vec::new())
                    } else {
                        (timed, timed_changes.clone())
                    };
                    features_line = Line::Timed(Box::new(TimedDelayLine::with_changes(
                        delay,
                        changes.clone(),
                        seed,
                        in_flight,
                    )));
                    frames_line = Line::Timed(Box::new(TimedDelayLine::with_changes(
                        delay, changes, seed, in_flight,
                    )));
                } else {
                    let (h, changes) = if method.sees_undelayed_frames() {
                        (0, Vec::new())
                    } else {
                        (s.delay(), s.delay_changes())
                    };
                    features_line = Line::Ticks(DelayLine::with_changes(h, changes.clone()));
                    frames_line = Line::Ticks(DelayLine::with_changes(h, changes));
                }
                run = Some(r);
            }
            return Ok(Flow::Continue);
        }
        if let (Some(input), Some(output)) = (&feat_in, &feat_out) {
            while let Some(f) = input.receive()? {
                let recv_ns = monotonic_ns();
                if Some(f.run) != run {
                    continue;
                }
                let k = f.header.tick;
                match &mut features_line {
                    Line::Ticks(line) => {
                        // The hop spans the wait: from the sample's arrival to its release.
                        let (arrived, out) = line.push((recv_ns, f)).unwrap_or_else(|| {
                            (recv_ns, Features::from_frame(Header::new(k), f.run, None))
                        });
                        send_features(output, out, k, arrived)?;
                    }
                    Line::Timed(line) => {
                        let (k, at) = (f.header.tick, f.header.capture_ns);
                        if line.push((recv_ns, f), k, at) == Admission::Dropped {
                            tracing::debug!(seq = k, "features dropped");
                        }
                    }
                }
            }
            if let Line::Timed(line) = &mut features_line {
                while let Some((recv_ns, f)) = line.pop_due(monotonic_ns()) {
                    send_features(output, f, f.header.tick, recv_ns)?;
                }
            }
        }
        if let (Some(input), Some(output)) = (&frame_in, &frame_out) {
            // Frames due go out before the next is taken in, and no more are taken than the
            // line may hold (the rest wait in the queue, which drops its oldest when full): the
            // frames borrowed never exceed what the topic allows, however late this stage runs.
            let release = |line: &mut Line<FrameSample>| -> Result<()> {
                if let Line::Timed(line) = line {
                    while let Some((recv_ns, old)) = line.pop_due(monotonic_ns()) {
                        // The hop spans the wait: from the frame's arrival to its release.
                        let oh = *old.user_header();
                        send_frame(output, Some(&old), oh, oh.header.tick, recv_ns)?;
                    }
                }
                Ok(())
            };
            loop {
                release(&mut frames_line)?;
                if let Line::Timed(line) = &frames_line
                    && line.len() >= in_flight
                {
                    break;
                }
                let Some(frame) = input.receive()? else { break };
                let recv_ns = monotonic_ns();
                let h = *frame.user_header();
                if Some(h.run) != run {
                    continue;
                }
                let k = h.header.tick;
                match &mut frames_line {
                    Line::Ticks(line) => match line.push((recv_ns, frame)) {
                        Some((arrived, old)) => {
                            let oh = *old.user_header();
                            send_frame(output, Some(&old), oh, k, arrived)?;
                        }
                        None => {
                            let empty = FrameHeader {
                                header: Header::new(k),
                                run: h.run,
                                valid: 0,
                                ..Default::default()
                            };
                            send_frame(output, None, empty, k, recv_ns)?;
                        }
                    },
                    Line::Timed(line) => {
                        if line.push((recv_ns, frame), k, h.header.capture_ns) == Admission::Dropped
                        {
                            tracing::debug!(seq = k, "frame dropped");
                        }
                    }
                }
            }
        }
        let now = monotonic_ns();
        Ok(match (&features_line, &frames_line) {
            (Line::Timed(_), _) if feat_in.is_some() => features_line.wake(now),
            (_, Line::Timed(_)) if frame_in.is_some() => frames_line.wake(now),
            _ => Flow::Continue,
        })
    })
}
