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

/// Runs one `uvs mcap` subcommand, printing to standard output.
pub fn run(c: McapCommand) -> Result<(), RecordError> {
    match c {
        McapCommand::Info { file, json } => {
            let r = Recording::open(&file)?;
            let i = info(&r);
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&i).expect("the info serialises")
                );
                return Ok(());
            }
            println!("{}", one_line(&r));
            println!(
                "{:<26} {:<38} {:>6} {:>9} {:>6} {:>8} {:>7}",
                "topic", "schema", "layout", "messages", "gaps", "restarts", "pixels"
            );
            let opt = |v: Option<u64>| v.map_or("-".to_owned(), |v| v.to_string());
            for c in &i.channels {
                println!(
                    "{:<26} {:<38} {:>6} {:>9} {:>6} {:>8} {:>7}",
                    c.topic,
                    c.schema,
                    c.layout.map_or("-".to_owned(), |v| v.to_string()),
                    c.messages,
                    opt(c.gaps),
                    opt(c.restarts),
                    opt(c.pixels_kept)
                );
            }
            for (k, v) in &i.notes {
                match v.lines().count() {
                    0 | 1 => println!("{k}: {v}"),
                    n => println!("{k}: {n} lines (in --json)"),
                }
            }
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
                    export_csv(&r, &topic, &mut w)?;
                }
            }
            Ok(())
        }
    }
}
