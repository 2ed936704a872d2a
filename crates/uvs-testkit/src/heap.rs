//! Where a test allocated on the heap, by dhat's backtraces, with iceoryx2's own allocations
//! apart: iceoryx2 0.10 allocates inside every WaitSet wait and every send, which the project
//! cannot change; what is left is the project's own, and none of it may happen per sample.
//!
//! The test binary must use dhat's allocator (`#[global_allocator] static ALLOC: dhat::Alloc
//! = dhat::Alloc;`) and profile once ([`profile`]).

/// One allocation site of a heap profile: the blocks allocated there and its backtrace.
#[derive(Debug, Clone)]
pub struct AllocationSite {
    /// Heap blocks allocated at this site over the profile.
    pub blocks: u64,
    /// The backtrace, innermost first (`0xADDR: function (file:line:col)`).
    pub frames: Vec<String>,
}

impl AllocationSite {
    /// Is any frame in an iceoryx2 crate (`iceoryx2::…`, `<iceoryx2_cal::…>`, a file under
    /// `iceoryx2-bb-posix-0.10.0/`; not a name that merely ends in `iceoryx2`)?
    pub fn in_iceoryx2(&self) -> bool {
        self.frames.iter().any(|f| {
            f.match_indices("iceoryx2").any(|(i, m)| {
                let before = f[..i].chars().next_back();
                let after = f[i + m.len()..].chars().next();
                !before.is_some_and(|c| c.is_alphanumeric() || c == '_')
                    && matches!(after, Some(':' | '_' | '-'))
            })
        })
    }

    /// The innermost frame in a uvs crate: where the project's code asked for the memory.
    pub fn place(&self) -> &str {
        self.frames
            .iter()
            .find(|f| f.contains("uvs"))
            .map_or("?", String::as_str)
    }
}

/// A heap profile, split at iceoryx2.
#[derive(Debug, Clone)]
pub struct HeapProfile {
    /// Blocks allocated inside iceoryx2.
    pub iceoryx2_blocks: u64,
    /// The sites outside iceoryx2, the most blocks first.
    pub outside: Vec<AllocationSite>,
}

impl HeapProfile {
    /// The most blocks allocated at one site outside iceoryx2.
    pub fn most_outside(&self) -> u64 {
        self.outside.first().map_or(0, |s| s.blocks)
    }

    /// A few lines: the totals and the three busiest sites outside iceoryx2.
    pub fn summary(&self) -> String {
        let outside: u64 = self.outside.iter().map(|s| s.blocks).sum();
        let mut text = format!(
            "{} blocks inside iceoryx2, {outside} outside in {} places; the most in one place:",
            self.iceoryx2_blocks,
            self.outside.len()
        );
        for s in self.outside.iter().take(3) {
            text += &format!("\n  {} blocks at {}", s.blocks, s.place());
        }
        text
    }
}

/// Runs `f` under dhat's heap profiler and returns where it allocated. Panics if the profile
/// cannot be read or its backtraces are not symbolized (nothing could then be told apart).
pub fn profile(f: impl FnOnce()) -> HeapProfile {
    let path = std::env::temp_dir().join(format!("uvs-dhat-{}.json", std::process::id()));
    {
        let _profiler = dhat::Profiler::builder()
            .file_name(&path)
            .trim_backtraces(Some(200))
            .build();
        f();
    }
    let text = std::fs::read_to_string(&path).expect("dhat wrote its profile");
    let _ = std::fs::remove_file(&path);
    let json: serde_json::Value = serde_json::from_str(&text).expect("dhat's profile is JSON");
    let table: Vec<&str> = json["ftbl"]
        .as_array()
        .expect("frame table")
        .iter()
        .map(|f| f.as_str().unwrap_or(""))
        .collect();
    let sites: Vec<AllocationSite> = json["pps"]
        .as_array()
        .expect("program points")
        .iter()
        .map(|p| AllocationSite {
            blocks: p["tbk"].as_u64().expect("blocks"),
            frames: p["fs"]
                .as_array()
                .expect("frames")
                .iter()
                .map(|i| table[i.as_u64().expect("frame index") as usize].to_owned())
                .collect(),
        })
        .collect();
    assert!(
        sites
            .iter()
            .any(|s| s.frames.iter().any(|f| f.contains("uvs_"))),
        "dhat's backtraces name no uvs function: not symbolized"
    );
    let (inside, mut outside): (Vec<_>, Vec<_>) =
        sites.into_iter().partition(AllocationSite::in_iceoryx2);
    outside.sort_by_key(|s| std::cmp::Reverse(s.blocks));
    HeapProfile {
        iceoryx2_blocks: inside.iter().map(|s| s.blocks).sum(),
        outside,
    }
}

#[cfg(test)]
mod tests {
    use super::AllocationSite;

    fn site(frames: &[&str]) -> AllocationSite {
        AllocationSite {
            blocks: 1,
            frames: frames.iter().map(|f| f.to_string()).collect(),
        }
    }

    #[test]
    fn iceoryx2_frames_are_told_from_names_that_end_in_it() {
        let waitset =
            "0x1: iceoryx2::waitset::WaitSet<S>::wait (iceoryx2-0.10.0/src/waitset.rs:1:1)";
        let cal = "0x2: <iceoryx2_cal::arc_sync_policy::X<T> as Y>::new (src/a.rs:1:1)";
        let test = "0x3: t::allocates_nothing_outside_iceoryx2::{{closure}} (tests/t.rs:1:1)";
        let ours = "0x4: uvs_supervisor::recorder::RunState::new (src/recorder.rs:1:1)";
        assert!(site(&[ours, waitset, test]).in_iceoryx2());
        assert!(site(&[cal]).in_iceoryx2());
        assert!(!site(&[ours, test]).in_iceoryx2());
        assert_eq!(site(&[test, ours]).place(), ours);
    }
}
