//! The bad-input corpus (`tests/bad-input/` at the repository's root): every config there
//! (each names, in its first line, the key its error must name) is refused by `uvs sim` and
//! `uvs run`, and every line of `args.txt` by `uvs`, with status 2 and one line on stderr that
//! names the key: never a panic, never a process started, never an output written.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Runs `uvs` from the repository's root; asserts the refusal and that nothing was written.
fn assert_refused(args: &[String], key: &str, out: &Path) {
    let o = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("uvs runs");
    let err = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}{stdout}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    assert!(err.contains(key), "{args:?}: {err:?} does not name {key}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    assert!(
        !stdout.contains("started"),
        "{args:?}: a process started: {stdout}"
    );
    assert!(!out.exists(), "{args:?}: {} was written", out.display());
}

#[test]
fn every_bad_config_in_the_corpus_is_refused_naming_its_key() {
    let dir = root().join("tests/bad-input/configs");
    let mut configs: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("the corpus")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    configs.sort();
    assert!(configs.len() >= 15, "{} configs", configs.len());
    let out = std::env::temp_dir().join(format!("uvs-bad-input-{}", std::process::id()));
    for config in &configs {
        let text = std::fs::read_to_string(config).expect("config");
        let key = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("# refused: "))
            .unwrap_or_else(|| panic!("{}: no '# refused: KEY' first line", config.display()));
        let path = config.to_string_lossy().into_owned();
        let out_arg = out.to_string_lossy().into_owned();
        // Refused by the pipeline only: the frames' shared memory.
        let commands: &[&str] = if key == "camera.width" && text.contains("16384") {
            &["run"]
        } else {
            &["sim", "run"]
        };
        for command in commands {
            let mut args: Vec<String> = vec![(*command).into(), path.clone()];
            if *command == "run" {
                args.extend(["--prefix".into(), format!("bad{}", std::process::id())]);
            }
            args.extend(["--out".into(), out_arg.clone()]);
            assert_refused(&args, key, &out);
        }
    }
}

#[test]
fn every_bad_argument_in_the_corpus_is_refused_naming_it() {
    let list = std::fs::read_to_string(root().join("tests/bad-input/args.txt")).expect("args");
    let out = std::env::temp_dir().join(format!("uvs-bad-args-{}", std::process::id()));
    let mut cases = 0;
    for line in list
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let (key, args) = line.split_once('\t').expect("KEY<tab>ARGS");
        let mut args: Vec<String> = args.split(' ').map(str::to_owned).collect();
        // Every case gets an output folder of its own unless it is the case.
        if !args.iter().any(|a| a == "--out") {
            args.extend(["--out".into(), out.to_string_lossy().into_owned()]);
        }
        let written = if key == "--out" {
            std::env::temp_dir().join("never-used")
        } else {
            out.clone()
        };
        assert_refused(&args, key, &written);
        cases += 1;
    }
    assert!(cases >= 15, "{cases} cases");
}

#[test]
fn a_probe_on_a_prefix_with_no_live_run_says_so_and_fails() {
    let prefix = format!("none{}", std::process::id());
    let o = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["probe", "--prefix", &prefix, "--duration", "0.2"])
        .output()
        .expect("uvs runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("no live run on prefix"), "{err}");
    assert!(
        uvs_bus::run_files(&prefix).is_empty(),
        "{:?}",
        uvs_bus::run_files(&prefix)
    );
}
