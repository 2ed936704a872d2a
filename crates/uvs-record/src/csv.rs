//! A topic of a recording as CSV: one row per sample, its stamps first, then its fields (floats
//! in their shortest exact decimal form, so a value reads back to the same bits).

use crate::{RecordError, Recording};
use std::io::Write;
use uvs_msg::{
    ClockOffset, CommandMsg, EstimateMsg, EstimatorInput, Features, Header, NO_FRAME, NO_TICK,
    Odometry, RobotTwist, SampleType, Truth,
};

const STAMPS: &str = "log_ns,publish_ns,seq,tick,frame_seq,capture_ns,tick_ns";

fn stamps(log_ns: u64, publish_ns: u64, h: &Header) -> String {
    let frame = if h.frame_seq == NO_FRAME {
        String::new()
    } else {
        h.frame_seq.to_string()
    };
    format!(
        "{log_ns},{publish_ns},{},{},{frame},{},{}",
        h.seq, h.tick, h.capture_ns, h.tick_ns
    )
}

fn join(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// Writes every sample of `topic` as CSV to `out`; returns the rows written.
pub fn export_csv(
    recording: &Recording,
    topic: &str,
    out: &mut impl Write,
) -> Result<u64, RecordError> {
    let sample = recording.channel(topic)?.sample.ok_or_else(|| {
        let c = recording.channel(topic).expect("looked up above");
        RecordError::WrongType {
            topic: topic.to_owned(),
            found: c.schema.clone(),
            wanted: "a uvs sample type".to_owned(),
        }
    })?;
    let io = |source| RecordError::Io {
        path: "<csv output>".into(),
        source,
    };
    let mut rows = 0u64;
    let mut line = |out: &mut dyn Write, s: String| -> Result<(), RecordError> {
        rows += 1;
        writeln!(out, "{s}").map_err(io)
    };
    macro_rules! table {
        ($t:ty, $head:expr, |$x:ident| $row:expr) => {{
            writeln!(out, "{STAMPS},run,{}", $head).map_err(io)?;
            for l in recording.samples::<$t>(topic)? {
                let $x = &l.sample;
                let row = $row;
                line(
                    out,
                    format!(
                        "{},{},{row}",
                        stamps(l.log_ns, l.publish_ns, &$x.header),
                        $x.run
                    ),
                )?;
            }
        }};
    }
    match sample {
        SampleType::Truth => table!(
            Truth,
            "robot_x,robot_y,heading,target_x,target_y,executed_x,executed_y,executed_tick,execution",
            |t| {
                let tick = if t.executed_tick == NO_TICK {
                    String::new()
                } else {
                    t.executed_tick.to_string()
                };
                let (execution, _, _) = t.executed();
                format!(
                    "{},{tick},{}",
                    join(&[
                        t.robot[0],
                        t.robot[1],
                        t.heading,
                        t.target[0],
                        t.target[1],
                        t.executed[0],
                        t.executed[1]
                    ]),
                    execution.name()
                )
            }
        ),
        SampleType::Odometry => table!(Odometry, "x,y", |o| join(&o.position)),
        SampleType::Features => table!(
            Features,
            "robot_u,robot_v,target_u,target_v,robot_found,target_found,bad_frames",
            |f| format!(
                "{},{},{},{}",
                join(&[f.robot[0], f.robot[1], f.target[0], f.target[1]]),
                f.robot_found,
                f.target_found,
                f.bad_frames
            )
        ),
        SampleType::Estimate => table!(
            EstimateMsg,
            "phase,explore_x,explore_y,j11,j12,j21,j22,base_j11,base_j12,base_j21,base_j22,robot_u,robot_v,target_u,target_v,target_du,target_dv",
            |e| {
                let mut v = Vec::with_capacity(16);
                v.extend_from_slice(&e.explore);
                v.extend_from_slice(&e.jacobian);
                v.extend_from_slice(&e.base_jacobian);
                v.extend_from_slice(&e.robot);
                v.extend_from_slice(&e.target);
                v.extend_from_slice(&e.target_motion);
                format!("{},{}", e.phase, join(&v))
            }
        ),
        SampleType::Command => table!(CommandMsg, "dp_x,dp_y", |c| join(&c.dp)),
        SampleType::RobotTwist => table!(RobotTwist, "linear_x,linear_y,angular_z,stop", |t| {
            format!(
                "{},{}",
                join(&[t.linear[0], t.linear[1], t.angular]),
                t.stop
            )
        }),
        SampleType::EstimatorInput => table!(
            EstimatorInput,
            "position_x,position_y,frames,has_true_j",
            |e| format!("{},{},{}", join(&e.position), e.frame_count, e.has_true_j)
        ),
        SampleType::ClockOffset => {
            writeln!(out, "log_ns,host,offset_ns,bound_ns,exchanges,measured_ns").map_err(io)?;
            for l in recording.samples::<ClockOffset>(topic)? {
                let c = &l.sample;
                line(
                    out,
                    format!(
                        "{},{},{},{},{},{}",
                        l.log_ns,
                        c.host(),
                        c.offset_ns,
                        c.bound_ns,
                        c.exchanges,
                        c.measured_ns
                    ),
                )?;
            }
        }
        SampleType::Frame => {
            writeln!(
                out,
                "{STAMPS},run,width,height,stride,format,valid,pixels_kept"
            )
            .map_err(io)?;
            let mut rows_out = Vec::new();
            recording.frames(topic, |f| {
                let h = &f.header;
                rows_out.push(format!(
                    "{},{},{},{},{},{},{},{}",
                    stamps(f.log_ns, f.publish_ns, &h.header),
                    h.run,
                    h.width,
                    h.height,
                    h.stride,
                    h.format,
                    h.valid,
                    f.pixels.is_some() as u8
                ));
                Ok(())
            })?;
            for r in rows_out {
                line(out, r)?;
            }
        }
    }
    Ok(rows)
}
