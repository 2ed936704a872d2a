//! [`uvs_bus::remove_run_files`] removes a run's files and its emptied node directories, and
//! costs nothing per file of other runs: a crowded /dev/shm (a machine that ran many tests, a
//! CI host) does not make it allocate more.

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

use std::path::{Path, PathBuf};
use uvs_bus::{Bus, remove_run_files, run_files};

/// Files in /dev/shm that belong to no uvs run prefix of this test (and directories the test
/// made), removed however the test ends.
struct Crowd(Vec<PathBuf>, Vec<PathBuf>);

impl Crowd {
    fn new(n: usize) -> Crowd {
        let files: Vec<PathBuf> = (0..n)
            .map(|i| PathBuf::from(format!("/dev/shm/uvs_crowd{}_{i}", std::process::id())))
            .collect();
        for f in &files {
            std::fs::write(f, b"x").expect("a file in /dev/shm");
        }
        Crowd(files, Vec::new())
    }
}

impl Drop for Crowd {
    fn drop(&mut self) {
        for f in &self.0 {
            let _ = std::fs::remove_file(f);
        }
        for d in &self.1 {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

#[test]
fn a_crowded_machine_costs_no_allocation_and_node_directories_go() {
    let _profiler = dhat::Profiler::builder().testing().build();
    const CROWD: usize = 400;
    let mut crowd = Crowd::new(CROWD);
    let p = format!("cl{}", std::process::id());
    {
        let _a = Bus::open(&p, "one").expect("node");
        let _b = Bus::open(&p, "two").expect("node");
    }
    // A killed node leaves its directory below /tmp/iceoryx2/nodes with the run's files in it;
    // one shared with a file of another run must stay.
    let nodes = Path::new("/tmp/iceoryx2/nodes");
    let dead = nodes.join(format!("9{}1", std::process::id()));
    let shared = nodes.join(format!("9{}2", std::process::id()));
    let other = shared.join(format!("uvs_other{}.x", std::process::id()));
    crowd.1 = vec![dead.clone(), shared.clone()];
    for d in [&dead, &shared] {
        std::fs::create_dir_all(d).expect("a node directory");
        std::fs::write(
            d.join(format!("{}details", uvs_bus::run_file_prefix(&p))),
            b"x",
        )
        .expect("a node file");
    }
    std::fs::write(&other, b"x").expect("another run's file");
    // The two nodes closed, the last of them the run's management segment: only the dead
    // node's files are left.
    let mine = run_files(&p);
    assert_eq!(mine.len(), 2, "{mine:?}");
    let before = dhat::HeapStats::get().total_blocks;
    let removed = remove_run_files(&p).expect("cleanup");
    let blocks = dhat::HeapStats::get().total_blocks - before;
    assert_eq!(
        removed,
        mine.len(),
        "every file of the run is removed: {mine:?}"
    );
    assert!(run_files(&p).is_empty());
    assert!(!dead.exists(), "{} is emptied and removed", dead.display());
    assert!(other.exists(), "another run's file stays");
    // A path per file of the run and per directory walked, a few for the walk itself; the old
    // walk took two blocks per file of the crowd (its name and its path).
    let walked = std::fs::read_dir("/tmp/iceoryx2/nodes").map_or(0, |d| d.count()) + 2;
    assert!(
        blocks < (2 * mine.len() + walked + 20) as u64,
        "{blocks} blocks for {} files of the run, {walked} directories, and {CROWD} of others",
        mine.len()
    );
    assert!(
        crowd.0.iter().all(|f| f.exists()),
        "other files are left alone"
    );
}
