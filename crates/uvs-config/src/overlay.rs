//! What is laid over a scenario file before it is read: the base it `extends`, and the
//! `--set key=value` overrides.
//!
//! A config may name a base with `extends = "FILE"` (relative to the config's own folder); the
//! base may extend another. [`read_layered`] reads the chain and lays each file over its base:
//! a key the file sets replaces the base's, tables merge key by key, and a table whose `kind`
//! differs from the base's (another plant, path or initial Jacobian) replaces the base's whole,
//! since its other keys belong to the other variant; a table that says `merge = false`
//! replaces the base's whole too, which is how a config drops a key its base sets (the ROS 2
//! plant's `truth`: `plant = { merge = false, kind = "ros2", ... }` without it; every SCHED_FIFO
//! priority: `fifo_priority = { merge = false }`); a quantity stated in other units than the
//! base's ([`crate::units`]) replaces the base's spelling of it. A base that cannot be read and a chain
//! that comes back to a file are one-line errors. Overrides are applied after the chain.

use crate::ConfigError;
use std::path::{Path, PathBuf};

/// The key that names a config's base.
pub const EXTENDS: &str = "extends";

/// Reads one TOML file as a table.
fn read_table(path: &Path) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    parse_table(&text).map_err(|e| match e {
        ConfigError::Syntax(why) => ConfigError::Syntax(format!("{}: {why}", path.display())),
        other => other,
    })
}

/// Parses TOML text as a table; a syntax error is its first line.
pub(crate) fn parse_table(text: &str) -> Result<toml::Table, ConfigError> {
    text.parse().map_err(|e: toml::de::Error| {
        ConfigError::Syntax(e.to_string().lines().next().unwrap_or_default().to_owned())
    })
}

/// Takes the `extends` key out of a config's table: the base's name, if it has one.
pub(crate) fn take_extends(table: &mut toml::Table) -> Result<Option<String>, ConfigError> {
    match table.remove(EXTENDS) {
        None => Ok(None),
        Some(toml::Value::String(base)) => Ok(Some(base)),
        Some(other) => Err(ConfigError::Key {
            key: EXTENDS.to_owned(),
            reason: format!(
                "expected the file name of a base config (a string), found {}",
                other.type_str()
            ),
        }),
    }
}

/// Reads `path` and every config it extends, and lays each over its base (see the module's
/// documentation): the table the config stands for, without `extends`.
pub fn read_layered(path: &Path) -> Result<toml::Table, ConfigError> {
    let mut chain: Vec<toml::Table> = Vec::new();
    let mut seen: Vec<PathBuf> = Vec::new();
    let mut next = Some(path.to_path_buf());
    while let Some(file) = next.take() {
        let mut table = read_table(&file)?;
        seen.push(std::fs::canonicalize(&file).unwrap_or_else(|_| file.clone()));
        if let Some(base) = take_extends(&mut table)? {
            let base_path = file.parent().unwrap_or(Path::new("")).join(&base);
            let broken = |reason: String| ConfigError::Extends {
                path: file.display().to_string(),
                base: base.clone(),
                reason,
            };
            let canonical = std::fs::canonicalize(&base_path)
                .map_err(|e| broken(format!("cannot read {}: {e}", base_path.display())))?;
            if let Some(first) = seen.iter().position(|p| *p == canonical) {
                let names: Vec<String> = seen[first..]
                    .iter()
                    .chain(std::iter::once(&canonical))
                    .map(|p| {
                        p.file_name()
                            .unwrap_or_default()
                            .to_string_lossy()
                            .into_owned()
                    })
                    .collect();
                return Err(broken(format!("a cycle ({})", names.join(" → "))));
            }
            next = Some(base_path);
        }
        chain.push(table);
    }
    let mut layered = toml::Table::new();
    for table in chain.into_iter().rev() {
        lay_over(&mut layered, table);
    }
    Ok(layered)
}

/// The key of a table that replaces its base's whole rather than merging with it
/// (`merge = false`); it is taken out before the scenario is read.
pub const MERGE: &str = "merge";

/// Lays `over` on `base`: its keys replace the base's, tables merge key by key, and a table of
/// another `kind`, or one that says `merge = false`, replaces the base's whole. A key with a
/// twin in other units
/// ([`crate::units`]) drops the base's twin: the quantity stated last wins, in either unit.
pub fn lay_over(base: &mut toml::Table, over: toml::Table) {
    lay_over_at(base, over, "")
}

fn lay_over_at(base: &mut toml::Table, over: toml::Table, path: &str) {
    for (key, mut value) in over {
        let merges = take_merge(&mut value);
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) if merges && same_kind(b, &o) => {
                let inner = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                lay_over_at(b, o, &inner)
            }
            (_, mut value) => {
                strip_merge(&mut value);
                if let Some(twin) = crate::units::twin_of(path, &key) {
                    base.remove(twin);
                }
                base.insert(key, value);
            }
        }
    }
}

/// Takes the [`MERGE`] key out of `value`: whether it merges with its base's (true unless it
/// says `merge = false`).
fn take_merge(value: &mut toml::Value) -> bool {
    match value {
        toml::Value::Table(t) => match t.get(MERGE) {
            Some(toml::Value::Boolean(merges)) => {
                let merges = *merges;
                t.remove(MERGE);
                merges
            }
            _ => true,
        },
        _ => true,
    }
}

/// Takes the [`MERGE`] key out of `value` and every table within it: a value that lands whole.
fn strip_merge(value: &mut toml::Value) {
    take_merge(value);
    if let toml::Value::Table(t) = value {
        for (_, inner) in t.iter_mut() {
            strip_merge(inner);
        }
    }
}

/// Two tables are of the same variant unless both name a `kind` and the kinds differ.
fn same_kind(a: &toml::Table, b: &toml::Table) -> bool {
    match (a.get("kind"), b.get("kind")) {
        (Some(x), Some(y)) => x == y,
        _ => true,
    }
}

/// Sets `key` (dotted) in a TOML table to `value`, parsed as a TOML value when it is one and as
/// a string otherwise.
pub fn apply_override(root: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| ConfigError::Override(assignment.to_owned()))?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(ConfigError::Override(assignment.to_owned()));
    }
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_owned()));
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let path = parts.join(".");
    let mut table = root;
    for part in parts {
        let entry = table
            .entry(part.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = entry.as_table_mut().ok_or_else(|| ConfigError::Key {
            key: key.to_owned(),
            reason: format!("{part} is not a table"),
        })?;
    }
    if let Some(twin) = crate::units::twin_of(&path, last) {
        table.remove(twin);
    }
    // A value set here replaces the file's whole: `merge = false` says nothing more.
    let mut value = value;
    strip_merge(&mut value);
    table.insert(last.to_owned(), value);
    Ok(())
}
