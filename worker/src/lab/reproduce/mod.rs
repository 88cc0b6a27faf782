//! `coalition reproduce`: the paper's comparison (IADRL, PPO, GAIL, BC on the paper's setting
//! with the departures of `specs/paper-dagger.toml`, several seeds), the Fig. 12 path test and
//! the `complex` layout with the comparison's own IADRL policies, the Fig. 12 task trained on
//! itself, and with `--ablations` one ablation per departure — written up as `REPRODUCTION.md`
//! with plots, each claim of the paper marked from the numbers of the run that wrote it.

mod jobs;
mod plots;
mod report;
mod stats;

use std::fs;
use std::path::PathBuf;

use crate::rl::{self, ExperimentConfig};

use super::{POLICY, path_test_svg};
use jobs::{Job, Outcome, run_jobs};
use plots::write_plots;
use report::{Invocation, Timing, ablation_report, report, task_report};

pub use report::departures;

/// The comparison's algorithms, its longest runs first (IADRL's, then GAIL's, BC's, PPO's:
/// docs/reproduction), the order they are started in.
const BY_LENGTH: [rl::Algorithm; 4] = [
    rl::Algorithm::Iadrl,
    rl::Algorithm::Gail,
    rl::Algorithm::Bc,
    rl::Algorithm::Ppo,
];

/// Evaluation seed of every deterministic evaluation: no training run uses it.
const EVAL_SEED: u64 = 999;

/// The comparison's spec: `specs/paper-dagger.toml`, or a cut of it that fits ≤ 5 min.
pub fn comparison_config(quick: bool) -> ExperimentConfig {
    let mut c =
        ExperimentConfig::from_toml_str(include_str!("../../../../specs/paper-dagger.toml"))
            .expect("specs/paper-dagger.toml is validated by the tests");
    if quick {
        c.budget_env_steps = 250_000;
        c.eval_interval = 0;
        c.checkpoint_interval = 0;
    }
    c
}

/// Training seeds of the comparison (none chosen for its result: the first ones).
fn seeds(quick: bool) -> Vec<u64> {
    if quick { vec![1] } else { vec![1, 2, 3] }
}

/// Deterministic evaluation episodes per layout.
fn eval_episodes(quick: bool) -> usize {
    if quick { 20 } else { 100 }
}

/// `base` as `alg` runs it: IADRL and GAIL keep every demonstration term; PPO has no
/// demonstrations; BC is the paper's baseline, the fit to τ_E alone (DAgger would make it
/// another algorithm).
pub fn for_algorithm(base: &ExperimentConfig, alg: rl::Algorithm) -> ExperimentConfig {
    let mut c = base.clone();
    c.algorithm = alg;
    c.name = format!("{}-{}", base.name, alg.name());
    if !alg.uses_discriminator() {
        c.bc.pretrain_updates = 0;
        c.bc.regularization = 0.0;
        c.bc.dagger_rows = 0;
    }
    c
}

/// `specs/paper.toml`: the paper's setting as the paper specifies it.
fn paper_spec() -> ExperimentConfig {
    ExperimentConfig::from_toml_str(include_str!("../../../../specs/paper.toml"))
        .expect("specs/paper.toml is validated by the tests")
}

/// One ablation per departure of `base` from what the paper specifies: IADRL, `base`'s budget
/// and first seed, that one departure reverted to the paper's value; and the paper's setting as
/// specified (`specs/paper.toml`) on the same budget. `(name, what changed, config)`.
fn ablations(base: &ExperimentConfig) -> Vec<(&'static str, &'static str, ExperimentConfig)> {
    let paper = paper_spec();
    let with = |name: &str, f: &dyn Fn(&mut ExperimentConfig)| {
        let mut c = base.clone();
        f(&mut c);
        c.name = format!("{}-{name}", base.name);
        c
    };
    let mut spec = paper_spec();
    spec.budget_env_steps = base.budget_env_steps;
    spec.seed = base.seed;
    spec.eval_interval = base.eval_interval;
    // Checkpoints at the comparison's interval, so that `--resume` goes on from them.
    spec.checkpoint_interval = base.checkpoint_interval;
    spec.name = format!("{}-paper", base.name);
    // The two with the paper's 3 × 512 networks first: they take most of the hours, and the
    // runs are started in this order.
    vec![
        (
            "paper-networks",
            "the paper's networks: policy and critic 3 × 512, D 2 × 128",
            with("paper-networks", &|c| c.networks = paper.networks.clone()),
        ),
        (
            "paper",
            "every departure reverted: `specs/paper.toml` (the paper's networks, ML-Agents' PPO settings, no hint, no BC terms), same budget",
            spec,
        ),
        (
            "no-route-hint",
            "`env.sensors.route_hint = false`",
            with("no-route-hint", &|c| c.env.sensors.route_hint = false),
        ),
        (
            "no-dagger",
            "`bc.dagger_rows = 0` (the BC term sees τ_E only)",
            with("no-dagger", &|c| c.bc.dagger_rows = 0),
        ),
        (
            "no-bc-term",
            "`bc.regularization = 0` (no BC term in the PPO loss; DAgger's labels then go unused)",
            with("no-bc-term", &|c| {
                c.bc.regularization = 0.0;
                c.bc.dagger_rows = 0;
            }),
        ),
        (
            "20-hz",
            "decisions at the paper's 20 Hz sensor rate: `env.dt = 0.05`, `env.substeps = 1`, `env.max_steps = 3000` (the same 150 s)",
            with("20-hz", &|c| {
                c.env.dt = paper.env.dt;
                c.env.substeps = paper.env.substeps;
                c.env.max_steps = paper.env.max_steps;
            }),
        ),
        (
            "no-warm-start",
            "`bc.pretrain_updates = 0`",
            with("no-warm-start", &|c| c.bc.pretrain_updates = 0),
        ),
        (
            "learned-sigma",
            "σ learned from log σ₀ = 0 (`ppo.init_log_std = 0`, `final_log_std` unset)",
            with("learned-sigma", &|c| {
                c.ppo.init_log_std = paper.ppo.init_log_std;
                c.ppo.final_log_std = paper.ppo.final_log_std;
            }),
        ),
    ]
}

/// The Fig. 12 two-target task as shipped in `specs/quick.toml` (fixed start, τ_E recorded on
/// the task, BC warm start for the algorithms that learn from τ_E), with `alg` swapped in.
pub fn task_config(alg: rl::Algorithm, quick: bool) -> ExperimentConfig {
    let quick_spec = ExperimentConfig::from_toml_str(include_str!("../../../../specs/quick.toml"))
        .expect("specs/quick.toml is validated by the tests");
    let mut c = for_algorithm(&quick_spec, alg);
    c.checkpoint_interval = 0;
    if quick {
        // Enough for IADRL's first 95 % (≈ 100–150k env steps, BENCHMARKS.md) within 5 min.
        c.budget_env_steps = 200_000;
    }
    c
}

/// One algorithm trained on the Fig. 12 task itself.
struct TaskResult {
    alg: rl::Algorithm,
    run: Outcome,
    /// Trials of the path test whose UAV rode ≥ 2 m docked, then flew; trials.
    path_pattern: (usize, usize),
}

/// One IADRL policy of the comparison in the Fig. 12 path test.
struct PathResult {
    seed: u64,
    /// Trials that reached both targets.
    both: usize,
    /// Trials whose UAV rode ≥ 2 m docked before its first flight; trials.
    ride_then_fly: (usize, usize),
}

/// The comparison's run of `alg` on `seed`.
struct Run {
    alg: rl::Algorithm,
    seed: u64,
    out: Outcome,
}

/// What `coalition reproduce` was asked for.
#[derive(Clone, Debug)]
pub struct Options {
    /// The ≤ 5-minute variant.
    pub quick: bool,
    /// Output directory for runs, plots and `REPRODUCTION.md`.
    pub out: PathBuf,
    /// Training processes at once (each on one compute thread).
    pub processes: usize,
    /// The `coalition` executable the runs are started with (`train`, `eval`).
    pub exe: PathBuf,
    /// Take over the runs an earlier, interrupted reproduction into `out` finished.
    pub resume: bool,
    /// Also run one ablation per departure (hours: the paper's networks are most of it).
    pub ablations: bool,
}

impl Options {
    /// Whether the ablations run: asked for, and never with `--quick`.
    fn runs_ablations(&self) -> bool {
        self.ablations && !self.quick
    }

    /// The command line that asks for this reproduction, as the report quotes it.
    fn command(&self) -> String {
        let mut c = String::from("coalition reproduce");
        for (on, flag) in [
            (self.quick, " --quick"),
            (self.runs_ablations(), " --ablations"),
            (self.resume, " --resume"),
        ] {
            if on {
                c.push_str(flag);
            }
        }
        c + " --out DIR"
    }
}

/// Runs the comparison, the Fig. 12 task and, if asked, the ablations, and writes
/// `REPRODUCTION.md` with its plots; the report's path.
pub fn reproduce(a: &Options) -> anyhow::Result<PathBuf> {
    let base = comparison_config(a.quick);
    let started = std::time::Instant::now();
    fs::create_dir_all(a.out.join("plots"))?;
    let algs = [
        rl::Algorithm::Iadrl,
        rl::Algorithm::Ppo,
        rl::Algorithm::Gail,
        rl::Algorithm::Bc,
    ];
    let episodes = eval_episodes(a.quick);
    // The ablations, the comparison and the Fig. 12 task, longest first so that the two
    // processes finish together: the comparison by algorithm, IADRL's runs the longest and
    // PPO's the shortest (docs/reproduction).
    let mut jobs = Vec::new();
    let ablations = if a.runs_ablations() {
        ablations(&base)
    } else {
        Vec::new()
    };
    for (name, _, cfg) in &ablations {
        jobs.push(Job {
            label: format!("ablation {name}"),
            cfg: cfg.clone(),
            dir: a.out.join("runs").join(format!("ablation_{name}")),
            episodes,
            complex: false,
        });
    }
    for alg in BY_LENGTH {
        for &seed in &seeds(a.quick) {
            let mut cfg = for_algorithm(&base, alg);
            cfg.seed = seed;
            jobs.push(Job {
                label: format!("{} seed {seed}", alg.name()),
                cfg,
                dir: a
                    .out
                    .join("runs")
                    .join(format!("{}_seed{seed}", alg.name())),
                episodes,
                complex: true,
            });
        }
    }
    for alg in algs {
        jobs.push(Job {
            label: format!("task {}", alg.name()),
            cfg: task_config(alg, a.quick),
            dir: a.out.join("runs").join(format!("task_{}", alg.name())),
            episodes: 20,
            complex: false,
        });
    }
    let processes = a.processes.max(1);
    let outcomes = run_jobs(&a.exe, &jobs, processes, a.resume)?;
    let reused = outcomes.iter().filter(|o| o.reused).count();
    let trained = outcomes.len() - reused;
    let run_secs = outcomes.iter().map(|o| o.seconds).sum();
    let mut outcomes = outcomes.into_iter();
    let mut ablated = Vec::new();
    for (name, what, _) in &ablations {
        ablated.push((*name, *what, outcomes.next().expect("one per job")));
    }
    let mut runs = Vec::new();
    for alg in BY_LENGTH {
        for &seed in &seeds(a.quick) {
            let out = outcomes.next().expect("one per job");
            runs.push(Run { alg, seed, out });
        }
    }
    // The report's order: seed by seed, the paper's order of algorithms within each.
    runs.sort_by_key(|r| (r.seed, algs.iter().position(|&g| g == r.alg)));
    let mut task = Vec::new();
    for alg in algs {
        let run = outcomes.next().expect("one per job");
        let policy = a
            .out
            .join("runs")
            .join(format!("task_{}", alg.name()))
            .join(POLICY);
        let (svg, counts) = path_test_svg(
            &policy,
            &format!("Fig. 12 task, trained on it: {}", alg.name().to_uppercase()),
        )?;
        fs::write(
            a.out
                .join("plots")
                .join(format!("fig12_task_paths_{}.svg", alg.name())),
            svg,
        )?;
        task.push(TaskResult {
            alg,
            run,
            path_pattern: (counts.rode_then_flew, counts.trials),
        });
    }
    // The Fig. 12 path test with each IADRL policy of the comparison (trained on random targets,
    // never on this task).
    let mut paths = Vec::new();
    for r in runs.iter().filter(|r| r.alg == rl::Algorithm::Iadrl) {
        let policy = a
            .out
            .join("runs")
            .join(format!("iadrl_seed{}", r.seed))
            .join(POLICY);
        let (svg, counts) = path_test_svg(
            &policy,
            &format!(
                "Fig. 12, IADRL trained on the paper's setting, seed {}",
                r.seed
            ),
        )?;
        fs::write(
            a.out
                .join("plots")
                .join(format!("fig12_paths_iadrl_seed{}.svg", r.seed)),
            svg,
        )?;
        paths.push(PathResult {
            seed: r.seed,
            both: counts.both,
            ride_then_fly: (counts.rode_then_flew, counts.trials),
        });
    }
    write_plots(&a.out, &runs, &task)?;
    let history = Invocation {
        command: a.command(),
        wall_secs: started.elapsed().as_secs_f64(),
        trained,
        reused,
    }
    .append_to(&a.out)?;
    let timing = Timing { run_secs, history };
    let mut md = report(&base, a.quick, &runs, &paths, &timing, processes);
    md.push_str(&ablation_report(&base, &runs, &ablated));
    md.push_str(&task_report(a.quick, &task));
    let path = a.out.join("REPRODUCTION.md");
    fs::write(&path, md)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_quotes_the_command_that_was_asked_for() {
        let mut o = Options {
            quick: false,
            out: PathBuf::from("x"),
            processes: 2,
            exe: PathBuf::from("coalition"),
            resume: true,
            ablations: true,
        };
        assert_eq!(
            o.command(),
            "coalition reproduce --ablations --resume --out DIR"
        );
        // `--quick` runs no ablation, whatever else is asked.
        (o.quick, o.resume) = (true, false);
        assert_eq!(o.command(), "coalition reproduce --quick --out DIR");
    }

    #[test]
    fn departures_list_exactly_the_fields_that_differ_from_the_defaults() {
        let default = ExperimentConfig::default();
        assert!(departures(&default, &default).is_empty());
        let d = departures(&default, &task_config(rl::Algorithm::Iadrl, false));
        let get = |k: &str| {
            d.iter()
                .find(|x| x.0 == k)
                .map(|x| (x.1.as_str(), x.2.as_str()))
        };
        assert_eq!(get("beta"), Some(("0.1", "0.5")));
        assert_eq!(get("bc.regularization"), Some(("0.0", "10.0")));
        assert_eq!(get("ppo.final_log_std"), Some(("(unset)", "-1.5")));
        assert_eq!(get("name"), None);
        assert_eq!(get("ppo.gamma"), None, "unchanged fields are not listed");
        // PPO and BC run without the BC terms.
        let ppo = departures(&default, &task_config(rl::Algorithm::Ppo, false));
        assert!(
            !ppo.iter().any(|x| x.0 == "bc.pretrain_updates"
                || x.0 == "bc.regularization"
                || x.0 == "bc.dagger_rows"),
            "{ppo:?}"
        );
    }

    #[test]
    fn the_comparison_keeps_the_papers_setting_and_each_ablation_reverts_one_departure() {
        let base = comparison_config(false);
        assert_eq!(base.env.coalitions, 5);
        assert_eq!(base.beta, 0.1);
        assert_eq!(
            base.dataset,
            ExperimentConfig::default().dataset,
            "the paper's τ_E"
        );
        for alg in [rl::Algorithm::Ppo, rl::Algorithm::Bc] {
            let c = for_algorithm(&base, alg);
            assert_eq!(
                (c.bc.pretrain_updates, c.bc.regularization, c.bc.dagger_rows),
                (0, 0.0, 0)
            );
            c.validate().unwrap();
        }
        let paper = paper_spec();
        let spec: std::collections::BTreeSet<_> =
            departures(&paper, &base).into_iter().map(|d| d.0).collect();
        for (name, _, c) in ablations(&base) {
            c.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(
                c.budget_env_steps, base.budget_env_steps,
                "{name}: same budget"
            );
            let left: std::collections::BTreeSet<_> =
                departures(&paper, &c).into_iter().map(|d| d.0).collect();
            let reverted: Vec<_> = spec.difference(&left).collect();
            assert!(!reverted.is_empty(), "{name} reverts nothing");
        }
    }
}
