//! `coalition reproduce`: the paper's comparison (IADRL, PPO, GAIL, BC; 5 coalitions, random
//! targets, one budget and seed) and the Fig. 12 two-target task trained on itself, written up
//! as `REPRODUCTION.md` with plots, each claim of the paper marked held or not.

use std::fs;
use std::path::Path;

use coalition_worker::rl::{self, EpisodeSummary, ExperimentConfig, keys, plot};
use coalition_worker::sim::Layout;

use super::train_cmds::{
    METRICS, POLICY, ReproduceArgs, eval_policy, path_test_svg, path_test_trials, read_metrics,
    smooth, train_dir,
};

/// The comparison's shared config: 5 coalitions, one budget and seed for all four algorithms.
pub fn reproduce_config(quick: bool) -> ExperimentConfig {
    let mut c = ExperimentConfig::default();
    c.env.coalitions = 5;
    c.seed = 1;
    c.checkpoint_interval = 0;
    if quick {
        // ≤ 5 minutes for all four runs on 2 cores: small networks, short episodes.
        c.env.max_steps = 1200;
        for m in [
            &mut c.networks.policy,
            &mut c.networks.critic,
            &mut c.networks.discriminator,
        ] {
            m.layers = 2;
            m.units = 64;
        }
        c.num_worlds = 2;
        c.ppo.rollout_steps = 256;
        c.ppo.num_minibatches = 8;
        c.ppo.update_epochs = 4;
        c.ppo.learning_rate = 1e-3;
        c.discriminator.num_minibatches = 8;
        c.budget_env_steps = 250_000;
        c.eval_interval = 10;
        c.eval_episodes = 10;
        c.dataset.episodes_per_scenario = 5;
    } else {
        // The paper's networks (3 × 512, D 2 × 128) and ML-Agents' PPO defaults; the budget
        // was sized for ≈ 1 hour on 2 cores before the trainer's speed-ups — the whole run,
        // the Fig. 12 task part included, now takes ≈ 21 min at one thread.
        c.budget_env_steps = 600_000;
        c.eval_interval = 10;
        c.eval_episodes = 10;
    }
    c
}

struct RunResult {
    alg: rl::Algorithm,
    metrics: Metrics,
    eval: EpisodeSummary,
    complex: EpisodeSummary,
    path: EpisodeSummary,
    path_pattern: (usize, usize),
    seconds: f64,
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
    let mut c = ExperimentConfig::from_toml_str(include_str!("../../../specs/quick.toml"))
        .expect("specs/quick.toml is validated by the tests");
    c.algorithm = alg;
    c.name = format!("reproduce-task-{}", alg.name());
    if !matches!(alg, rl::Algorithm::Iadrl | rl::Algorithm::Gail) {
        // PPO has no demonstrations and BC is nothing but the fit to them (τ_E alone: DAgger
        // would make it another algorithm).
        c.bc.pretrain_updates = 0;
        c.bc.regularization = 0.0;
        c.bc.dagger_rows = 0;
    }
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
    metrics: Metrics,
    /// Deterministic policy on the task, 20 episodes.
    eval: EpisodeSummary,
    path_pattern: (usize, usize),
    seconds: f64,
}

fn run_task(alg: rl::Algorithm, quick: bool, out: &Path) -> anyhow::Result<TaskResult> {
    let cfg = task_config(alg, quick);
    let dir = out.join("runs").join(format!("task_{}", alg.name()));
    let _ = fs::remove_dir_all(&dir);
    eprintln!(
        "== task {} ({} env steps)",
        alg.name(),
        cfg.budget_env_steps
    );
    let outcome = train_dir(&cfg, &dir, false)?;
    let policy = dir.join(POLICY);
    let (eval, _) = eval_policy(&policy, None, None, None, 20, 77, false)?;
    let (svg, _) = path_test_svg(
        &policy,
        &format!("Fig. 12 task, trained on it: {}", alg.name().to_uppercase()),
    )?;
    fs::write(
        out.join("plots")
            .join(format!("fig12_task_paths_{}.svg", alg.name())),
        svg,
    )?;
    Ok(TaskResult {
        alg,
        metrics: read_metrics(&dir.join(METRICS))?,
        eval: eval.summary,
        path_pattern: ride_then_fly(&policy)?,
        seconds: outcome.seconds,
    })
}

pub fn reproduce(a: &ReproduceArgs) -> anyhow::Result<()> {
    let base = reproduce_config(a.quick);
    let started = std::time::Instant::now();
    fs::create_dir_all(a.out.join("plots"))?;
    let algs = [
        rl::Algorithm::Iadrl,
        rl::Algorithm::Ppo,
        rl::Algorithm::Gail,
        rl::Algorithm::Bc,
    ];
    let mut runs = Vec::new();
    for alg in algs {
        let mut cfg = base.clone();
        cfg.algorithm = alg;
        cfg.name = format!("reproduce-{}", alg.name());
        let dir = a.out.join("runs").join(alg.name());
        // A fresh run every time: the report describes one uninterrupted run per algorithm.
        let _ = fs::remove_dir_all(&dir);
        eprintln!("== {} ({} env steps)", alg.name(), cfg.budget_env_steps);
        let out = train_dir(&cfg, &dir, false)?;
        let policy = dir.join(POLICY);
        let metrics = read_metrics(&dir.join(METRICS))?;
        let (eval, _) = eval_policy(&policy, Some(Layout::Simple), None, None, 20, 77, false)?;
        let (complex, _) = eval_policy(&policy, Some(Layout::Complex), None, None, 20, 77, false)?;
        let (svg, path) =
            path_test_svg(&policy, &format!("Fig. 12, {}", alg.name().to_uppercase()))?;
        fs::write(
            a.out
                .join("plots")
                .join(format!("fig12_paths_{}.svg", alg.name())),
            svg,
        )?;
        let path_pattern = ride_then_fly(&policy)?;
        runs.push(RunResult {
            alg,
            metrics,
            eval: eval.summary,
            complex: complex.summary,
            path,
            path_pattern,
            seconds: out.seconds,
        });
    }
    let mut task = Vec::new();
    for alg in algs {
        task.push(run_task(alg, a.quick, &a.out)?);
    }
    let task_curves = curves(
        task.iter().map(|r| (r.alg, &r.metrics)),
        keys::COMPLETION_RATE,
    );
    fs::write(
        a.out.join("plots").join("fig08_task_completion.svg"),
        plot::line_chart(
            "Fig. 12 task, trained on it: completion rate",
            "env steps",
            "completion",
            &task_curves,
        ),
    )?;
    // Figures 5, 8, 9, 10, 11 (curves of training episodes, smoothed over 5 iterations).
    let curve = |key: &str| curves(runs.iter().map(|r| (r.alg, &r.metrics)), key);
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
    ];
    for (f, t, y, s) in figs {
        fs::write(
            a.out.join("plots").join(f),
            plot::line_chart(t, "env steps", y, &s),
        )?;
    }
    if let Some(r) = runs.iter().find(|r| r.alg == rl::Algorithm::Iadrl) {
        let s: Vec<plot::Series> = [
            (keys::COLLISIONS_TOTAL, "total"),
            (keys::COLLISIONS_UGV, "UGV"),
            (keys::COLLISIONS_UAV, "UAV"),
        ]
        .iter()
        .filter_map(|(k, l)| {
            r.metrics.get(*k).map(|p| plot::Series {
                label: l.to_string(),
                points: smooth(p, 5),
            })
        })
        .collect();
        fs::write(
            a.out.join("plots").join("fig11_collisions_ugv_uav.svg"),
            plot::line_chart(
                "Fig. 11: IADRL collisions, UGV vs UAV",
                "env steps",
                "collisions",
                &s,
            ),
        )?;
    }
    let mut md = report(&base, a.quick, &runs, started.elapsed().as_secs_f64());
    md.push_str(&task_report(a.quick, &task));
    fs::write(a.out.join("REPRODUCTION.md"), md)?;
    println!("{}", a.out.join("REPRODUCTION.md").display());
    Ok(())
}

fn yes(b: bool) -> &'static str {
    if b { "**held**" } else { "**did not hold**" }
}

fn report(base: &ExperimentConfig, quick: bool, runs: &[RunResult], secs: f64) -> String {
    use std::fmt::Write as _;
    let get = |alg: rl::Algorithm| runs.iter().find(|r| r.alg == alg);
    let mut s = String::new();
    let _ = writeln!(s, "# Reproduction of the IADRL paper's comparison\n");
    let _ = writeln!(
        s,
        "Generated by `coalition reproduce{} --out DIR` (this file is its output, not edited). \
         {} coalitions, layout `simple`, targets {} per coalition, `max_steps` {}, networks policy {}×{}, critic {}×{}, D {}×{}, \
         budget **{} env steps per algorithm** (the paper trained far longer), seed {}, τ_E: {} scripted demonstrations per Fig. 4 scenario. \
         Wall clock for all four runs and their evaluations: {:.0} s on this machine (2 cores shared with other builds).\n",
        if quick { " --quick" } else { "" },
        base.env.coalitions,
        base.env.targets.num_targets(),
        base.env.max_steps,
        base.networks.policy.layers,
        base.networks.policy.units,
        base.networks.critic.layers,
        base.networks.critic.units,
        base.networks.discriminator.layers,
        base.networks.discriminator.units,
        base.budget_env_steps,
        base.seed,
        base.dataset.episodes_per_scenario,
        secs
    );
    let _ = writeln!(
        s,
        "Fields of this comparison's spec (IADRL's; the others differ only in `algorithm`) that \
         differ from the spec defaults — the paper's values where it gives one:\n\n{}",
        departures_table(base)
    );
    let _ = writeln!(s, "## Final figures\n");
    let _ = writeln!(
        s,
        "Training columns: mean over the last 20 % of iterations (± std across those iterations). Evaluation: the deterministic policy, 20 episodes, same layout, fresh seeds; `complex`: the same policy on the Fig. 13 layout.\n"
    );
    let _ = writeln!(
        s,
        "| algorithm | train return | train completion | train steps | eval completion | eval return | eval steps | eval collisions UGV / UAV | eval UAV airborne steps | complex completion | complex steps | complex collisions | run time |"
    );
    let _ = writeln!(
        s,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    let f =
        |v: Option<(f64, f64)>| v.map_or("–".to_string(), |(m, sd)| format!("{m:.2} ± {sd:.2}"));
    for r in runs {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.2} | {:.1} | {:.0} | {:.2} / {:.2} | {:.0} | {:.2} | {:.0} | {:.2} | {:.0} s |",
            r.alg.name().to_uppercase(),
            f(last_mean(&r.metrics, keys::EPISODIC_RETURN, 0.2)),
            f(last_mean(&r.metrics, keys::COMPLETION_RATE, 0.2)),
            f(last_mean(&r.metrics, keys::EPISODIC_LENGTH, 0.2)),
            r.eval.completion_rate,
            r.eval.mean_return,
            r.eval.mean_steps,
            r.eval.collisions_ugv,
            r.eval.collisions_uav,
            r.eval.airborne_steps,
            r.complex.completion_rate,
            r.complex.mean_steps,
            r.complex.collisions_ugv + r.complex.collisions_uav,
            r.seconds
        );
    }
    let _ = writeln!(
        s,
        "\nPlots: [Fig. 5](plots/fig05_return.svg), [Fig. 8](plots/fig08_completion.svg), [Fig. 9](plots/fig09_steps.svg), [Fig. 10](plots/fig10_collisions.svg), [Fig. 11](plots/fig11_collisions_ugv_uav.svg), Fig. 12: [IADRL](plots/fig12_paths_iadrl.svg), [GAIL](plots/fig12_paths_gail.svg), [BC](plots/fig12_paths_bc.svg), [PPO](plots/fig12_paths_ppo.svg).\n"
    );
    let _ = writeln!(
        s,
        "![Fig. 5](plots/fig05_return.svg)\n\n![Fig. 8](plots/fig08_completion.svg)\n\n![Fig. 12 IADRL](plots/fig12_paths_iadrl.svg)\n"
    );
    let _ = writeln!(s, "## The paper's claims, checked against these numbers\n");
    let (Some(i), Some(p), Some(g), Some(b)) = (
        get(rl::Algorithm::Iadrl),
        get(rl::Algorithm::Ppo),
        get(rl::Algorithm::Gail),
        get(rl::Algorithm::Bc),
    ) else {
        return s;
    };
    let ret = |r: &RunResult| last_mean(&r.metrics, keys::EPISODIC_RETURN, 0.2);
    let (ir, pr, gr, br) = (ret(i), ret(p), ret(g), ret(b));
    let rv = |x: Option<(f64, f64)>| x.map_or(f64::NEG_INFINITY, |v| v.0);
    let sd = |x: Option<(f64, f64)>| x.map_or(f64::INFINITY, |v| v.1);
    let highest = rv(ir) >= rv(pr).max(rv(gr)).max(rv(br));
    let stable = sd(ir) <= sd(gr).min(sd(br));
    let _ = writeln!(
        s,
        "1. *IADRL has the highest and most stable accumulated reward (Fig. 5).* Highest: {} (last-20 % mean return IADRL {:.1}, PPO {:.1}, GAIL {:.1}, BC {:.1}). More stable than GAIL and BC (smaller spread over the last 20 %): {} (± {:.1} vs ± {:.1} / ± {:.1}).",
        yes(highest),
        rv(ir),
        rv(pr),
        rv(gr),
        rv(br),
        yes(stable),
        sd(ir),
        sd(gr),
        sd(br)
    );
    let ppo_c = p.eval.completion_rate;
    let _ = writeln!(
        s,
        "2. *PPO's completion rate stays ≈ 0 (Fig. 6).* {}: PPO evaluation completion {:.2} (training, last 20 %: {}).",
        yes(ppo_c <= 0.05),
        ppo_c,
        f(last_mean(&p.metrics, keys::COMPLETION_RATE, 0.2))
    );
    let _ = writeln!(
        s,
        "3. *IADRL's completion rate converges to 1 (Fig. 8).* {}: evaluation completion {:.2}, training last 20 % {}.",
        yes(i.eval.completion_rate >= 0.9),
        i.eval.completion_rate,
        f(last_mean(&i.metrics, keys::COMPLETION_RATE, 0.2))
    );
    let ms = base.env.max_steps as f64;
    let all_timed_out = [i, g, b].iter().all(|r| r.eval.mean_steps >= ms);
    let fewest_steps = i.eval.mean_steps <= g.eval.mean_steps.min(b.eval.mean_steps);
    let _ = writeln!(
        s,
        "4. *IADRL needs the fewest steps per episode (Fig. 9).* {}: evaluation mean steps IADRL {:.0}, GAIL {:.0}, BC {:.0} (episodes that time out count {} steps).",
        if all_timed_out {
            "**could not be tested** (every evaluation episode of all three timed out)"
        } else {
            yes(fewest_steps)
        },
        i.eval.mean_steps,
        g.eval.mean_steps,
        b.eval.mean_steps,
        base.env.max_steps
    );
    let coll = |r: &RunResult| r.eval.collisions_ugv + r.eval.collisions_uav;
    let fewest_coll = coll(i) <= coll(g).min(coll(b));
    let ugv_dom = i.eval.collisions_ugv > i.eval.collisions_uav;
    let _ = writeln!(
        s,
        "5. *IADRL has the fewest collisions, and UGV collisions dominate UAV ones (Figs. 10–11).* Fewest: {} (per episode IADRL {:.2}, GAIL {:.2}, BC {:.2}). UGV ≫ UAV: {} (IADRL UGV {:.2}, UAV {:.2}).",
        yes(fewest_coll),
        coll(i),
        coll(g),
        coll(b),
        yes(ugv_dom),
        i.eval.collisions_ugv,
        i.eval.collisions_uav
    );
    let _ = writeln!(
        s,
        "6. *In the two-target path test the UAV rides on the UGV, then flies (Fig. 12).* {}: in {}/{} IADRL trials the UAV rode ≥ 2 m docked before its first flight; {}/5 trials reached both targets (GAIL {:.0}/5, BC {:.0}/5).",
        yes(i.path_pattern.0 * 2 > i.path_pattern.1 && i.path.completion_rate > 0.5),
        i.path_pattern.0,
        i.path_pattern.1,
        (i.path.completion_rate * 5.0).round(),
        g.path.completion_rate * 5.0,
        b.path.completion_rate * 5.0
    );
    let drop = i.eval.completion_rate - i.complex.completion_rate;
    let _ = writeln!(
        s,
        "7. *On the complex layout performance drops only slightly, with more steps and collisions (Figs. 14–16).* {}: IADRL completion simple {:.2} → complex {:.2}; steps {:.0} → {:.0}; collisions {:.2} → {:.2}; return {:.1} → {:.1}.",
        yes(i.eval.completion_rate > 0.5 && drop <= 0.15),
        i.eval.completion_rate,
        i.complex.completion_rate,
        i.eval.mean_steps,
        i.complex.mean_steps,
        coll(i),
        i.complex.collisions_ugv + i.complex.collisions_uav,
        i.eval.mean_return,
        i.complex.mean_return
    );
    let _ = writeln!(s, "\n## Discussion\n");
    let none_complete = runs.iter().all(|r| r.eval.completion_rate == 0.0)
        && runs
            .iter()
            .all(|r| last_mean(&r.metrics, keys::COMPLETION_RATE, 0.2).is_none_or(|v| v.0 == 0.0));
    if none_complete {
        let _ = writeln!(
            s,
            "No algorithm completed a single task at this budget, so every claim about completion, steps to completion and the Fig. 12 route (3, 4, 6, 7) is untested rather than refuted, and claim 2 (PPO ≈ 0) holds only trivially. \
             Why we think so: the budget is {} env steps per algorithm (about {:.0} episodes of {} steps per coalition), orders of magnitude less than the paper's training; the rewards are the paper's sparse Table 1 values (a target is worth +60, but a random policy in the 50 × 50 m warehouse with four walled sub-zones almost never reaches one); exploration starts at σ = 1 while the demonstrator's accelerations are small (mean square ≈ 0.04), so the discriminator separates policy from expert almost perfectly (D ≈ 0.9 vs 0.1) and `r_im` stays near its floor instead of shaping the route. \
             What the runs do show: the differences in return come from collisions and UAV flight time (the *eval collisions* and *eval UAV airborne* columns), not from targets, which is why the return ordering (claim 1) and the collision claims (5) can hold while completion is zero. The deterministic evaluation policy moves little, hence its higher returns than the stochastic training episodes. The second part of this file trains the four algorithms on the Fig. 12 task itself, with demonstrations of that task, a fixed start and a BC warm start — what it took here for completion to be measurable.\n",
            base.budget_env_steps,
            base.budget_env_steps as f64
                / base.env.max_steps as f64
                / base.num_worlds.max(1) as f64
                / base.env.coalitions.max(1) as f64,
            base.env.max_steps
        );
    } else {
        let _ = writeln!(
            s,
            "Claims marked *did not hold* did not hold in this run at this budget; the per-algorithm figures above are the evidence. The budget ({} env steps per algorithm) is far below the paper's, so late-training claims are the least reliable.\n",
            base.budget_env_steps
        );
    }
    let _ = writeln!(
        s,
        "Runs behind this file: one seed ({}) per algorithm, the `{}` configuration. Not done: several seeds, and any tuning towards the paper's numbers.\n",
        base.seed,
        if quick { "--quick" } else { "full" }
    );
    s
}

/// Every field of `cfg` whose value differs from the spec defaults (the paper's values where the
/// paper gives one, DESIGN.md §4), as `(dotted field, default, used)`, sorted: computed from the
/// two configs, so the report's list of departures cannot drift from what ran.
pub fn departures(cfg: &ExperimentConfig) -> Vec<(String, String, String)> {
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
    let (default, used) = (table(&ExperimentConfig::default()), table(cfg));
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

/// The departures of `cfg` as a Markdown table.
fn departures_table(cfg: &ExperimentConfig) -> String {
    let mut s = String::from("| field | default (paper) | used |\n| --- | --- | --- |\n");
    for (k, d, u) in departures(cfg) {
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
         The comparison above never reaches a target, so its completion claims are untested. Here each algorithm trains on the Fig. 12 task alone — one high target at (−5, −5, 5) above one low target at (−5, −5, 1), a fixed start in the aisle, one coalition, {} worlds, networks 2 × 64, `max_steps` {} — from `specs/quick.toml` with only the algorithm changed: τ_E is {} demonstrator episodes of this task, IADRL (β = {}) and GAIL start from a BC warm start of {} updates and keep a BC term of weight {} in their PPO loss, over τ_E and the latest {} states of their own that the demonstrator labelled (DAgger), PPO and BC do neither (PPO has no demonstrations; BC is only the fit to them); {} env steps each, seed {}. *Training* columns are the last 20 % of iterations (stochastic policy, the paper's measure); *eval* is the deterministic policy, 20 episodes.\n",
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
        departures_table(&task_config(rl::Algorithm::Iadrl, quick))
    );
    let _ = writeln!(
        s,
        "| algorithm | training completion | training steps | training return | eval completion | eval steps | eval collisions UGV / UAV | UAV rode ≥ 2 m, then flew (of 5) | time |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    let f =
        |v: Option<(f64, f64)>| v.map_or("–".to_string(), |(m, sd)| format!("{m:.2} ± {sd:.2}"));
    let tail = |r: &TaskResult, k: &str| last_mean(&r.metrics, k, 0.2);
    for r in task {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.2} | {:.0} | {:.2} / {:.2} | {} | {:.0} s |",
            r.alg.name().to_uppercase(),
            f(tail(r, keys::COMPLETION_RATE)),
            f(tail(r, keys::EPISODIC_LENGTH)),
            f(tail(r, keys::EPISODIC_RETURN)),
            r.eval.completion_rate,
            r.eval.mean_steps,
            r.eval.collisions_ugv,
            r.eval.collisions_uav,
            r.path_pattern.0,
            r.seconds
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
        yes(c(p) <= 0.05 && p.eval.completion_rate <= 0.05),
        c(p),
        p.eval.completion_rate
    );
    let _ = writeln!(
        s,
        "- *IADRL's completion rate converges to 1.* Training: {} ({:.2}). Deterministic policy: {} ({:.2}; the spec anneals log σ so that the mean action must do the task — with a learned σ it flipped between 0 and 1, BENCHMARKS.md).",
        yes(c(i) >= 0.9),
        c(i),
        yes(i.eval.completion_rate >= 0.9),
        i.eval.completion_rate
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
        assert!(departures(&ExperimentConfig::default()).is_empty());
        let d = departures(&task_config(rl::Algorithm::Iadrl, false));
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
        let ppo = departures(&task_config(rl::Algorithm::Ppo, false));
        assert!(
            !ppo.iter()
                .any(|x| x.0 == "bc.pretrain_updates" || x.0 == "bc.regularization"),
            "{ppo:?}"
        );
    }
}
