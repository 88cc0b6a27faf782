//! The memory a job may use on this worker, checked against the spec's estimated footprint
//! (`rl::footprint`) before anything is allocated: a spec too large for this machine fails its
//! attempt with a reason naming both figures, instead of the process aborting on allocation.

use crate::rl::ExperimentConfig;
use crate::rl::footprint::{Bytes, Estimate};

/// Bytes this worker can give a job: the kernel's `MemAvailable`, the room left under the
/// cgroup's `memory.max` when the worker runs in a container, and `limit` (`--max-memory`),
/// whichever is least; `None` when none of them is known.
pub fn available(limit: Option<u64>) -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok();
    let cgroup = || -> Option<u64> {
        let max = std::fs::read_to_string("/sys/fs/cgroup/memory.max").ok()?;
        let max: u64 = max.trim().parse().ok()?; // "max": no limit
        let used = std::fs::read_to_string("/sys/fs/cgroup/memory.current").ok()?;
        Some(max.saturating_sub(used.trim().parse().ok()?))
    };
    [meminfo.as_deref().and_then(mem_available), cgroup(), limit]
        .into_iter()
        .flatten()
        .min()
}

/// `MemAvailable` of a `/proc/meminfo` text, bytes.
fn mem_available(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib.saturating_mul(1024))
}

/// Refuses `cfg` when its estimated memory is over what this worker has (`available`).
pub fn check(cfg: &ExperimentConfig, available: Option<u64>) -> Result<(), String> {
    let Some(have) = available else {
        return Ok(());
    };
    let need = Estimate::of(cfg).memory_bytes();
    if need <= have as f64 {
        return Ok(());
    }
    Err(format!(
        "the spec needs an estimated {} of memory; this worker has {} available \
         (MemAvailable, its cgroup's memory.max and --max-memory)",
        Bytes(need),
        Bytes(have as f64)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mem_available_is_read_in_kib() {
        let text = "MemTotal:       24000000 kB\nMemFree:  100 kB\nMemAvailable:   2048 kB\n";
        assert_eq!(mem_available(text), Some(2048 * 1024));
        assert_eq!(mem_available("MemTotal: 1 kB\n"), None);
    }

    #[test]
    fn a_spec_over_the_available_memory_is_refused_naming_both_figures() {
        let cfg = ExperimentConfig::default();
        assert!(check(&cfg, None).is_ok(), "unknown memory: no refusal");
        assert!(check(&cfg, Some(u64::MAX)).is_ok());
        let e = check(&cfg, Some(1 << 20)).unwrap_err();
        assert!(e.contains("this worker has 1.0 MiB available"), "{e}");
        assert!(
            available(Some(1 << 20)).is_some_and(|b| b <= 1 << 20),
            "--max-memory caps what the machine reports"
        );
    }
}
