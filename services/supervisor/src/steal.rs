//! Steal time: how long the hypervisor ran something else while this machine's vCPUs were
//! ready to run. A real-time run on a VM loses ticks when its host wakes a halted vCPU late;
//! `summary.json` gives each run's steal beside its gaps, so the two can be read together.

/// `/proc/stat` counts in USER_HZ, 100 a second on Linux whatever the kernel's own HZ.
const USER_HZ: f64 = 100.0;

/// The machine's steal time so far (all CPUs), ticks of USER_HZ, from `/proc/stat`; `None`
/// where it cannot be read (not Linux, or a kernel without the field).
pub fn steal_ticks() -> Option<u64> {
    parse_steal(&std::fs::read_to_string("/proc/stat").ok()?)
}

/// The steal field (the eighth number) of `/proc/stat`'s `cpu` line, which sums every CPU.
pub fn parse_steal(stat: &str) -> Option<u64> {
    let line = stat
        .lines()
        .find(|l| l.split_whitespace().next() == Some("cpu"))?;
    line.split_whitespace().nth(8)?.parse().ok()
}

/// Milliseconds of steal between two readings of [`steal_ticks`] (0 if the counter went back).
pub fn steal_ms(from: u64, to: u64) -> f64 {
    to.saturating_sub(from) as f64 * 1000.0 / USER_HZ
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_steal_field_is_the_eighth_number_of_the_cpu_line() {
        // user nice system idle iowait irq softirq steal guest guest_nice
        let stat = "cpu  4705 356 584 3699176 23060 0 277 421 0 0\n\
                    cpu0 1393280 32966 572056 13343292 6130 0 17875 211 0 0\n\
                    intr 114930548 113199788 3 0 5 263 0 4 [...]\n";
        assert_eq!(parse_steal(stat), Some(421));
        assert_eq!(steal_ms(400, 421), 210.0);
        assert_eq!(steal_ms(421, 400), 0.0);
        // A kernel without the field (before 2.6.11), or no cpu line.
        assert_eq!(parse_steal("cpu  4705 356 584 3699176 23060 0 277\n"), None);
        assert_eq!(parse_steal("intr 1 2 3\n"), None);
    }

    #[test]
    fn this_machine_counts_steal_and_it_never_goes_back() {
        let Some(a) = steal_ticks() else {
            println!("SKIPPED: /proc/stat has no steal field here");
            return;
        };
        let b = steal_ticks().expect("read once, read again");
        assert!(b >= a, "steal went back: {a} then {b}");
    }
}
