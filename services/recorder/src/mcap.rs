//! `uvs mcap info FILE` and `uvs mcap export FILE --topic T`: what a recording holds.

use clap::Subcommand;
use serde::Serialize;
use std::path::PathBuf;
use uvs_record::{RecordError, Recording, export_csv};

/// `uvs mcap`'s subcommands.
#[derive(Subcommand)]
pub enum McapCommand {
    /// Channels, message counts, time span and the recorder's gaps.
    Info {
        /// The MCAP file.
        file: PathBuf,
        /// Print JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// One topic as CSV (stamps first, then the sample's fields).
    Export {
        /// The MCAP file.
        file: PathBuf,
        /// The topic (e.g. uvs/estimate).
        #[arg(long)]
        topic: String,
        /// Write here (default: standard output).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// One channel in `uvs mcap info --json`.
#[derive(Serialize)]
struct ChannelRow {
    topic: String,
    schema: String,
    layout: Option<u32>,
    messages: u64,
    gaps: Option<u64>,
    restarts: Option<u64>,
    pixels_kept: Option<u64>,
}

/// `uvs mcap info --json`.
#[derive(Serialize)]
struct Info {
    file: PathBuf,
    bytes: usize,
    span_s: f64,
    messages: u64,
    gaps: u64,
    channels: Vec<ChannelRow>,
    notes: std::collections::BTreeMap<String, String>,
}

fn info(r: &Recording) -> Info {
    let written = r.written_summary();
    let counts = |topic: &str| written.and_then(|w| w.topics.get(topic));
    let channels: Vec<ChannelRow> = r
        .channels()
        .iter()
        .map(|c| ChannelRow {
            topic: c.topic.clone(),
            schema: c.schema.clone(),
            layout: c.version,
            messages: c.messages,
            gaps: counts(&c.topic).map(|t| t.gaps),
            restarts: counts(&c.topic).map(|t| t.restarts),
            pixels_kept: counts(&c.topic).and_then(|t| t.pixels_kept),
        })
        .collect();
    Info {
        file: r.path().to_owned(),
        bytes: r.len(),
        span_s: r
            .span_ns()
            .map_or(0.0, |(a, b)| b.saturating_sub(a) as f64 / 1e9),
        messages: channels.iter().map(|c| c.messages).sum(),
        gaps: channels.iter().filter_map(|c| c.gaps).sum(),
        channels,
        notes: written.map(|w| w.notes.clone()).unwrap_or_default(),
    }
}

/// A recording in one line: size, span, channels, messages, gaps.
pub fn one_line(r: &Recording) -> String {
    let i = info(r);
    format!(
        "{}: {:.1} MB, {:.2} s, {} channels, {} messages, {} gaps",
        i.file.display(),
        i.bytes as f64 / 1e6,
        i.span_s,
        i.channels.len(),
        i.messages,
        i.gaps
    )
}

/// `uvs mcap info`'s table.
fn table(r: &Recording, i: &Info) -> String {
    use std::fmt::Write;
    let mut s = one_line(r) + "\n";
    let row = |s: &mut String, cells: [&str; 7]| {
        let _ = writeln!(
            s,
            "{:<26} {:<38} {:>6} {:>9} {:>6} {:>8} {:>7}",
            cells[0], cells[1], cells[2], cells[3], cells[4], cells[5], cells[6]
        );
    };
    row(
        &mut s,
        [
            "topic", "schema", "layout", "messages", "gaps", "restarts", "pixels",
        ],
    );
    let opt = |v: Option<u64>| v.map_or("-".to_owned(), |v| v.to_string());
    for c in &i.channels {
        row(
            &mut s,
            [
                &c.topic,
                &c.schema,
                &opt(c.layout.map(u64::from)),
                &c.messages.to_string(),
                &opt(c.gaps),
                &opt(c.restarts),
                &opt(c.pixels_kept),
            ],
        );
    }
    for (k, v) in &i.notes {
        let _ = match v.lines().count() {
            0 | 1 => writeln!(s, "{k}: {v}"),
            n => writeln!(s, "{k}: {n} lines (in --json)"),
        };
    }
    s
}

/// Runs one `uvs mcap` subcommand, printing to standard output.
pub fn run(c: McapCommand) -> Result<(), RecordError> {
    match c {
        McapCommand::Info { file, json } => {
            let r = Recording::open(&file)?;
            let i = info(&r);
            let text = if json {
                serde_json::to_string_pretty(&i).expect("the info serialises") + "\n"
            } else {
                table(&r, &i)
            };
            // A reader that went away (`| head`) is no failure.
            use std::io::Write;
            let _ = std::io::stdout().lock().write_all(text.as_bytes());
            Ok(())
        }
        McapCommand::Export { file, topic, out } => {
            let r = Recording::open(&file)?;
            match out {
                Some(path) => {
                    let io = |source| RecordError::Io {
                        path: path.clone(),
                        source,
                    };
                    let f = std::fs::File::create(&path).map_err(io)?;
                    let mut w = std::io::BufWriter::new(f);
                    let rows = export_csv(&r, &topic, &mut w)?;
                    use std::io::Write;
                    w.flush().map_err(io)?;
                    eprintln!("{rows} rows of {topic} written to {}", path.display());
                }
                None => {
                    let stdout = std::io::stdout();
                    let mut w = std::io::BufWriter::new(stdout.lock());
                    match export_csv(&r, &topic, &mut w) {
                        // A reader that went away (`| head`) is no failure.
                        Err(RecordError::Io { source, .. })
                            if source.kind() == std::io::ErrorKind::BrokenPipe => {}
                        other => {
                            other?;
                        }
                    }
                }
            }
            Ok(())
        }
    }
}
