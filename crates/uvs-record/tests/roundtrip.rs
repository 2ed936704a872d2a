//! A recording written and read back: every sample bit for bit, the gaps where numbers were
//! skipped, and each kind of bad file refused with its own error, never a panic.

use proptest::prelude::*;
use std::io::Cursor;
use std::path::Path;
use uvs_msg::{
    CommandMsg, FrameHeader, Header, Odometry, SampleType, StageId, Truth, pixel_format,
};
use uvs_record::{
    Compression, GAPS_TOPIC, RecordError, RecordWriter, Recording, WriteOptions, export_csv,
};

fn header(tick: u64, seq: u64) -> Header {
    let mut h = Header::new(tick);
    h.seq = seq;
    h.tick_ns = 1_000_000 + tick * 20_000_000;
    h.push_hop(StageId::Odometry, h.tick_ns, h.tick_ns + 5_000);
    h
}

fn odometry(tick: u64, seq: u64) -> Odometry {
    Odometry {
        header: header(tick, seq),
        run: 2,
        position: [tick as f64 * 15.0 + 0.1, -(tick as f64) / 3.0],
    }
}

/// A file of odometry ticks 0..n with the numbers in `skip` never seen, commands on every tick
/// and one 4×2 mono frame every tick, pixels kept on even ticks.
fn recording(n: u64, skip: &[u64], compression: Compression) -> Vec<u8> {
    recording_with(n, skip, compression, true)
}

/// [`recording`], with or without CRC32s.
fn recording_with(n: u64, skip: &[u64], compression: Compression, checksums: bool) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let options = WriteOptions {
        compression,
        chunk_size: 1024,
        checksums,
        ..WriteOptions::default()
    };
    let mut w = RecordWriter::new(&mut out, Path::new("<memory>"), &options).unwrap();
    w.note("prefix", "test");
    for k in 0..n {
        let log = 10_000_000 + k * 20_000_000;
        if !skip.contains(&k) {
            w.write("uvs/odometry", log, &odometry(k, k)).unwrap();
        }
        let c = CommandMsg {
            header: header(k, k),
            run: 2,
            dp: [1.0 / (k as f64 + 1.0), 0.5],
        };
        w.write("uvs/command", log + 1, &c).unwrap();
        let f = FrameHeader {
            header: header(k, k),
            run: 2,
            width: 4,
            height: 2,
            stride: 4,
            format: pixel_format::MONO8,
            valid: 1,
            reserved: 0,
        };
        let pixels: Vec<u8> = (0..8).map(|i| (i + k) as u8).collect();
        w.write_frame(
            "uvs/frame",
            log + 2,
            &f,
            (k % 2 == 0).then_some(&pixels[..]),
        )
        .unwrap();
    }
    let summary = w.finish().unwrap();
    assert_eq!(summary.topics["uvs/odometry"].gaps, skip.len() as u64);
    out.into_inner()
}

#[test]
fn samples_read_back_bit_for_bit_with_their_gaps() {
    for compression in [Compression::Zstd, Compression::None] {
        let bytes = recording(50, &[7, 8, 30], compression);
        let r = Recording::from_bytes(Path::new("a.mcap"), bytes).unwrap();
        let odo = r.samples::<Odometry>("uvs/odometry").unwrap();
        let want: Vec<Odometry> = (0..50)
            .filter(|k| ![7, 8, 30].contains(k))
            .map(|k| odometry(k, k))
            .collect();
        assert_eq!(odo.iter().map(|l| l.sample).collect::<Vec<_>>(), want);
        // Log times as written, publish times the newest hop's.
        assert_eq!(odo[0].log_ns, 10_000_000);
        assert_eq!(odo[0].publish_ns, 1_000_000 + 5_000);
        assert!(odo.windows(2).all(|w| w[0].log_ns < w[1].log_ns));
        let gaps = r.gaps().unwrap();
        assert_eq!(gaps.len(), 2, "{gaps:?}");
        assert_eq!((gaps[0].1.first_missed, gaps[0].1.missed), (7, 2));
        assert_eq!((gaps[1].1.first_missed, gaps[1].1.missed), (30, 1));
        assert_eq!(gaps[0].1.topic, "uvs/odometry");
        let written = r.written_summary().unwrap();
        assert_eq!(written.topics["uvs/odometry"].messages, 47);
        assert_eq!(written.topics["uvs/odometry"].gaps, 3);
        assert_eq!(written.topics["uvs/frame"].pixels_kept, Some(25));
        assert_eq!(written.notes["prefix"], "test");
        let channel = r.channel("uvs/odometry").unwrap();
        assert_eq!(channel.sample, Some(SampleType::Odometry));
        assert_eq!(channel.messages, 47);
        assert_eq!(r.channel(GAPS_TOPIC).unwrap().messages, 2);
        let mut frames = Vec::new();
        r.frames("uvs/frame", |f| {
            frames.push((f.header.header.tick, f.pixels.map(<[u8]>::to_vec)));
            Ok(())
        })
        .unwrap();
        assert_eq!(frames.len(), 50);
        assert_eq!(frames[4], (4, Some((4..12).collect())));
        assert_eq!(frames[5], (5, None));
    }
}

#[test]
fn a_recording_without_crcs_reads_the_same_and_a_damaged_chunk_is_caught_only_with_them() {
    for compression in [Compression::Zstd, Compression::None] {
        let with = Recording::from_bytes(Path::new("a.mcap"), recording(20, &[3], compression))
            .unwrap()
            .samples::<Odometry>("uvs/odometry")
            .unwrap();
        let bytes = recording_with(20, &[3], compression, false);
        let without = Recording::from_bytes(Path::new("b.mcap"), bytes)
            .unwrap()
            .samples::<Odometry>("uvs/odometry")
            .unwrap();
        assert_eq!(with.len(), 19);
        assert!(with.iter().zip(&without).all(|(a, b)| a.sample == b.sample));
    }
    // One bit of a command's payload changed in an uncompressed chunk: its CRC refuses it.
    let damage = |mut bytes: Vec<u8>| {
        let dp = (1.0f64 / 6.0).to_le_bytes();
        let at = bytes
            .windows(8)
            .position(|w| w == dp)
            .expect("tick 5's command");
        bytes[at] ^= 1;
        bytes
    };
    let checked = damage(recording(20, &[], Compression::None));
    let read = Recording::from_bytes(Path::new("c.mcap"), checked)
        .and_then(|r| r.samples::<CommandMsg>("uvs/command"));
    assert!(read.is_err(), "a damaged chunk read back: {read:?}");
    let unchecked = damage(recording_with(20, &[], Compression::None, false));
    let commands = Recording::from_bytes(Path::new("d.mcap"), unchecked)
        .unwrap()
        .samples::<CommandMsg>("uvs/command")
        .unwrap();
    assert_ne!(commands[5].sample.dp[0], 1.0 / 6.0);
}

#[test]
fn view_messages_are_json_channels_under_their_schemas() {
    use uvs_record::view::{Errors, ImageAnnotations, Time, ViewSchema, topic};
    let mut out = Cursor::new(Vec::new());
    let mut w =
        RecordWriter::new(&mut out, Path::new("<memory>"), &WriteOptions::default()).unwrap();
    for k in 0..3u64 {
        let e = Errors {
            timestamp: Time::from_ns(k * 20_000_000),
            run: 0,
            tick: k,
            workspace_err_mm: 1.0 / (k as f64 + 3.0),
            image_err_px: f64::NAN,
            jacobian_rel_err: 0.5,
        };
        w.write_view(topic::ERRORS, 100 + k, 50 + k, &e).unwrap();
    }
    // A topic keeps its schema.
    let e = w
        .write_view(topic::ERRORS, 200, 200, &ImageAnnotations::default())
        .unwrap_err();
    assert!(matches!(e, RecordError::WrongType { .. }), "{e}");
    let summary = w.finish().unwrap();
    assert_eq!(summary.topics[topic::ERRORS].messages, 3);
    let r = Recording::from_bytes(Path::new("<memory>"), out.into_inner()).unwrap();
    let c = r.channel(topic::ERRORS).unwrap();
    assert_eq!((c.sample, c.messages), (None, 3));
    assert_eq!(c.schema, "uvs.view.Errors (jsonschema)");
    assert_eq!(c.message_encoding, "json");
    let mut seen = Vec::new();
    r.for_each_message(topic::ERRORS, |_, m| {
        let v: serde_json::Value = serde_json::from_slice(m.data).unwrap();
        seen.push((
            m.log_ns,
            m.publish_ns,
            v["tick"].as_u64(),
            v["workspace_err_mm"].as_f64(),
        ));
        assert!(v["image_err_px"].is_null());
        Ok(())
    })
    .unwrap();
    assert_eq!(seen[2], (102, 52, Some(2), Some(1.0 / 5.0)));
    assert!(c.schema.starts_with(ViewSchema::Errors.name()));
}

#[test]
fn a_recorder_attached_from_the_start_counts_the_first_numbers_it_missed() {
    let mut out = Cursor::new(Vec::new());
    let options = WriteOptions {
        from_start: true,
        ..WriteOptions::default()
    };
    let mut w = RecordWriter::new(&mut out, Path::new("<memory>"), &options).unwrap();
    for k in 3..6 {
        w.write("uvs/odometry", k, &odometry(k, k)).unwrap();
    }
    assert_eq!(w.finish().unwrap().topics["uvs/odometry"].gaps, 3);
    let r = Recording::from_bytes(Path::new("<memory>"), out.into_inner()).unwrap();
    let gaps = r.gaps().unwrap();
    assert_eq!(gaps.len(), 1);
    assert_eq!((gaps[0].1.first_missed, gaps[0].1.missed), (0, 3));
}

#[test]
fn zstd_makes_a_compressible_recording_smaller() {
    let raw = recording(400, &[], Compression::None).len();
    let zstd = recording(400, &[], Compression::Zstd).len();
    assert!(zstd * 2 < raw, "zstd {zstd} bytes, raw {raw}");
}

#[test]
fn a_topic_exports_as_csv_that_reads_back_to_the_same_bits() {
    let r =
        Recording::from_bytes(Path::new("a.mcap"), recording(20, &[3], Compression::Zstd)).unwrap();
    let mut out = Vec::new();
    let rows = export_csv(&r, "uvs/command", &mut out).unwrap();
    assert_eq!(rows, 20);
    let text = String::from_utf8(out).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(head.last(), Some(&"dp_y"));
    let dp_x = head.iter().position(|h| *h == "dp_x").unwrap();
    for (k, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells.len(), head.len());
        let x: f64 = cells[dp_x].parse().unwrap();
        assert_eq!(x.to_bits(), (1.0 / (k as f64 + 1.0)).to_bits());
    }
    let mut frames = Vec::new();
    assert_eq!(export_csv(&r, "uvs/frame", &mut frames).unwrap(), 20);
}

#[test]
fn bad_files_and_topics_are_each_refused_by_name() {
    let good = recording(10, &[], Compression::Zstd);
    let p = Path::new("x.mcap");
    let not = Recording::from_bytes(p, b"tick,robot_x\n0,1.5\n".to_vec()).unwrap_err();
    assert!(matches!(not, RecordError::NotMcap { .. }), "{not}");
    assert!(not.to_string().contains("not an MCAP file"));
    let cut = Recording::from_bytes(p, good[..good.len() / 2].to_vec()).unwrap_err();
    assert!(matches!(cut, RecordError::Truncated { .. }), "{cut}");
    assert!(cut.is_bad_input());
    let r = Recording::from_bytes(p, good).unwrap();
    let e = r.samples::<Truth>("uvs/truth").unwrap_err();
    assert!(
        e.to_string().contains("uvs/truth is not in the recording"),
        "{e}"
    );
    assert!(e.to_string().contains("uvs/odometry"), "{e}");
    let e = r.samples::<Truth>("uvs/odometry").unwrap_err();
    assert!(matches!(e, RecordError::WrongType { .. }), "{e}");
}

/// A file whose `uvs/odometry` channel says layout `version`.
fn with_layout(version: u32) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .profile(uvs_record::PROFILE)
        .create(&mut out)
        .unwrap();
    let doc = format!(r#"{{"type":"uvs::Odometry","version":{version},"encoding":"future"}}"#);
    let schema = w
        .add_schema("uvs::Odometry", uvs_record::SCHEMA_ENCODING, doc.as_bytes())
        .unwrap();
    let meta = [(uvs_record::LAYOUT_KEY.to_owned(), version.to_string())].into();
    let ch = w
        .add_channel(schema, "uvs/odometry", uvs_record::MESSAGE_ENCODING, &meta)
        .unwrap();
    let header = mcap::records::MessageHeader {
        channel_id: ch,
        sequence: 0,
        log_time: 1,
        publish_time: 1,
    };
    w.write_to_known_channel(&header, &[0u8; 7]).unwrap();
    w.finish().unwrap();
    drop(w);
    out.into_inner()
}

/// `tests/bad-input/recordings/newer-layout.mcap` is [`with_layout`] one version past this
/// build's (made again with `UVS_WRITE_FIXTURES=1` after a layout change).
#[test]
fn the_newer_layout_fixture_is_one_version_past_this_build() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/bad-input/recordings/newer-layout.mcap");
    let want = with_layout(SampleType::Odometry.version() + 1);
    if std::env::var_os("UVS_WRITE_FIXTURES").is_some() {
        std::fs::write(&path, &want).unwrap();
    }
    let have = std::fs::read(&path).unwrap();
    assert!(
        have == want,
        "{} is stale: run this test with UVS_WRITE_FIXTURES=1",
        path.display()
    );
}

#[test]
fn another_layout_version_is_refused_naming_both_versions() {
    let p = Path::new("old.mcap");
    let reads = SampleType::Odometry.version();
    let newer = Recording::from_bytes(p, with_layout(reads + 1)).unwrap_err();
    let msg = newer.to_string();
    assert!(matches!(newer, RecordError::NewerLayout { .. }), "{msg}");
    assert!(
        msg.contains(&format!("version {}", reads + 1))
            && msg.contains(&format!("reads version {reads}")),
        "{msg}"
    );
    let older = Recording::from_bytes(p, with_layout(0)).unwrap_err();
    assert!(matches!(older, RecordError::OlderLayout { .. }), "{older}");
    // The same version reads (its one message is then short, and refused as a sample).
    let same = Recording::from_bytes(p, with_layout(reads)).unwrap();
    let e = same.samples::<Odometry>("uvs/odometry").unwrap_err();
    assert!(matches!(e, RecordError::Sample { index: 0, .. }), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Random bytes, with or without MCAP's magic in front, never panic the reader.
    #[test]
    fn random_bytes_are_refused_without_a_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..4096),
        magic in any::<bool>(),
    ) {
        let mut b = if magic { mcap::MAGIC.to_vec() } else { Vec::new() };
        b.extend_from_slice(&bytes);
        if magic { b.extend_from_slice(mcap::MAGIC); }
        if let Ok(r) = Recording::from_bytes(Path::new("r.mcap"), b) {
            for c in r.channels().to_vec() {
                let _ = r.for_each_message(&c.topic, |_, _| Ok(()));
            }
        }
    }

    /// A good file cut anywhere, or with one byte changed, reads or is refused; never panics.
    #[test]
    fn a_damaged_recording_never_panics_the_reader(
        cut in 0.0f64..1.0,
        flip in 0usize..100_000,
        xor in 1u8..=255,
        zstd in any::<bool>(),
    ) {
        let compression = if zstd { Compression::Zstd } else { Compression::None };
        let good = recording(30, &[4], compression);
        let at = (cut * good.len() as f64) as usize;
        prop_assert!(Recording::from_bytes(Path::new("c.mcap"), good[..at].to_vec()).is_err());
        let mut bad = good.clone();
        let i = flip % bad.len();
        bad[i] ^= xor;
        if let Ok(r) = Recording::from_bytes(Path::new("f.mcap"), bad) {
            let _ = r.samples::<Odometry>("uvs/odometry");
            let _ = r.frames("uvs/frame", |_| Ok(()));
            let _ = r.gaps();
        }
    }
}
