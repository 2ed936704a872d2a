//! The house (docs/architecture.md): every crate lives in one of three layers and uses only its
//! own layer and the layers below; a stage knows no other stage; nothing but the `uvs` command
//! depends on the benches; every crate says what it is.

use std::collections::BTreeMap;
use std::path::Path;

/// A workspace member: its folder (relative), its package name, its description and the
/// workspace crates it depends on (normal dependencies, not dev- or build-dependencies).
struct Member {
    folder: String,
    name: String,
    description: String,
    uses: Vec<String>,
}

fn members() -> Vec<Member> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let read = |p: &Path| -> toml::Table {
        std::fs::read_to_string(p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .parse()
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    };
    let workspace = read(&root.join("Cargo.toml"));
    let folders: Vec<String> = workspace["workspace"]["members"]
        .as_array()
        .expect("members")
        .iter()
        .map(|m| m.as_str().expect("a folder").to_owned())
        .collect();
    let manifests: Vec<(String, toml::Table)> = folders
        .iter()
        .map(|f| (f.clone(), read(&root.join(f).join("Cargo.toml"))))
        .collect();
    let names: Vec<String> = manifests
        .iter()
        .map(|(_, t)| t["package"]["name"].as_str().expect("name").to_owned())
        .collect();
    manifests
        .into_iter()
        .map(|(folder, t)| {
            let deps = t
                .get("dependencies")
                .and_then(|d| d.as_table())
                .cloned()
                .unwrap_or_default();
            Member {
                folder,
                name: t["package"]["name"].as_str().expect("name").to_owned(),
                description: t["package"]
                    .get("description")
                    .and_then(|d| d.as_str())
                    .unwrap_or_default()
                    .to_owned(),
                uses: deps.keys().filter(|k| names.contains(k)).cloned().collect(),
            }
        })
        .collect()
}

fn layer(folder: &str) -> usize {
    match folder.split('/').next() {
        Some("crates") => 0,
        Some("services") => 1,
        Some("apps") => 2,
        _ => panic!("{folder}: a crate outside crates/, services/ and apps/"),
    }
}

#[test]
fn every_crate_uses_only_its_layer_and_those_below() {
    let members = members();
    assert!(members.len() >= 19, "the workspace's crates");
    let by_name: BTreeMap<&str, &Member> = members.iter().map(|m| (m.name.as_str(), m)).collect();
    let stage = |m: &Member| {
        m.folder.starts_with("services/")
            && !["uvs-probe", "uvs-recorder", "uvs-supervisor"].contains(&m.name.as_str())
    };
    let mut broken = Vec::new();
    for m in &members {
        for used in &m.uses {
            let u = by_name[used.as_str()];
            if layer(&u.folder) > layer(&m.folder) {
                broken.push(format!(
                    "{} ({}) uses {} ({})",
                    m.name, m.folder, u.name, u.folder
                ));
            }
            if stage(m) && u.folder.starts_with("services/") {
                broken.push(format!("stage {} uses service {}", m.name, u.name));
            }
            if u.name == "uvs-bench" && m.name != "uvs-cli" {
                broken.push(format!("{} uses the benches", m.name));
            }
            if u.name == "uvs-cli" {
                broken.push(format!("{} uses the command line", m.name));
            }
        }
    }
    assert!(broken.is_empty(), "{}", broken.join("\n"));
}

/// The crates of big dependencies (Zenoh, a DDS stack, MCAP with zstd's C library) are their
/// own binaries, which `uvs` runs: the README's main command never builds them.
#[test]
fn the_uvs_command_builds_no_big_dependency() {
    let members = members();
    let by_name: BTreeMap<&str, &Member> = members.iter().map(|m| (m.name.as_str(), m)).collect();
    let mut reached = vec!["uvs-cli"];
    let mut i = 0;
    while i < reached.len() {
        for used in &by_name[reached[i]].uses {
            if !reached.contains(&used.as_str()) {
                reached.push(used);
            }
        }
        i += 1;
    }
    for big in [
        "uvs-bridge",
        "uvs-robot-ros2",
        "uvs-record",
        "uvs-recorder",
        "uvs-replay",
    ] {
        assert!(
            by_name.contains_key(big) && !reached.contains(&big),
            "uvs-cli builds {big}: {reached:?}"
        );
    }
}

#[test]
fn every_crate_says_what_it_is() {
    for m in members() {
        assert!(
            m.description.len() >= 30,
            "{}: a description that says what it is",
            m.name
        );
        assert!(
            !m.description.contains("later"),
            "{}: a description of what it is now: {}",
            m.name,
            m.description
        );
    }
}
