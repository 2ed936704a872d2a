//! Recording runs into MCAP (`uvs run --record`, `uvs record`) and reading them back (`uvs mcap`):
//! a lock-step recording holds every sample of every topic the probe sees, equal to what
//! steps.csv says of them; an independent reader (Python's `mcap`) agrees with ours; bad files
//! and topics are refused in one line with status 2. Behaviour only: no wall-time limits.

mod common;

use common::{CONFIG, REALTIME, tmp, uvs};
use std::path::Path;
use std::process::Command;
use uvs_msg::{CommandMsg, EstimateMsg, Truth};
use uvs_record::Recording;

fn ok(o: &std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

/// `uvs run CONFIG ARGS --record DIR/run.mcap --probe --out DIR`: the recording and the probe's
/// report.
fn recorded_run(
    name: &str,
    config: &str,
    args: &[&str],
) -> (std::path::PathBuf, serde_json::Value) {
    let out = tmp(name);
    let mcap = out.with_extension("mcap");
    let prefix = format!("{name}{}", std::process::id());
    let mut all = vec!["run", config];
    all.extend_from_slice(args);
    all.extend_from_slice(&[
        "--record",
        mcap.to_str().expect("utf-8"),
        "--probe",
        "--prefix",
        &prefix,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    let stdout = ok(&uvs(&all));
    assert!(stdout.contains("started record"), "{stdout}");
    assert!(stdout.contains("recorded: "), "{stdout}");
    let probe =
        serde_json::from_str(&std::fs::read_to_string(out.join("probe.json")).expect("probe"))
            .expect("JSON");
    (out, probe)
}

/// The probe's sample and gap counts, by topic.
fn probed(probe: &serde_json::Value) -> Vec<(String, u64, u64)> {
    probe["topics"]
        .as_array()
        .expect("topics")
        .iter()
        .map(|t| {
            (
                t["topic"].as_str().expect("topic").to_owned(),
                t["samples"].as_u64().expect("samples"),
                t["gaps"].as_u64().expect("gaps"),
            )
        })
        .collect()
}

/// The cells of `column` of a CSV file.
fn column(csv: &str, name: &str) -> Vec<String> {
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().expect("header").split(',').collect();
    let i = head.iter().position(|h| *h == name).expect(name);
    lines
        .map(|l| l.split(',').nth(i).expect("cell").to_owned())
        .collect()
}

#[test]
fn a_lock_step_run_is_recorded_whole_and_equal_to_its_steps_csv() {
    let (out, probe) = recorded_run("rec-ls", CONFIG, &["--seeds", "2", "--method", "paper"]);
    let r = Recording::open(&out.with_extension("mcap")).expect("the recording reads");
    let written = r.written_summary().expect("uvs wrote it").clone();
    let topics = probed(&probe);
    assert!(topics.len() >= 7, "{topics:?}");
    for (topic, samples, gaps) in &topics {
        assert_eq!(*gaps, 0, "the probe lost none in lock-step: {topic}");
        let c = r.channel(topic).expect("every probed topic is recorded");
        assert_eq!(c.messages, *samples, "{topic}");
        assert_eq!(written.topics[topic].gaps, 0, "{topic}");
    }
    // What the recording says of each tick is what steps.csv says, to the bit.
    let steps = std::fs::read_to_string(out.join("steps.csv")).expect("steps.csv");
    let truth = r.samples::<Truth>("uvs/truth").expect("truth");
    let estimate = r.samples::<EstimateMsg>("uvs/estimate").expect("estimate");
    let command = r.samples::<CommandMsg>("uvs/command").expect("command");
    assert_eq!(truth.len(), 200);
    let s = |v: f64| v.to_string();
    assert_eq!(
        column(&steps, "robot_x"),
        truth
            .iter()
            .map(|t| s(t.sample.robot[0]))
            .collect::<Vec<_>>()
    );
    assert_eq!(
        column(&steps, "j12"),
        estimate
            .iter()
            .map(|e| s(e.sample.jacobian[1]))
            .collect::<Vec<_>>()
    );
    assert_eq!(
        column(&steps, "cmd_y"),
        command
            .iter()
            .map(|c| s(c.sample.dp[1]))
            .collect::<Vec<_>>()
    );
    // `uvs mcap info` and `export` read the same file.
    let mcap = out.with_extension("mcap");
    let info = ok(&uvs(&[
        "mcap",
        "info",
        mcap.to_str().expect("utf-8"),
        "--json",
    ]));
    let info: serde_json::Value = serde_json::from_str(&info).expect("info JSON");
    assert_eq!(info["gaps"], 0, "{info}");
    let csv = ok(&uvs(&[
        "mcap",
        "export",
        mcap.to_str().expect("utf-8"),
        "--topic",
        "uvs/command",
    ]));
    assert_eq!(column(&csv, "dp_y"), column(&steps, "cmd_y"));
    view_agrees_with_steps_csv(&r, &steps);
    // Re-estimated with its own method, open loop, the run's estimates come back to the bit,
    // so its Jacobian errors are steps.csv's; another method's differ.
    let (report, csv) = reestimate(&mcap, "paper,smith", &out.join("re"));
    let paper = rows_of(&csv, "paper");
    assert_eq!(paper.len(), 200);
    for name in ["j11", "j22", "jacobian_rel_err"] {
        assert_eq!(cells(&csv, &paper, name), column(&steps, name), "{name}");
    }
    assert_eq!(
        cells(&csv, &paper, "pred_robot_u"),
        column(&steps, "pred_robot_u")
    );
    let smith = rows_of(&csv, "smith");
    assert_ne!(cells(&csv, &smith, "j11"), column(&steps, "j11"));
    assert_eq!(report["runs"], 2);
    ranked(&report, 2);
    // Replayed into a pipeline (the recorded odometry and camera in place of those services),
    // the run comes back to the bit: the same steps.csv.
    let replay = out.join("replay");
    ok(&uvs(&[
        "replay",
        mcap.to_str().expect("utf-8"),
        "--out",
        replay.to_str().expect("utf-8"),
    ]));
    let replayed = std::fs::read_to_string(replay.join("steps.csv")).expect("steps.csv");
    assert!(
        replayed == steps,
        "a lock-step replay gives the recorded run's steps.csv"
    );
    // With another method, what the in-process open-loop runner (reestimate) gives, to the
    // bit: the robot moves as recorded, the estimates are smith's.
    let other = out.join("replay-smith");
    ok(&uvs(&[
        "replay",
        mcap.to_str().expect("utf-8"),
        "--method",
        "smith",
        "--out",
        other.to_str().expect("utf-8"),
    ]));
    let replayed = std::fs::read_to_string(other.join("steps.csv")).expect("steps.csv");
    assert_eq!(column(&replayed, "robot_x"), column(&steps, "robot_x"));
    assert_ne!(column(&replayed, "cmd_x"), column(&steps, "cmd_x"));
    for name in [
        "j11",
        "j21",
        "pred_robot_u",
        "pred_target_v",
        "jacobian_rel_err",
    ] {
        assert_eq!(column(&replayed, name), cells(&csv, &smith, name), "{name}");
    }
}

/// `uvs reestimate FILE --method METHODS --out DIR`: its report and its per-step CSV.
fn reestimate(mcap: &Path, methods: &str, dir: &Path) -> (serde_json::Value, String) {
    let stdout = ok(&uvs(&[
        "reestimate",
        mcap.to_str().expect("utf-8"),
        "--method",
        methods,
        "--out",
        dir.to_str().expect("utf-8"),
    ]));
    assert!(stdout.contains("rank"), "{stdout}");
    let report = serde_json::from_str(
        &std::fs::read_to_string(dir.join("reestimate.json")).expect("reestimate.json"),
    )
    .expect("JSON");
    let svg = std::fs::read_to_string(dir.join("prediction.svg")).expect("prediction.svg");
    assert!(svg.contains("<svg"), "an SVG");
    let csv = std::fs::read_to_string(dir.join("reestimate.csv")).expect("reestimate.csv");
    (report, csv)
}

/// The lines of a reestimate.csv of one method.
fn rows_of<'a>(csv: &'a str, method: &str) -> Vec<&'a str> {
    csv.lines()
        .skip(1)
        .filter(|l| l.split(',').next() == Some(method))
        .collect()
}

/// The cells of `name` in `rows` of a CSV with `csv`'s header.
fn cells(csv: &str, rows: &[&str], name: &str) -> Vec<String> {
    let head: Vec<&str> = csv.lines().next().expect("header").split(',').collect();
    let i = head.iter().position(|h| *h == name).expect(name);
    rows.iter()
        .map(|l| l.split(',').nth(i).expect("cell").to_owned())
        .collect()
}

/// The methods of a reestimate report are ranked 1..n by prediction error, each scored on
/// some predictions.
fn ranked(report: &serde_json::Value, n: usize) {
    let methods = report["methods"].as_array().expect("methods");
    assert_eq!(methods.len(), n, "{report}");
    let rms: Vec<f64> = methods
        .iter()
        .map(|m| m["prediction_rms_px"].as_f64().expect("a finite RMS"))
        .collect();
    assert!(rms.windows(2).all(|w| w[0] <= w[1]), "best first: {rms:?}");
    for (i, m) in methods.iter().enumerate() {
        assert_eq!(m["rank"], i + 1, "{m}");
        assert!(m["predictions"].as_u64() > Some(50), "{m}");
    }
}

/// The JSON messages of a view channel.
fn view_messages(r: &Recording, topic: &str) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    r.for_each_message(topic, |_, m| {
        out.push(serde_json::from_slice(m.data).expect("JSON"));
        Ok(())
    })
    .expect(topic);
    out
}

/// The view channels say what steps.csv says: each tick's errors to the bit, and each frame's
/// predicted, observed and true positions those of its tick (observed: of the tick its frame
/// was delivered at, 2 ticks later).
fn view_agrees_with_steps_csv(r: &Recording, steps: &str) {
    let mut lines = steps.lines();
    let head: Vec<&str> = lines.next().expect("header").split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let cell = |row: &[&str], name: &str| {
        row[head.iter().position(|h| *h == name).expect(name)].to_owned()
    };
    let seeds: Vec<String> = rows
        .iter()
        .map(|r| cell(r, "seed"))
        .fold(Vec::new(), |mut v, s| {
            if !v.contains(&s) {
                v.push(s);
            }
            v
        });
    let row_of = |run: u64, tick: u64| {
        rows.iter()
            .find(|r| cell(r, "seed") == seeds[run as usize] && cell(r, "step") == tick.to_string())
    };
    let num = |v: &serde_json::Value| v.as_f64().map_or(String::new(), |v| v.to_string());
    let errors = view_messages(r, "view/errors");
    assert_eq!(errors.len(), rows.len());
    for name in ["image_err_px", "workspace_err_mm", "jacobian_rel_err"] {
        let view: Vec<String> = errors.iter().map(|e| num(&e[name])).collect();
        assert_eq!(view, column(steps, name), "{name}");
    }
    let predictions = view_messages(r, "view/prediction");
    assert_eq!(
        predictions.len(),
        rows.len(),
        "one per frame: the direct camera's, every tick"
    );
    let mut observed = 0;
    for p in &predictions {
        let (run, tick) = (p["run"].as_u64().unwrap(), p["tick"].as_u64().unwrap());
        let row = row_of(run, tick).unwrap_or_else(|| panic!("no row for {p}"));
        let at = |key: &str, axis: &str| num(&p[key][axis]);
        assert_eq!(at("predicted_robot", "x"), cell(row, "pred_robot_u"), "{p}");
        assert_eq!(
            at("predicted_target", "y"),
            cell(row, "pred_target_v"),
            "{p}"
        );
        assert_eq!(at("true_robot", "x"), cell(row, "robot_u"), "{p}");
        assert_eq!(at("true_target", "y"), cell(row, "target_v"), "{p}");
        if let Some(later) = row_of(run, tick + 2) {
            assert_eq!(at("observed_robot", "y"), cell(later, "obs_robot_v"), "{p}");
            observed += usize::from(p["observed_robot"].is_object());
        }
    }
    // All but the 2 last frames of each run are delivered, and seen.
    assert_eq!(observed, rows.len() - 2 * seeds.len());
}

/// The Python interpreter with the `mcap` package (scripts/test installs it), if any.
fn python_with_mcap() -> Option<String> {
    let python = std::env::var("UVS_PYTHON").unwrap_or_else(|_| "python3".into());
    let found = Command::new(&python)
        .args(["-c", "import mcap.reader"])
        .output()
        .is_ok_and(|o| o.status.success());
    found.then_some(python)
}

#[test]
fn an_independent_reader_finds_every_channel_of_a_real_time_recording() {
    let Some(python) = python_with_mcap() else {
        println!(
            "SKIPPED: no Python with the mcap package (scripts/test installs it into target/python)"
        );
        return;
    };
    // Rendered frames, so that the view has the camera's images to check.
    let (out, probe) = recorded_run(
        "rec-rt",
        REALTIME,
        &[
            "--seeds",
            "1",
            "--method",
            "paper",
            "--set",
            "run.features=\"image\"",
        ],
    );
    let mcap = out.with_extension("mcap");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/python/read_mcap.py");
    let schemas = std::env::var("UVS_FOXGLOVE_SCHEMAS").ok();
    let o = Command::new(&python)
        .arg(&script)
        .arg(&mcap)
        .args(&schemas)
        .output()
        .expect("python runs");
    let report: serde_json::Value = serde_json::from_str(&ok(&o)).expect("the reader's JSON");
    assert_eq!(report["profile"], "uvs", "{report}");
    assert_eq!(report["log_times_monotonic"], true, "{report}");
    let gaps: std::collections::BTreeMap<String, u64> =
        serde_json::from_value(report["gaps"].clone()).expect("gaps");
    for (topic, samples, probe_gaps) in probed(&probe) {
        let channel = &report["channels"][&topic];
        assert!(channel.is_object(), "{topic} missing: {report}");
        assert_eq!(channel["schema"], channel["schema_doc_type"], "{topic}");
        let messages = channel["messages"].as_u64().expect("messages");
        if channel["schema"] != "uvs::FrameHeader" {
            assert_eq!(
                channel["sizes"].as_array().map(Vec::len),
                Some(1),
                "{topic}: {channel}"
            );
        }
        let lost = gaps.get(&topic).copied().unwrap_or(0);
        // Both taps count the publisher's numbers from the first they saw: what one missed
        // the other may have seen, but numbers seen plus numbers missed are the same.
        assert_eq!(
            messages + lost,
            samples + probe_gaps,
            "{topic}: recorded {messages} + {lost} missed, probed {samples} + {probe_gaps}"
        );
        assert!(messages > 0, "{topic}");
    }
    let Some(schemas) = schemas else {
        println!(
            "SKIPPED (the Foxglove schema checks): no UVS_FOXGLOVE_SCHEMAS (scripts/test fetches Foxglove's published schemas with npm)"
        );
        return;
    };
    // What Foxglove shows: every view channel, each message valid under its schema (Foxglove's
    // own, as published: the reader compares the file's copy with the registry's).
    for (topic, schema) in [
        ("view/camera", "foxglove.CompressedImage"),
        ("view/annotations", "foxglove.ImageAnnotations"),
        ("view/robot_path", "foxglove.PosesInFrame"),
        ("view/target_path", "foxglove.PosesInFrame"),
        ("view/errors", "uvs.view.Errors"),
        ("view/prediction", "uvs.view.Prediction"),
    ] {
        let c = &report["channels"][topic];
        assert_eq!(c["schema"], schema, "{topic} ({schemas}): {c}");
        assert_eq!(c["invalid"], serde_json::Value::Null, "{topic}: {c}");
        assert_eq!(c["valid"], c["messages"], "{topic}: {c}");
        assert_eq!(
            c["published"],
            schema.starts_with("foxglove."),
            "{topic}: {c}"
        );
        assert!(c["messages"].as_u64() > Some(0), "{topic}: {c}");
    }
    // One drawing per frame shown (every 5th: 20 of 100), one prediction per frame.
    let count = |t: &str| report["channels"][t]["messages"].as_u64();
    assert_eq!(count("view/camera"), count("view/annotations"));
    assert_eq!(count("view/prediction"), count("uvs/frame"));
    assert_eq!(
        count("view/camera"),
        count("uvs/frame").map(|n| n.div_ceil(5))
    );
    reestimated_real_time_run(&mcap, &out);
}

/// A real-time run of `paper`, re-estimated: the methods ranked by prediction error, and
/// `paper` itself giving back the recorded estimates to the bit (what its estimator took is in
/// the file).
fn reestimated_real_time_run(mcap: &Path, out: &Path) {
    let (report, csv) = reestimate(mcap, "smith,paper,tracking", &out.join("re"));
    ranked(&report, 3);
    let recorded = ok(&uvs(&[
        "mcap",
        "export",
        mcap.to_str().expect("utf-8"),
        "--topic",
        "uvs/estimate",
    ]));
    let paper = rows_of(&csv, "paper");
    assert_eq!(paper.len(), recorded.lines().count() - 1);
    assert_eq!(cells(&csv, &paper, "j12"), column(&recorded, "j12"));
    assert_eq!(
        cells(&csv, &paper, "pred_target_v"),
        column(&recorded, "target_v")
    );
    // Replayed in real time, and in lock-step (--max): the robot moves as recorded.
    let truth = ok(&uvs(&[
        "mcap",
        "export",
        mcap.to_str().expect("utf-8"),
        "--topic",
        "uvs/truth",
    ]));
    for (name, extra) in [("replay-rt", None), ("replay-max", Some("--max"))] {
        let dir = out.join(name);
        let mut args = vec![
            "replay",
            mcap.to_str().expect("utf-8"),
            "--out",
            dir.to_str().expect("utf-8"),
        ];
        args.extend(extra);
        ok(&uvs(&args));
        let steps = std::fs::read_to_string(dir.join("steps.csv")).expect("steps.csv");
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"),
        )
        .expect("JSON");
        assert_eq!(summary["status"], "complete", "{name}: {summary}");
        let robot = column(&steps, "robot_x");
        let recorded = column(&truth, "robot_x");
        // Real time may lose a tick to a stall (a row without it); every tick it has is the
        // recorded one.
        assert_eq!(robot.len(), recorded.len(), "{name}");
        let same = robot.iter().zip(&recorded).filter(|(a, b)| a == b).count();
        assert!(
            same + 3 >= recorded.len(),
            "{name}: {same} of {}",
            recorded.len()
        );
    }
    // A camera that recorded no frame of ticks 40 and 41 (a stall): lock-step waits for a frame
    // every tick, and the stand-in shows the last one again; the replay completes.
    let gappy = out.join("gappy.mcap");
    without_frames(mcap, &gappy, &[40, 41]);
    let dir = out.join("replay-gappy");
    let args = [
        "replay",
        gappy.to_str().expect("utf-8"),
        "--out",
        dir.to_str().expect("utf-8"),
        "--max",
    ];
    ok(&uvs(&args));
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"),
    )
    .expect("JSON");
    assert_eq!(summary["status"], "complete", "{summary}");
    let steps = std::fs::read_to_string(dir.join("steps.csv")).expect("steps.csv");
    assert_eq!(column(&steps, "robot_x"), column(&truth, "robot_x"));
}

/// A copy of the recording `from` at `to` without the camera's frames of `ticks`.
fn without_frames(from: &Path, to: &Path, ticks: &[u64]) {
    let mut dropped = Vec::new();
    let mut i = 0;
    Recording::open(from)
        .expect("recording")
        .frames("uvs/frame", |f| {
            if ticks.contains(&f.header.header.tick) {
                dropped.push(i);
            }
            i += 1;
            Ok(())
        })
        .expect("frames");
    assert!(!dropped.is_empty(), "no frame of ticks {ticks:?}");
    let bytes = std::fs::read(from).expect("recording");
    let file = std::io::BufWriter::new(std::fs::File::create(to).expect("copy"));
    let mut w = mcap::WriteOptions::new()
        .profile(uvs_record::PROFILE)
        .create(file)
        .expect("writer");
    let mut frame = 0;
    for m in mcap::MessageStream::new(&bytes).expect("MCAP") {
        let m = m.expect("message");
        if m.channel.topic == "uvs/frame" {
            frame += 1;
            if dropped.contains(&(frame - 1)) {
                continue;
            }
        }
        w.write(&m).expect("written");
    }
    for record in mcap::read::LinearReader::new(&bytes).expect("MCAP") {
        if let mcap::records::Record::Metadata(m) = record.expect("record") {
            w.write_metadata(&m).expect("metadata");
        }
    }
    w.finish().expect("finished");
}

#[test]
fn bad_recordings_and_topics_are_refused_in_one_line_with_status_2() {
    let dir = tmp("rec-bad");
    std::fs::create_dir_all(&dir).expect("dir");
    let good = tmp("rec-good").with_extension("mcap");
    let prefix = format!("recbad{}", std::process::id());
    ok(&uvs(&[
        "run",
        CONFIG,
        "--seeds",
        "1",
        "--method",
        "smith",
        "--record",
        good.to_str().expect("utf-8"),
        "--prefix",
        &prefix,
        "--out",
        dir.join("run").to_str().expect("utf-8"),
    ]));
    let bytes = std::fs::read(&good).expect("recording");
    let truncated = dir.join("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let readme = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../README.md");
    let newer = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/bad-input/recordings/newer-layout.mcap");
    let absent = dir.join("absent.mcap");
    let cases: [(&[&str], &str); 5] = [
        (
            &["mcap", "info", truncated.to_str().unwrap()],
            "truncated MCAP file",
        ),
        (
            &["mcap", "info", readme.to_str().unwrap()],
            "not an MCAP file",
        ),
        (
            &["mcap", "info", newer.to_str().unwrap()],
            "written by a newer uvs",
        ),
        (
            &[
                "mcap",
                "export",
                good.to_str().unwrap(),
                "--topic",
                "uvs/nowhere",
            ],
            "uvs/nowhere is not in the recording",
        ),
        (&["mcap", "info", absent.to_str().unwrap()], "absent.mcap"),
    ];
    for (args, says) in cases {
        let o = uvs(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn rendered_frames_are_recorded_once_with_their_pixels() {
    let (out, probe) = recorded_run(
        "rec-img",
        CONFIG,
        &[
            "--seeds",
            "1",
            "--method",
            "smith",
            "--set",
            "run.features=\"image\"",
            "--set",
            "run.steps=30",
        ],
    );
    let r = Recording::open(&out.with_extension("mcap")).expect("the recording reads");
    let counts = &r.written_summary().expect("uvs wrote it").topics;
    let probed = probed(&probe);
    let samples = |t: &str| probed.iter().find(|p| p.0 == t).map(|p| p.1);
    assert_eq!(Some(counts["uvs/frame"].messages), samples("uvs/frame"));
    assert_eq!(counts["uvs/frame"].pixels_kept, Some(30), "{counts:?}");
    // The latency stage's frames are the camera's: their stamps are kept, not their pixels.
    // Every one is there: when the pipeline could run 4 ticks ahead of the recorder, its queue
    // of 4 frames dropped the run's first delayed frame (and, being the first, no gap counted).
    assert_eq!(samples("uvs/frame_delayed"), Some(30));
    assert_eq!(counts["uvs/frame_delayed"].messages, 30, "{counts:?}");
    let mut delayed = Vec::new();
    r.frames("uvs/frame_delayed", |f| {
        delayed.push(f.header.header.seq);
        Ok(())
    })
    .expect("frame_delayed");
    assert_eq!(delayed, (0..30).collect::<Vec<u64>>());
    assert_eq!(
        counts["uvs/frame_delayed"].pixels_kept,
        Some(0),
        "{counts:?}"
    );
    let mut seen = Vec::new();
    let mut first = None::<Vec<u8>>;
    let mut changed = 0;
    r.frames("uvs/frame", |f| {
        let pixels = f.pixels.expect("kept");
        assert_eq!(pixels.len(), 640 * 480 * 3);
        // The scene: the robot moves, so no later frame is the first one's picture.
        match &first {
            None => first = Some(pixels.to_vec()),
            Some(p) => changed += usize::from(p[..] != *pixels),
        }
        seen.push(f.header.header.frame_seq);
        Ok(())
    })
    .expect("frames");
    assert_eq!(changed, 29);
    assert_eq!(seen, (0..30).collect::<Vec<u64>>());
}
