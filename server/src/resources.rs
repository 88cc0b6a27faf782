//! The resource model's limits: a spec's estimated worker memory and per-iteration compute
//! (`coalition_worker::rl::footprint`) checked at `CreateExperiment` against this server's
//! limits, so a spec no worker can run is refused at submit naming the field that drives it,
//! instead of aborting on allocation on every attempt or pinning a worker for hours.

pub use coalition_worker::rl::footprint::{Bytes, Estimate, Term, parse_size};

use crate::error::{Error, Result};

/// Server-side limits on one job.
#[derive(Debug, Clone, Copy)]
pub struct JobLimits {
    /// Largest estimated memory of one job, bytes (`--max-job-memory`). Default 4 GiB.
    pub max_job_memory: u64,
    /// Largest estimated compute of one iteration (initialisation included), floating-point
    /// operations (`--max-iteration-flops`). Default 5e12: about 10 minutes at the
    /// ≈ 10 GFLOP/s one worker thread sustains, well inside any lease.
    pub max_iteration_flops: f64,
}

impl Default for JobLimits {
    fn default() -> Self {
        Self {
            max_job_memory: 4 << 30,
            max_iteration_flops: 5e12,
        }
    }
}

/// Refuses an estimate over `limits`, naming the field of the largest term and listing the
/// terms.
pub fn check(e: &Estimate, limits: &JobLimits) -> Result<()> {
    let refuse = |terms: &[Term], total: f64, limit: f64, kind: Kind| {
        // The field whose terms add up to the most is the one to change.
        let mut by_field: Vec<(&str, f64)> = vec![];
        for t in terms {
            match by_field.iter_mut().find(|(f, _)| *f == t.field) {
                Some((_, v)) => *v += t.amount,
                None => by_field.push((&t.field, t.amount)),
            }
        }
        let top = by_field
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(f, _)| f.to_string())
            .unwrap_or_default();
        let parts: Vec<String> = terms
            .iter()
            .map(|t| format!("{} ({}) {}", t.what, t.field, kind.show(t.amount)))
            .collect();
        Error::invalid(
            top,
            format!(
                "the spec needs an estimated {} {}, over this server's limit of {} ({}); \
                     estimate: {}",
                kind.show(total),
                kind.noun(),
                kind.show(limit),
                kind.flag(),
                parts.join(", ")
            ),
        )
    };
    let mem = e.memory_bytes();
    // NaN cannot happen with finite shapes, but would be refused too.
    if mem.is_nan() || mem > limits.max_job_memory as f64 {
        return Err(refuse(
            &e.memory,
            mem,
            limits.max_job_memory as f64,
            Kind::Memory,
        ));
    }
    let flops = e.iteration_flops();
    if flops.is_nan() || flops > limits.max_iteration_flops {
        return Err(refuse(
            &e.compute,
            flops,
            limits.max_iteration_flops,
            Kind::Compute,
        ));
    }
    Ok(())
}

#[derive(Clone, Copy)]
enum Kind {
    Memory,
    Compute,
}

impl Kind {
    fn show(self, v: f64) -> String {
        match self {
            Kind::Memory => Bytes(v).to_string(),
            Kind::Compute => format!("{v:.2e} FLOP"),
        }
    }
    fn noun(self) -> &'static str {
        match self {
            Kind::Memory => "of worker memory",
            Kind::Compute => "per training iteration",
        }
    }
    fn flag(self) -> &'static str {
        match self {
            Kind::Memory => "--max-job-memory",
            Kind::Compute => "--max-iteration-flops",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use coalition_worker::rl::ExperimentConfig;

    fn field_of(r: Result<()>) -> (String, String) {
        match r {
            Err(Error::InvalidArgument { field, message }) => (field, message),
            other => panic!("expected InvalidArgument, got {other:?}"),
        }
    }

    #[test]
    fn the_shipped_specs_and_the_default_fit_the_default_limits() {
        let limits = JobLimits::default();
        for path in [
            "../specs/quick.toml",
            "../specs/paper.toml",
            "../specs/random-hint.toml",
            "../specs/paper-dagger.toml",
        ] {
            let text = std::fs::read_to_string(path).unwrap();
            let c = ExperimentConfig::from_toml_str(&text).unwrap();
            let e = Estimate::of(&c);
            check(&e, &limits).unwrap_or_else(|err| panic!("{path} refused: {err}"));
        }
        check(&Estimate::of(&ExperimentConfig::default()), &limits).unwrap();
    }

    #[test]
    fn a_huge_rollout_is_refused_naming_rollout_steps_and_the_estimate() {
        // The spec: 1e6 steps × 1024 worlds × 16 coalitions (the worker aborted on a
        // 13.76 TB allocation).
        let mut c = ExperimentConfig::default();
        c.ppo.rollout_steps = 1_000_000;
        c.num_worlds = 1024;
        c.env.coalitions = 16;
        let e = Estimate::of(&c);
        assert!(e.memory_bytes() > 10e12, "{}", e.memory_bytes());
        let (field, msg) = field_of(check(&e, &JobLimits::default()));
        assert_eq!(field, "ppo.rollout_steps");
        assert!(
            msg.contains("TiB") && msg.contains("--max-job-memory"),
            "{msg}"
        );
    }

    #[test]
    fn a_huge_network_is_refused_naming_its_units() {
        // 16 × 8192: the worker sat for hours in single-threaded orthogonal initialisation.
        let mut c = ExperimentConfig::default();
        c.networks.policy.layers = 16;
        c.networks.policy.units = 8192;
        let (field, msg) = field_of(check(&Estimate::of(&c), &JobLimits::default()));
        assert_eq!(field, "networks.policy.units");
        assert!(msg.contains("GiB"), "{msg}");
        // Under a memory limit it would pass, the compute limit still refuses it.
        let roomy = JobLimits {
            max_job_memory: 1 << 50,
            ..Default::default()
        };
        let (field, msg) = field_of(check(&Estimate::of(&c), &roomy));
        assert!(
            field.starts_with("networks.policy") || field.starts_with("ppo."),
            "{field}"
        );
        assert!(msg.contains("--max-iteration-flops"), "{msg}");
    }

    #[test]
    fn dagger_rows_count_towards_the_memory_and_are_named() {
        let mut c = ExperimentConfig::default();
        c.bc.regularization = 1.0;
        c.bc.dagger_rows = 10_000_000;
        let (field, msg) = field_of(check(&Estimate::of(&c), &JobLimits::default()));
        assert_eq!(field, "bc.dagger_rows", "{msg}");
    }

    #[test]
    fn sizes_parse_in_binary_units() {
        assert_eq!(parse_size("4GiB"), Ok(4 << 30));
        assert_eq!(parse_size("512M"), Ok(512 << 20));
        assert_eq!(parse_size("1.5g"), Ok(3 << 29));
        assert_eq!(parse_size("1024"), Ok(1024));
        assert!(parse_size("lots").is_err());
        assert!(parse_size("4Q").is_err());
        assert!(parse_size("0").is_err());
    }
}
