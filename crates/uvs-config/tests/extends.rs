//! `extends`: a config laid over its base. Override order (the file over its base, its base over
//! the base's base, `--set` over all), a table of another `kind` replacing the base's whole, and
//! the broken chains: a missing base, a cycle, a base that is not a string, text that extends;
//! a table with `merge = false` replacing the base's whole (a key the base sets dropped).

use std::path::{Path, PathBuf};
use uvs_config::{ConfigError, Scenario};
use uvs_sim::plant::PlantSpec;

const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

/// A fresh folder holding `files` (name, text).
fn folder(name: &str, files: &[(&str, &str)]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-extends-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    for (file, text) in files {
        let path = dir.join(file);
        std::fs::create_dir_all(path.parent().expect("parent")).expect("subdir");
        std::fs::write(path, text).expect("write");
    }
    dir
}

fn load(path: &Path, overrides: &[&str]) -> Result<Scenario, ConfigError> {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::load(path, &o)
}

#[test]
fn later_keys_override_the_base_and_set_overrides_all() {
    let dir = folder(
        "order",
        &[
            ("paper.toml", PAPER),
            (
                "middle.toml",
                "extends = \"paper.toml\"\n[run]\nseeds = 7\nsteps = 90\n[controller]\ngain = 0.3\n",
            ),
            (
                "sub/top.toml",
                "extends = \"../middle.toml\"\n[run]\nseeds = 3\n",
            ),
        ],
    );
    let base = Scenario::from_toml(PAPER, &[]).expect("paper");
    let top = load(&dir.join("sub/top.toml"), &[]).expect("top");
    assert_eq!(top.run.seeds, 3, "the file's key wins over its base's");
    assert_eq!(top.run.steps, 90, "the middle's key wins over the paper's");
    assert_eq!(top.controller.gain, 0.3, "a key only the middle sets");
    assert_eq!(top.run.seed, base.run.seed, "a key only the paper sets");
    assert_eq!(top.camera, base.camera, "a section only the paper has");
    let set = load(&dir.join("sub/top.toml"), &["run.seeds=11"]).expect("with --set");
    assert_eq!(set.run.seeds, 11, "--set wins over every file");
    // A file that only names its base is its base.
    let dir2 = folder(
        "same",
        &[
            ("paper.toml", PAPER),
            ("a.toml", "extends = \"paper.toml\"\n"),
        ],
    );
    assert_eq!(load(&dir2.join("a.toml"), &[]).expect("a"), base);
    let _ = std::fs::remove_dir_all(dir);
    let _ = std::fs::remove_dir_all(dir2);
}

#[test]
fn tables_merge_by_key_but_another_kind_replaces_the_whole() {
    let dir = folder(
        "kind",
        &[
            ("paper.toml", PAPER),
            (
                "uni.toml",
                "extends = \"paper.toml\"\n[robot]\nplant = { kind = \"unicycle\", max_speed_mm = 60.0, max_turn_deg = 30.0, heading_deg = 90.0 }\n",
            ),
            (
                "uni-fast.toml",
                "extends = \"uni.toml\"\n[robot]\nplant = { max_speed_mm = 90.0 }\n",
            ),
            (
                "back.toml",
                "extends = \"uni.toml\"\n[robot]\nplant = { kind = \"holonomic\" }\n",
            ),
            (
                "fit.toml",
                "extends = \"paper.toml\"\n[compensation]\nfit = { degree = 1 }\n",
            ),
        ],
    );
    let fast = load(&dir.join("uni-fast.toml"), &[]).expect("uni-fast");
    assert_eq!(
        fast.robot.plant,
        PlantSpec::Unicycle {
            max_speed_mm: 90.0,
            max_turn_deg: 30.0,
            heading_deg: 90.0
        },
        "the same kind: keys merge"
    );
    // Merging would leave the unicycle's keys on a holonomic plant (an unknown-key error).
    let back = load(&dir.join("back.toml"), &[]).expect("another kind replaces");
    assert_eq!(back.robot.plant, PlantSpec::Holonomic);
    let paper = Scenario::from_toml(PAPER, &[]).expect("paper");
    let fit = load(&dir.join("fit.toml"), &[]).expect("fit");
    assert_eq!(fit.compensation.fit.degree, 1);
    assert_eq!(fit.compensation.fit.window, paper.compensation.fit.window);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_missing_base_is_one_line_naming_both_files() {
    let dir = folder("missing", &[("a.toml", "extends = \"nowhere.toml\"\n")]);
    let e = load(&dir.join("a.toml"), &[]).unwrap_err();
    assert!(matches!(e, ConfigError::Extends { .. }), "{e:?}");
    let text = e.to_string();
    assert_eq!(text.lines().count(), 1, "{text}");
    assert!(
        text.contains("a.toml") && text.contains("nowhere.toml"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_cycle_is_one_line_naming_the_chain() {
    let dir = folder(
        "cycle",
        &[
            ("a.toml", "extends = \"b.toml\"\n"),
            ("b.toml", "extends = \"c.toml\"\n"),
            ("c.toml", "extends = \"./a.toml\"\n"),
            ("self.toml", "extends = \"self.toml\"\n"),
        ],
    );
    let e = load(&dir.join("a.toml"), &[]).unwrap_err();
    assert!(matches!(e, ConfigError::Extends { .. }), "{e:?}");
    let text = e.to_string();
    assert_eq!(text.lines().count(), 1, "{text}");
    assert!(
        text.contains("a cycle (a.toml → b.toml → c.toml → a.toml)"),
        "{text}"
    );
    let e = load(&dir.join("self.toml"), &[]).unwrap_err().to_string();
    assert!(e.contains("a cycle (self.toml → self.toml)"), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn extends_must_name_a_file_and_text_cannot_extend() {
    let dir = folder("type", &[("a.toml", "extends = 3\n")]);
    let e = load(&dir.join("a.toml"), &[]).unwrap_err().to_string();
    assert!(
        e.contains("config key extends") && e.contains("string"),
        "{e}"
    );
    let e = Scenario::from_toml("extends = \"paper-ring.toml\"\n", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("load it from its file"), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    let _ = std::fs::remove_dir_all(dir);
}

/// `merge = false`: a config that extends `configs/ros2-robot.toml` drops its plant's `truth`
/// (README's robot step 3) and every SCHED_FIFO priority of `paper-ring-realtime.toml`; the key
/// itself is never read as a config key, also from `--set`; without it the tables merge.
#[test]
fn a_table_that_does_not_merge_drops_what_its_base_set() {
    let configs = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
    let ros2 = std::path::Path::new(configs).join("ros2-robot.toml");
    let base = load(&ros2, &[]).expect("ros2-robot");
    let PlantSpec::Ros2(link) = &base.robot.plant else {
        panic!("a ros2 plant: {:?}", base.robot.plant)
    };
    assert!(link.truth.is_some(), "the base has truth");
    assert!(!base.pipeline.fifo_priority.is_empty());
    let plant = "plant = { merge = false, kind = \"ros2\", cmd_vel = \"/cmd_vel\", odom = \"/odom\", base = \"differential\", max_speed_mm = 32.0, max_turn_deg = 6.0 }";
    let dir = folder(
        "merge",
        &[(
            "robot.toml",
            &format!(
                "extends = \"{}\"\n[robot]\n{plant}\n[pipeline]\nfifo_priority = {{ merge = false }}\n",
                ros2.display()
            ),
        )],
    );
    let mine = load(&dir.join("robot.toml"), &[]).expect("the robot's config");
    let PlantSpec::Ros2(link) = &mine.robot.plant else {
        panic!("a ros2 plant: {:?}", mine.robot.plant)
    };
    assert_eq!(link.truth, None, "truth dropped");
    assert_eq!(link.cmd_vel, "/cmd_vel");
    assert!(mine.pipeline.fifo_priority.is_empty(), "priorities dropped");
    let merged = load(&ros2, &["pipeline.fifo_priority={merge=false,odometry=10}"]).expect("--set");
    assert_eq!(merged.pipeline.fifo_priority.len(), 1);
    assert_eq!(merged.pipeline.fifo_priority["odometry"], 10);
    // Without it the same plant table merges, and the base's truth stays.
    let dir2 = folder(
        "merge-not",
        &[(
            "robot.toml",
            &format!(
                "extends = \"{}\"\n[robot]\n{}\n",
                ros2.display(),
                plant.replace("merge = false, ", "")
            ),
        )],
    );
    let kept = load(&dir2.join("robot.toml"), &[]).expect("merged");
    let PlantSpec::Ros2(link) = &kept.robot.plant else {
        panic!("a ros2 plant")
    };
    assert!(link.truth.is_some(), "merged: truth kept");
    let _ = std::fs::remove_dir_all(dir);
    let _ = std::fs::remove_dir_all(dir2);
}
