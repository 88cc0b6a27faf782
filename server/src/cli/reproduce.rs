//! `coalition reproduce`: the paper's comparison (IADRL, PPO, GAIL, BC on the paper's setting
//! with the departures of `specs/paper-dagger.toml`, several seeds), one ablation per departure,
//! the Fig. 12 path test and the `complex` layout with the comparison's own IADRL policies, and
//! the Fig. 12 task trained on itself — written up as `REPRODUCTION.md` with plots, each claim
//! of the paper marked from the numbers of the run that wrote it.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use coalition_worker::rl::{self, EpisodeSummary, ExperimentConfig, keys, plot};

use super::train_cmds::{
    METRICS, POLICY, ReproduceArgs, path_test_svg, path_test_trials, read_metrics, smooth,
};

/// Evaluation seed of every deterministic evaluation: no training run uses it.
const EVAL_SEED: u64 = 999;

/// The comparison's spec: `specs/paper-dagger.toml`, or a cut of it that fits ≤ 5 min.
pub fn comparison_config(quick: bool) -> ExperimentConfig {
    let mut c = ExperimentConfig::from_toml_str(include_str!("../../../specs/paper-dagger.toml"))
        .expect("specs/paper-dagger.toml is validated by the tests");
    c.checkpoint_interval = 0;
    if quick {
        c.budget_env_steps = 250_000;
        c.eval_interval = 0;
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
    ExperimentConfig::from_toml_str(include_str!("../../../specs/paper.toml"))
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
    spec.checkpoint_interval = 0;
    spec.name = format!("{}-paper", base.name);
    vec![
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
    ]
}

/// One training run and its deterministic evaluations.
struct Job {
    label: String,
    cfg: ExperimentConfig,
    dir: PathBuf,
    episodes: usize,
    /// Also evaluate on the `complex` layout.
    complex: bool,
}

/// What a [`Job`] produced.
struct Outcome {
    metrics: Metrics,
    eval: EpisodeSummary,
    complex: Option<EpisodeSummary>,
    seconds: f64,
}

impl Outcome {
    /// Mean over the last 20 % of iterations of a training metric (NaN when never logged).
    fn tail(&self, key: &str) -> f64 {
        last_mean(&self.metrics, key, 0.2).map_or(f64::NAN, |v| v.0)
    }
}

/// Runs `jobs`, `processes` at a time, each as `coalition train` and `coalition eval` child
/// processes on one compute thread: whole runs side by side use the cores better than one
/// run's gradient shards, and one failure names its run. Outcomes in the order of `jobs`.
fn run_jobs(jobs: &[Job], processes: usize) -> anyhow::Result<Vec<Outcome>> {
    let exe = std::env::current_exe()?;
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<Outcome>>>> =
        Mutex::new(jobs.iter().map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..processes.max(1) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(job) = jobs.get(k) else { break };
                    let r = run_job(&exe, job);
                    results.lock().expect("no panics while held")[k] = Some(r);
                }
            });
        }
    });
    let results = results.into_inner().expect("no panics while held");
    jobs.iter()
        .zip(results)
        .map(|(j, r)| {
            r.unwrap_or_else(|| Err(anyhow::anyhow!("not run")))
                .map_err(|e| e.context(format!("run {}", j.label)))
        })
        .collect()
}

fn run_job(exe: &Path, job: &Job) -> anyhow::Result<Outcome> {
    // A fresh run every time: the report describes one uninterrupted run per job.
    let _ = fs::remove_dir_all(&job.dir);
    fs::create_dir_all(&job.dir)?;
    let spec = job.dir.join("spec.toml");
    fs::write(&spec, job.cfg.to_toml_string())?;
    eprintln!("== {} ({} env steps)", job.label, job.cfg.budget_env_steps);
    let started = std::time::Instant::now();
    let log = fs::File::create(job.dir.join("train.log"))?;
    let status = Command::new(exe)
        .args(["train", "--quiet", "--config"])
        .arg(&spec)
        .arg("--out")
        .arg(&job.dir)
        .args(["--threads", "1"])
        .stdout(log.try_clone()?)
        .stderr(log)
        .status()?;
    anyhow::ensure!(
        status.success(),
        "training failed ({status}); see {}",
        job.dir.join("train.log").display()
    );
    let seconds = started.elapsed().as_secs_f64();
    let policy = job.dir.join(POLICY);
    let eval = |layout: &str| -> anyhow::Result<EpisodeSummary> {
        let out = Command::new(exe)
            .arg("eval")
            .arg("--policy")
            .arg(&policy)
            .args(["--layout", layout, "--json", "--episodes"])
            .arg(job.episodes.to_string())
            .arg("--seed")
            .arg(EVAL_SEED.to_string())
            .output()?;
        anyhow::ensure!(
            out.status.success(),
            "evaluation on {layout} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Ok(serde_json::from_slice(&out.stdout)?)
    };
    Ok(Outcome {
        metrics: read_metrics(&job.dir.join(METRICS))?,
        eval: eval("simple")?,
        complex: if job.complex {
            Some(eval("complex")?)
        } else {
            None
        },
        seconds,
    })
}

/// Mean and the half-width of its 95 % confidence interval (Student's t) over seeds; the
/// half-width is NaN for one seed.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Interval {
    mean: f64,
    half: f64,
}

impl Interval {
    fn of(xs: &[f64]) -> Self {
        let n = xs.len();
        let mean = xs.iter().sum::<f64>() / n.max(1) as f64;
        if n < 2 {
            return Self {
                mean,
                half: f64::NAN,
            };
        }
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        // Two-sided 97.5 % quantiles of Student's t for 1–10 degrees of freedom.
        const T: [f64; 10] = [
            12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
        ];
        let t = T.get(n - 2).copied().unwrap_or(1.96);
        Self {
            mean,
            half: t * (var / n as f64).sqrt(),
        }
    }
    // `f64::max` drops a NaN: one seed's interval is its mean.
    fn lo(&self) -> f64 {
        self.mean - self.half.max(0.0)
    }
    fn hi(&self) -> f64 {
        self.mean + self.half.max(0.0)
    }
    /// `0.93 ± 0.05`, or `0.93` for one seed; `{p}` digits.
    fn show(&self, p: usize) -> String {
        if self.half.is_nan() {
            format!("{:.p$}", self.mean)
        } else {
            format!("{:.p$} ± {:.p$}", self.mean, self.half)
        }
    }
}

/// Trials (of the recorded path test) whose UAV first rides ≥ 2 m docked and later flies.
fn ride_then_fly(policy: &Path) -> anyhow::Result<(usize, usize)> {
    let rep = path_test_trials(policy)?;
    let mut n = 0;
    for e in &rep.episodes {
        let pts = e.trajectory.clone().unwrap_or_default();
        let Some(first_air) = pts.iter().position(|p| p[6] < 0.5) else {
            continue;
        };
        let (a, b) = (pts[0], pts[first_air]);
        let ride = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        if ride >= 2.0 {
            n += 1;
        }
    }
    Ok((n, rep.episodes.len()))
}

fn last_mean(m: &Metrics, key: &str, frac: f64) -> Option<(f64, f64)> {
    let v = m.get(key)?;
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() as f64 * frac).ceil() as usize).clamp(1, v.len());
    let tail: Vec<f64> = v[v.len() - k..].iter().map(|p| p.1).collect();
    let mean = tail.iter().sum::<f64>() / k as f64;
    let sd = (tail.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / k as f64).sqrt();
    Some((mean, sd))
}

/// The Fig. 12 two-target task as shipped in `specs/quick.toml` (fixed start, τ_E recorded on
/// the task, BC warm start for the algorithms that learn from τ_E), with `alg` swapped in.
pub fn task_config(alg: rl::Algorithm, quick: bool) -> ExperimentConfig {
    let quick_spec = ExperimentConfig::from_toml_str(include_str!("../../../specs/quick.toml"))
        .expect("specs/quick.toml is validated by the tests");
    let mut c = for_algorithm(&quick_spec, alg);
    c.checkpoint_interval = 0;
    if quick {
        // Enough for IADRL's first 95 % (≈ 100–150k env steps, BENCHMARKS.md) within 5 min.
        c.budget_env_steps = 200_000;
    }
    c
}

/// Metrics of one run by key, `(env step, value)` in order.
type Metrics = std::collections::BTreeMap<String, Vec<(f64, f64)>>;

/// One learning curve per run for `key`, labelled by algorithm, smoothed over 5 iterations.
fn curves<'a>(
    runs: impl Iterator<Item = (rl::Algorithm, &'a Metrics)>,
    key: &str,
) -> Vec<plot::Series> {
    runs.filter_map(|(alg, m)| {
        m.get(key).map(|p| plot::Series {
            label: alg.name().to_uppercase(),
            points: smooth(p, 5),
        })
    })
    .collect()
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

pub fn reproduce(a: &ReproduceArgs) -> anyhow::Result<()> {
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
    // The comparison, the ablations and the Fig. 12 task, longest first so that the two
    // processes finish together.
    let mut jobs = Vec::new();
    let ablations = if a.quick {
        Vec::new()
    } else {
        ablations(&base)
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
    for &seed in &seeds(a.quick) {
        for alg in algs {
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
    let processes = a.threads.max(1);
    let mut outcomes = run_jobs(&jobs, processes)?.into_iter();
    let mut ablated = Vec::new();
    for (name, what, _) in &ablations {
        ablated.push((*name, *what, outcomes.next().expect("one per job")));
    }
    let mut runs = Vec::new();
    for &seed in &seeds(a.quick) {
        for alg in algs {
            let out = outcomes.next().expect("one per job");
            runs.push(Run { alg, seed, out });
        }
    }
    let mut task = Vec::new();
    for alg in algs {
        let run = outcomes.next().expect("one per job");
        let policy = a
            .out
            .join("runs")
            .join(format!("task_{}", alg.name()))
            .join(POLICY);
        let (svg, _) = path_test_svg(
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
            path_pattern: ride_then_fly(&policy)?,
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
        let (svg, summary) = path_test_svg(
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
            both: (summary.completion_rate * summary.episodes as f64).round() as usize,
            ride_then_fly: ride_then_fly(&policy)?,
        });
    }
    write_plots(&a.out, &runs, &task)?;
    let mut md = report(
        &base,
        a.quick,
        &runs,
        &paths,
        started.elapsed().as_secs_f64(),
        processes,
    );
    md.push_str(&ablation_report(&base, &runs, &ablated));
    md.push_str(&task_report(a.quick, &task));
    fs::write(a.out.join("REPRODUCTION.md"), md)?;
    println!("{}", a.out.join("REPRODUCTION.md").display());
    Ok(())
}

/// Figures 5, 8, 9, 10, 11 (first seed's training curves, smoothed over 5 iterations) and the
/// Fig. 12 task's completion curves.
fn write_plots(out: &Path, runs: &[Run], task: &[TaskResult]) -> anyhow::Result<()> {
    let first = runs.first().map_or(0, |r| r.seed);
    let curve = |key: &str| {
        curves(
            runs.iter()
                .filter(|r| r.seed == first)
                .map(|r| (r.alg, &r.out.metrics)),
            key,
        )
    };
    let figs: Vec<(&str, &str, &str, Vec<plot::Series>)> = vec![
        (
            "fig05_return.svg",
            "Fig. 5: accumulated (episode) reward",
            "return",
            curve(keys::EPISODIC_RETURN),
        ),
        (
            "fig08_completion.svg",
            "Fig. 8: task completion rate",
            "completion",
            curve(keys::COMPLETION_RATE),
        ),
        (
            "fig09_steps.svg",
            "Fig. 9: steps per episode",
            "steps",
            curve(keys::EPISODIC_LENGTH),
        ),
        (
            "fig10_collisions.svg",
            "Fig. 10: collisions per episode",
            "collisions",
            curve(keys::COLLISIONS_TOTAL),
        ),
        (
            "fig08_task_completion.svg",
            "Fig. 12 task, trained on it: completion rate",
            "completion",
            curves(
                task.iter().map(|r| (r.alg, &r.run.metrics)),
                keys::COMPLETION_RATE,
            ),
        ),
    ];
    for (f, t, y, s) in figs {
        fs::write(
            out.join("plots").join(f),
            plot::line_chart(t, "env steps", y, &s),
        )?;
    }
    if let Some(r) = runs
        .iter()
        .find(|r| r.alg == rl::Algorithm::Iadrl && r.seed == first)
    {
        let s: Vec<plot::Series> = [
            (keys::COLLISIONS_TOTAL, "total"),
            (keys::COLLISIONS_UGV, "UGV"),
            (keys::COLLISIONS_UAV, "UAV"),
        ]
        .iter()
        .filter_map(|(k, l)| {
            r.out.metrics.get(*k).map(|p| plot::Series {
                label: l.to_string(),
                points: smooth(p, 5),
            })
        })
        .collect();
        fs::write(
            out.join("plots").join("fig11_collisions_ugv_uav.svg"),
            plot::line_chart(
                "Fig. 11: IADRL collisions, UGV vs UAV",
                "env steps",
                "collisions",
                &s,
            ),
        )?;
    }
    Ok(())
}

fn yes(b: bool) -> &'static str {
    if b { "**held**" } else { "**did not hold**" }
}

/// A claim's verdict from intervals: held, refuted, or neither at this number of seeds.
fn verdict(held: bool, refuted: bool, seeds: usize) -> String {
    match (held, refuted) {
        (true, _) => "**held**".into(),
        (false, true) => "**did not hold**".into(),
        (false, false) => format!("**not resolved** by the 95 % intervals of {seeds} seed(s)"),
    }
}

/// The comparison: per seed, over seeds, and each claim of the paper.
fn report(
    base: &ExperimentConfig,
    quick: bool,
    runs: &[Run],
    paths: &[PathResult],
    secs: f64,
    processes: usize,
) -> String {
    use std::fmt::Write as _;
    let seeds: Vec<u64> = seeds(quick);
    let n = seeds.len();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Reproduction of the IADRL paper's comparison
"
    );
    let _ = writeln!(
        s,
        "Generated by `coalition reproduce{} --out DIR` (this file is its output, not edited), in {:.0} s on this machine, {processes} training processes at a time. \
         The paper's setting with the departures of `specs/paper-dagger.toml`: {} coalitions per world, {} worlds, layout `simple`, targets {} per coalition (random, as are the spawns), `max_steps` {}, networks policy {}×{}, critic {}×{}, D {}×{}, β = {}, \
         budget **{} env steps per run**, training seeds {:?} (the first ones, none chosen for its result), τ_E: {} scripted demonstrations per Fig. 4 scenario. \
         Every evaluation: the deterministic policy, {} episodes on evaluation seed {EVAL_SEED} (never used in training).\n",
        if quick { " --quick" } else { "" },
        secs,
        base.env.coalitions,
        base.num_worlds,
        base.env.targets.num_targets(),
        base.env.max_steps,
        base.networks.policy.layers,
        base.networks.policy.units,
        base.networks.critic.layers,
        base.networks.critic.units,
        base.networks.discriminator.layers,
        base.networks.discriminator.units,
        base.beta,
        base.budget_env_steps,
        seeds,
        base.dataset.episodes_per_scenario,
        eval_episodes(quick),
    );
    let _ = writeln!(
        s,
        "Fields of IADRL's spec that differ from `specs/paper.toml`, the paper's setting as the paper gives it (where the paper is silent, the spec defaults: DESIGN.md §4). GAIL differs only in `algorithm`; PPO and BC run without `bc.pretrain_updates`, `bc.regularization` and `bc.dagger_rows` (PPO has no demonstrations; BC is the paper's fit to τ_E alone). Each departure from what the paper specifies is ablated below.\n\n{}",
        departures_table(&paper_spec(), "`specs/paper.toml`", base)
    );
    let row = |label: String, r: &Outcome| {
        let c = r.complex.clone().unwrap_or_default();
        format!(
            "| {label} | {:.2} | {:.1} | {:.0} | {:.2} | {:.0} | {:.1} | {:.2} / {:.2} | {:.2} | {:.0} | {:.0} s |",
            r.tail(keys::COMPLETION_RATE),
            r.tail(keys::EPISODIC_RETURN),
            r.tail(keys::EPISODIC_LENGTH),
            r.eval.completion_rate,
            r.eval.mean_steps,
            r.eval.mean_return,
            r.eval.collisions_ugv,
            r.eval.collisions_uav,
            c.completion_rate,
            c.mean_steps,
            r.seconds
        )
    };
    let header = "| run | train completion | train return | train steps | eval completion | eval steps | eval return | eval collisions UGV / UAV | complex completion | complex steps | run time |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |";
    let _ = writeln!(
        s,
        "## Every run\n\n*Train* columns: the last 20 % of iterations (stochastic policy, the paper's measure). *Eval*: the deterministic policy; *complex*: the same policy on the Fig. 13 layout. Steps count every episode, a timed-out one as `max_steps`.\n\n{header}"
    );
    for r in runs {
        let _ = writeln!(
            s,
            "{}",
            row(
                format!("{} seed {}", r.alg.name().to_uppercase(), r.seed),
                &r.out
            )
        );
    }
    // Intervals over seeds of one algorithm's figure.
    let algs = [
        rl::Algorithm::Iadrl,
        rl::Algorithm::Ppo,
        rl::Algorithm::Gail,
        rl::Algorithm::Bc,
    ];
    let over = |alg: rl::Algorithm, f: &dyn Fn(&Outcome) -> f64| {
        let xs: Vec<f64> = runs
            .iter()
            .filter(|r| r.alg == alg)
            .map(|r| f(&r.out))
            .collect();
        Interval::of(&xs)
    };
    let train_c = |r: &Outcome| r.tail(keys::COMPLETION_RATE);
    let train_r = |r: &Outcome| r.tail(keys::EPISODIC_RETURN);
    let train_sd =
        |r: &Outcome| last_mean(&r.metrics, keys::EPISODIC_RETURN, 0.2).map_or(f64::NAN, |v| v.1);
    let eval_c = |r: &Outcome| r.eval.completion_rate;
    let eval_steps = |r: &Outcome| r.eval.mean_steps;
    let eval_coll = |r: &Outcome| r.eval.collisions_ugv + r.eval.collisions_uav;
    let complex_c = |r: &Outcome| r.complex.as_ref().map_or(f64::NAN, |c| c.completion_rate);
    let complex_steps = |r: &Outcome| r.complex.as_ref().map_or(f64::NAN, |c| c.mean_steps);
    let _ = writeln!(
        s,
        "\n## Over seeds\n\nMean ± the half-width of its 95 % confidence interval (Student's t, {n} seed(s); one seed has no interval).\n\n| algorithm | train completion | train return | eval completion | eval steps | eval collisions | complex completion | complex steps |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for alg in algs {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            alg.name().to_uppercase(),
            over(alg, &train_c).show(2),
            over(alg, &train_r).show(1),
            over(alg, &eval_c).show(2),
            over(alg, &eval_steps).show(0),
            over(alg, &eval_coll).show(2),
            over(alg, &complex_c).show(2),
            over(alg, &complex_steps).show(0),
        );
    }
    let first = seeds.first().copied().unwrap_or(1);
    let _ = writeln!(
        s,
        "\nPlots (seed {first}): [Fig. 5](plots/fig05_return.svg), [Fig. 8](plots/fig08_completion.svg), [Fig. 9](plots/fig09_steps.svg), [Fig. 10](plots/fig10_collisions.svg), [Fig. 11](plots/fig11_collisions_ugv_uav.svg), Fig. 12: {}.\n\n![Fig. 5](plots/fig05_return.svg)\n\n![Fig. 8](plots/fig08_completion.svg)\n\n![Fig. 12 IADRL](plots/fig12_paths_iadrl_seed{first}.svg)\n",
        paths
            .iter()
            .map(|p| format!(
                "[IADRL seed {}](plots/fig12_paths_iadrl_seed{}.svg)",
                p.seed, p.seed
            ))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let _ = writeln!(
        s,
        "## The paper's claims, checked against these numbers\n\nA claim *held* when the 95 % intervals over seeds support it, *did not hold* when they contradict it, and is *not resolved* otherwise.\n"
    );
    let (i, p, g, b) = (
        rl::Algorithm::Iadrl,
        rl::Algorithm::Ppo,
        rl::Algorithm::Gail,
        rl::Algorithm::Bc,
    );
    let others = [p, g, b];
    // IADRL's figure above (`higher`) or below every one of `against`: held when its interval
    // clears each of theirs that way, refuted when one of theirs clears IADRL's the other way.
    let ranks_first = |f: &dyn Fn(&Outcome) -> f64, against: &[rl::Algorithm], higher: bool| {
        let x = over(i, f);
        let (beats, loses) = against.iter().fold((true, false), |(all, any), &o| {
            let y = over(o, f);
            let (above, below) = (x.lo() > y.hi(), x.hi() < y.lo());
            if higher {
                (all && above, any || below)
            } else {
                (all && below, any || above)
            }
        });
        verdict(beats, loses, n)
    };
    let (ir, sd) = (over(i, &train_r), over(i, &train_sd));
    let _ = writeln!(
        s,
        "1. *IADRL has the highest accumulated reward (Fig. 5)* (training return, last 20 %): {}: IADRL {}, PPO {}, GAIL {}, BC {}. *And the most stable* (spread of the return over the last 20 %, against GAIL and BC): {}: IADRL ± {}, GAIL ± {}, BC ± {}.",
        ranks_first(&train_r, &others, true),
        ir.show(1),
        over(p, &train_r).show(1),
        over(g, &train_r).show(1),
        over(b, &train_r).show(1),
        ranks_first(&train_sd, &[g, b], false),
        sd.show(1),
        over(g, &train_sd).show(1),
        over(b, &train_sd).show(1),
    );
    let pc = over(p, &eval_c);
    let _ = writeln!(
        s,
        "2. *PPO's completion rate stays ≈ 0 (Fig. 6)* (≤ 0.05): {}: PPO evaluation completion {}, training {}.",
        verdict(pc.hi() <= 0.05, pc.lo() > 0.05, n),
        pc.show(2),
        over(p, &train_c).show(2)
    );
    let (ic, it) = (over(i, &eval_c), over(i, &train_c));
    let _ = writeln!(
        s,
        "3. *IADRL's completion rate converges to 1 (Fig. 8)* (≥ 0.9, training and deterministic): {}: evaluation {}, training {}.",
        verdict(
            ic.lo() >= 0.9 && it.lo() >= 0.9,
            ic.hi() < 0.9 || it.hi() < 0.9,
            n
        ),
        ic.show(2),
        it.show(2)
    );
    let ist = over(i, &eval_steps);
    let _ = writeln!(
        s,
        "4. *IADRL needs the fewest steps per episode (Fig. 9)* (evaluation, against GAIL and BC): {}: IADRL {}, GAIL {}, BC {}, PPO {}.",
        ranks_first(&eval_steps, &[g, b], false),
        ist.show(0),
        over(g, &eval_steps).show(0),
        over(b, &eval_steps).show(0),
        over(p, &eval_steps).show(0)
    );
    let ico = over(i, &eval_coll);
    let (ugv, uav) = (
        over(i, &|r: &Outcome| r.eval.collisions_ugv),
        over(i, &|r: &Outcome| r.eval.collisions_uav),
    );
    let _ = writeln!(
        s,
        "5. *IADRL has the fewest collisions (Fig. 10)* (evaluation, per episode, against GAIL and BC): {}: IADRL {}, GAIL {}, BC {}. *UGV collisions dominate UAV ones (Fig. 11)*: {}: IADRL UGV {}, UAV {}.",
        ranks_first(&eval_coll, &[g, b], false),
        ico.show(2),
        over(g, &eval_coll).show(2),
        over(b, &eval_coll).show(2),
        verdict(ugv.lo() > uav.hi(), ugv.hi() < uav.lo(), n),
        ugv.show(2),
        uav.show(2)
    );
    let trials = paths.first().map_or(0, |p| p.ride_then_fly.1);
    let path_ok = !paths.is_empty()
        && paths
            .iter()
            .all(|p| p.both * 5 >= 4 * trials && p.ride_then_fly.0 * 2 > trials);
    let _ = writeln!(
        s,
        "6. *In the two-target path test the UAV rides on the UGV, then flies (Fig. 12)*, with the IADRL policies above (trained on random targets, never on this task; held when every seed reaches both targets in ≥ 4 of {trials} trials and its UAV rides ≥ 2 m docked before its first flight in most): {}: {}.",
        yes(path_ok),
        paths
            .iter()
            .map(|p| format!(
                "seed {}: both targets in {}/{trials}, rode then flew in {}/{trials}",
                p.seed, p.both, p.ride_then_fly.0
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    let drop = over(i, &|r: &Outcome| eval_c(r) - complex_c(r));
    let _ = writeln!(
        s,
        "7. *On the complex layout performance drops only slightly, with more steps (Figs. 14–16)* (drop in completion ≤ 0.15): {}: IADRL completion simple {} → complex {} (drop {}); steps {} → {}.",
        verdict(
            ic.lo() > 0.5 && drop.hi() <= 0.15,
            ic.hi() <= 0.5 || drop.lo() > 0.15,
            n
        ),
        ic.show(2),
        over(i, &complex_c).show(2),
        drop.show(2),
        ist.show(0),
        over(i, &complex_steps).show(0)
    );
    s.push('\n');
    s
}

/// The ablations: IADRL with one departure reverted, against the spec's own run on that seed.
fn ablation_report(
    base: &ExperimentConfig,
    runs: &[Run],
    ablated: &[(&str, &str, Outcome)],
) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let Some(spec) = runs
        .iter()
        .find(|r| r.alg == rl::Algorithm::Iadrl && r.seed == base.seed)
    else {
        return s;
    };
    if ablated.is_empty() {
        return s;
    }
    let _ = writeln!(
        s,
        "## Ablations: one departure reverted at a time\n\nIADRL, seed {}, {} env steps each — the comparison's budget. *Train*: last 20 % of iterations; *eval*: the deterministic policy, as above.\n\n| run | what is reverted | train completion | eval completion | eval steps | eval return | eval collisions | run time |\n| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        base.seed, base.budget_env_steps
    );
    let row = |name: &str, what: &str, r: &Outcome| {
        format!(
            "| {name} | {what} | {:.2} | {:.2} | {:.0} | {:.1} | {:.2} | {:.0} s |",
            r.tail(keys::COMPLETION_RATE),
            r.eval.completion_rate,
            r.eval.mean_steps,
            r.eval.mean_return,
            r.eval.collisions_ugv + r.eval.collisions_uav,
            r.seconds
        )
    };
    let _ = writeln!(s, "{}", row("the spec", "nothing", &spec.out));
    for (name, what, r) in ablated {
        let _ = writeln!(s, "{}", row(name, what, r));
    }
    let _ = writeln!(s);
    for (name, _, r) in ablated {
        let _ = writeln!(
            s,
            "- `{name}`: deterministic completion {:.2} → {:.2} ({:+.2}), training completion {:.2} → {:.2}.",
            spec.out.eval.completion_rate,
            r.eval.completion_rate,
            r.eval.completion_rate - spec.out.eval.completion_rate,
            spec.out.tail(keys::COMPLETION_RATE),
            r.tail(keys::COMPLETION_RATE),
        );
    }
    s.push('\n');
    s
}

/// Every field of `cfg` whose value differs from `reference`'s, as `(dotted field, reference,
/// used)`, sorted: computed from the two configs, so the report's list of departures cannot
/// drift from what ran.
pub fn departures(
    reference: &ExperimentConfig,
    cfg: &ExperimentConfig,
) -> Vec<(String, String, String)> {
    fn flatten(
        prefix: &str,
        v: &toml::Value,
        out: &mut std::collections::BTreeMap<String, String>,
    ) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flatten(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let table = |c: &ExperimentConfig| {
        let mut out = std::collections::BTreeMap::new();
        if let Ok(v) = toml::Value::try_from(c) {
            flatten("", &v, &mut out);
        }
        out
    };
    let (default, used) = (table(reference), table(cfg));
    let keys: std::collections::BTreeSet<&String> = default.keys().chain(used.keys()).collect();
    let none = || "(unset)".to_string();
    keys.into_iter()
        .filter(|k| default.get(*k) != used.get(*k) && k.as_str() != "name")
        .map(|k| {
            (
                k.clone(),
                default.get(k).cloned().unwrap_or_else(none),
                used.get(k).cloned().unwrap_or_else(none),
            )
        })
        .collect()
}

/// The departures of `cfg` from `reference` (named `label` in the header) as a Markdown table.
fn departures_table(reference: &ExperimentConfig, label: &str, cfg: &ExperimentConfig) -> String {
    let mut s = format!("| field | {label} | used |\n| --- | --- | --- |\n");
    for (k, d, u) in departures(reference, cfg) {
        s.push_str(&format!("| `{k}` | `{d}` | `{u}` |\n"));
    }
    s
}

/// The Fig. 12 task section: each algorithm trained on the two-target task itself.
fn task_report(quick: bool, task: &[TaskResult]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let Some(first) = task.first() else {
        return s;
    };
    let cfg = task_config(first.alg, quick);
    let _ = writeln!(
        s,
        "## The Fig. 12 two-target task, trained on itself\n\n\
         Each algorithm also trains on the Fig. 12 task alone — one high target at (−5, −5, 5) above one low target at (−5, −5, 1), a fixed start in the aisle, one coalition, {} worlds, networks 2 × 64, `max_steps` {} — from `specs/quick.toml` with only the algorithm changed: τ_E is {} demonstrator episodes of this task, IADRL (β = {}) and GAIL start from a BC warm start of {} updates and keep a BC term of weight {} in their PPO loss, over τ_E and the latest {} states of their own that the demonstrator labelled (DAgger), PPO and BC do neither (PPO has no demonstrations; BC is only the fit to them); {} env steps each, seed {}. *Training* columns are the last 20 % of iterations (stochastic policy, the paper's measure); *eval* is the deterministic policy, 20 episodes.\n",
        cfg.num_worlds,
        cfg.env.max_steps,
        cfg.dataset.episodes_per_scenario,
        cfg.beta,
        cfg.bc.pretrain_updates,
        cfg.bc.regularization,
        cfg.bc.dagger_rows,
        cfg.budget_env_steps,
        cfg.seed
    );
    let _ = writeln!(
        s,
        "Departures of IADRL's spec on this task from the defaults (the paper's values where it \
         gives one); the per-seed ablation of `bc.regularization`, `bc.dagger_rows`, the worlds and the budget is \
         in BENCHMARKS.md (\"Every seed of `specs/quick.toml`\"):\n\n{}",
        departures_table(
            &ExperimentConfig::default(),
            "default (paper)",
            &task_config(rl::Algorithm::Iadrl, quick)
        )
    );
    let _ = writeln!(
        s,
        "| algorithm | training completion | training steps | training return | eval completion | eval steps | eval collisions UGV / UAV | UAV rode ≥ 2 m, then flew (of 5) | time |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    let f =
        |v: Option<(f64, f64)>| v.map_or("–".to_string(), |(m, sd)| format!("{m:.2} ± {sd:.2}"));
    let tail = |r: &TaskResult, k: &str| last_mean(&r.run.metrics, k, 0.2);
    for r in task {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.2} | {:.0} | {:.2} / {:.2} | {} | {:.0} s |",
            r.alg.name().to_uppercase(),
            f(tail(r, keys::COMPLETION_RATE)),
            f(tail(r, keys::EPISODIC_LENGTH)),
            f(tail(r, keys::EPISODIC_RETURN)),
            r.run.eval.completion_rate,
            r.run.eval.mean_steps,
            r.run.eval.collisions_ugv,
            r.run.eval.collisions_uav,
            r.path_pattern.0,
            r.run.seconds
        );
    }
    let _ = writeln!(
        s,
        "\nPlots: [completion](plots/fig08_task_completion.svg), paths: [IADRL](plots/fig12_task_paths_iadrl.svg), [GAIL](plots/fig12_task_paths_gail.svg), [BC](plots/fig12_task_paths_bc.svg), [PPO](plots/fig12_task_paths_ppo.svg).\n\n![task completion](plots/fig08_task_completion.svg)\n\n![Fig. 12 task IADRL](plots/fig12_task_paths_iadrl.svg)\n"
    );
    let get = |alg: rl::Algorithm| task.iter().find(|r| r.alg == alg);
    let (Some(i), Some(p), Some(g), Some(b)) = (
        get(rl::Algorithm::Iadrl),
        get(rl::Algorithm::Ppo),
        get(rl::Algorithm::Gail),
        get(rl::Algorithm::Bc),
    ) else {
        return s;
    };
    let m = |r: &TaskResult, k: &str| tail(r, k).map_or(f64::NAN, |v| v.0);
    let c = |r: &TaskResult| m(r, keys::COMPLETION_RATE);
    let st = |r: &TaskResult| m(r, keys::EPISODIC_LENGTH);
    let _ = writeln!(s, "Claims, on this task:\n");
    let _ = writeln!(
        s,
        "- *PPO's completion rate stays ≈ 0.* {}: PPO training completion {:.2}, eval {:.2}.",
        yes(c(p) <= 0.05 && p.run.eval.completion_rate <= 0.05),
        c(p),
        p.run.eval.completion_rate
    );
    let _ = writeln!(
        s,
        "- *IADRL's completion rate converges to 1.* Training: {} ({:.2}). Deterministic policy: {} ({:.2}; the spec anneals log σ so that the mean action must do the task — with a learned σ it flipped between 0 and 1, BENCHMARKS.md).",
        yes(c(i) >= 0.9),
        c(i),
        yes(i.run.eval.completion_rate >= 0.9),
        i.run.eval.completion_rate
    );
    let _ = writeln!(
        s,
        "- *IADRL needs the fewest steps per episode.* {}: training steps IADRL {:.0}, GAIL {:.0}, BC {:.0}, PPO {:.0}.",
        yes(st(i) <= st(g).min(st(b)).min(st(p))),
        st(i),
        st(g),
        st(b),
        st(p)
    );
    let _ = writeln!(
        s,
        "- *The UAV rides on the UGV, then flies.* {}: in {}/{} deterministic IADRL trials the UAV rode ≥ 2 m docked before its first flight (the start is ≈ 3 m from the targets).\n",
        yes(i.path_pattern.0 * 2 > i.path_pattern.1),
        i.path_pattern.0,
        i.path_pattern.1
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn intervals_use_students_t() {
        let i = Interval::of(&[1.0, 2.0, 3.0]);
        assert_eq!(i.mean, 2.0);
        assert!((i.half - 4.303 * (1.0f64 / 3.0).sqrt()).abs() < 1e-9);
        let one = Interval::of(&[0.5]);
        assert_eq!(
            (one.lo(), one.hi(), one.show(2)),
            (0.5, 0.5, "0.50".to_string())
        );
    }
}
