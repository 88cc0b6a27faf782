//! The resource model's estimate: what a spec will ask of a worker — memory for rollout buffers,
//! networks with their optimiser state, minibatch activations and τ_E; compute for one
//! iteration and the networks' initialisation. The server checks it against its limits at
//! `CreateExperiment` (`server/src/resources.rs`), and a worker against the memory it has
//! before it allocates anything (`job/runner.rs`).
//!
//! The figures are upper-bound estimates from the shapes the trainer allocates
//! (`rl/rollout.rs`: the `T × N` rollout buffer, `[in, out]` weights with AdamW's two moments
//! and a gradient, minibatch activations); they are not measured, and are meant to be within a
//! small factor, which is what a limit needs.

use std::fmt;

use crate::rl::{Algorithm, DemoSource, ExperimentConfig, MlpConfig};
use crate::sim::ObsLayout;

/// Floats per action (the action layout of `sim`).
const ACT_DIM: u64 = 5;

/// Bytes per network parameter: the weight, its gradient and AdamW's two moments (f32 each),
/// plus one more copy for checkpoint serialisation.
const BYTES_PER_PARAM: u64 = 5 * 4;

/// Bytes per rollout row beyond the observation and action floats: log-prob, value, reward,
/// final value, advantage and return (f32), two flags.
const ROW_EXTRA_BYTES: u64 = 6 * 4 + 2;

/// Rollout rows are copied into tensors for the critic's and the discriminator's passes; count
/// the buffer twice.
const ROLLOUT_COPIES: u64 = 2;

/// Activation bytes per minibatch row and hidden unit: forward output, tanh derivative and
/// gradient (f32 each).
const ACT_BYTES_PER_UNIT: u64 = 3 * 4;

/// Allowance per simulated world (rapier scene, ray casts, buffers); a generous fixed bound
/// rather than a measurement of any one layout.
const SIM_BYTES_PER_WORLD: u64 = 8 << 20;

/// Targets per scenario episode bound for the τ_E estimate: scenarios a–d of Fig. 4.
const SCENARIOS: u64 = 4;

/// One term of an estimate: what it is, the field that drives it, and its size.
#[derive(Debug, Clone, PartialEq)]
pub struct Term {
    /// What the term counts.
    pub what: &'static str,
    /// The spec field a user would change to shrink it.
    pub field: String,
    /// Bytes or FLOPs.
    pub amount: f64,
}

/// The estimate of one spec.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Memory terms, bytes.
    pub memory: Vec<Term>,
    /// Compute terms of one iteration, FLOPs.
    pub compute: Vec<Term>,
}

/// Parameters of an MLP `inp → hidden… → out` (weights and biases).
fn mlp_params(m: &MlpConfig, inp: u64, out: u64) -> u64 {
    let u = m.units as u64;
    let l = m.layers as u64;
    if l == 0 {
        return inp * out + out;
    }
    (inp * u + u)
        .saturating_add((l - 1).saturating_mul(u.saturating_mul(u) + u))
        .saturating_add(u * out + out)
}

/// Orthogonal initialisation of an `n × m` weight: a QR decomposition, ≈ 4·n·m·min(n, m).
fn init_flops(m: &MlpConfig, inp: u64) -> f64 {
    let u = m.units as f64;
    let l = m.layers as f64;
    let first = 4.0 * inp as f64 * u * u.min(inp as f64);
    first + (l - 1.0).max(0.0) * 4.0 * u * u * u
}

impl Estimate {
    /// The estimate of `c`.
    pub fn of(c: &ExperimentConfig) -> Self {
        let d = ObsLayout::from_config(&c.env).dim() as u64;
        let a = ACT_DIM;
        let agents = (c.num_worlds as u64).saturating_mul(c.env.coalitions as u64);
        let rows = (c.ppo.rollout_steps as u64).saturating_mul(agents);
        let with_disc = matches!(c.algorithm, Algorithm::Iadrl | Algorithm::Gail);
        let with_rl = c.algorithm.trains_on_reward();
        let n = &c.networks;
        let policy = mlp_params(&n.policy, d, a) + a;
        let critic = if with_rl {
            mlp_params(&n.critic, d, 1)
        } else {
            0
        };
        let disc = if with_disc {
            mlp_params(&n.discriminator, d + a, 1)
        } else {
            0
        };
        let mut memory = vec![];
        if with_rl {
            let row_bytes = (d + 2 * a) * 4 + ROW_EXTRA_BYTES;
            memory.push(Term {
                what: "rollout buffer",
                field: "ppo.rollout_steps".into(),
                amount: rows as f64 * row_bytes as f64 * ROLLOUT_COPIES as f64,
            });
            let mb_rows = rows.div_ceil(c.ppo.num_minibatches.max(1) as u64);
            let width =
                (n.policy.layers * n.policy.units + n.critic.layers * n.critic.units) as f64;
            memory.push(Term {
                // Minibatches are `rollout rows / ppo.num_minibatches`; the rollout is what
                // grows them, so that is the field named.
                what: "minibatch activations",
                field: "ppo.rollout_steps".into(),
                amount: mb_rows as f64 * width * ACT_BYTES_PER_UNIT as f64,
            });
        }
        for (name, p) in [
            ("policy", policy),
            ("critic", critic),
            ("discriminator", disc),
        ] {
            if p > 0 {
                memory.push(Term {
                    what: "network and optimiser state",
                    field: format!("networks.{name}.units"),
                    amount: p as f64 * BYTES_PER_PARAM as f64,
                });
            }
        }
        memory.push(Term {
            what: "simulated worlds",
            field: "num_worlds".into(),
            amount: (c.num_worlds as f64 + 1.0) * SIM_BYTES_PER_WORLD as f64,
        });
        let uses_demos = c.algorithm != Algorithm::Ppo;
        if uses_demos && c.dataset.path.is_none() {
            let episodes = match c.dataset.record {
                DemoSource::Fig4 => c.dataset.episodes_per_scenario as u64 * SCENARIOS,
                DemoSource::Task => c.dataset.episodes_per_scenario as u64,
            };
            memory.push(Term {
                what: "recorded demonstrations",
                field: "dataset.episodes_per_scenario".into(),
                amount: episodes as f64 * c.env.max_steps as f64 * ((d + a) * 4) as f64,
            });
        }
        if c.bc.dagger_rows > 0 {
            // The ring of labelled rows, and the normalised copy every iteration's BC loss reads.
            memory.push(Term {
                what: "DAgger's labelled rows",
                field: "bc.dagger_rows".into(),
                amount: 2.0 * c.bc.dagger_rows as f64 * ((d + a) * 4) as f64,
            });
        }
        // Compute: a forward pass costs 2 FLOPs per parameter and row, forward + backward 6.
        let mut compute = vec![];
        if with_rl {
            compute.push(Term {
                what: "rollout forward passes",
                field: "ppo.rollout_steps".into(),
                amount: 2.0 * rows as f64 * (policy + critic) as f64,
            });
            compute.push(Term {
                what: "PPO updates",
                field: "ppo.update_epochs".into(),
                amount: 6.0 * rows as f64 * (policy + critic) as f64 * c.ppo.update_epochs as f64,
            });
        }
        if with_disc {
            // D sees the rollout and as many expert rows, each epoch; plus the gradient
            // penalty's extra backward (≈ as much again).
            compute.push(Term {
                what: "discriminator updates",
                field: "discriminator.update_epochs".into(),
                amount: 12.0
                    * 2.0
                    * rows as f64
                    * disc as f64
                    * c.discriminator.update_epochs as f64,
            });
        }
        if !with_rl {
            compute.push(Term {
                what: "behaviour-cloning updates",
                field: "bc.updates_per_iteration".into(),
                amount: 6.0
                    * c.bc.batch_size as f64
                    * policy as f64
                    * c.bc.updates_per_iteration as f64,
            });
        }
        for (name, m, inp, on) in [
            ("policy", &n.policy, d, true),
            ("critic", &n.critic, d, with_rl),
            ("discriminator", &n.discriminator, d + a, with_disc),
        ] {
            if on {
                compute.push(Term {
                    what: "orthogonal initialisation",
                    field: format!("networks.{name}.units"),
                    amount: init_flops(m, inp),
                });
            }
        }
        Self { memory, compute }
    }

    /// Total estimated memory, bytes.
    pub fn memory_bytes(&self) -> f64 {
        self.memory.iter().map(|t| t.amount).sum()
    }

    /// Total estimated compute of one iteration (initialisation included), FLOPs.
    pub fn iteration_flops(&self) -> f64 {
        self.compute.iter().map(|t| t.amount).sum()
    }
}

/// A byte count in binary units (`4.0 GiB`).
pub struct Bytes(pub f64);

impl fmt::Display for Bytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB"];
        let mut v = self.0;
        let mut i = 0;
        while v >= 1024.0 && i + 1 < units.len() {
            v /= 1024.0;
            i += 1;
        }
        if i == 0 {
            write!(f, "{v:.0} B")
        } else {
            write!(f, "{v:.1} {}", units[i])
        }
    }
}

/// Parses a size such as `4GiB`, `512M`, `1.5G` or `1073741824` (binary units; `B` optional).
pub fn parse_size(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let n: f64 = num
        .parse()
        .map_err(|_| format!("`{s}` is not a size (e.g. 4GiB, 512M)"))?;
    let mult: u64 = match unit.trim().to_ascii_lowercase().trim_end_matches('b') {
        "" => 1,
        "k" | "ki" => 1 << 10,
        "m" | "mi" => 1 << 20,
        "g" | "gi" => 1 << 30,
        "t" | "ti" => 1 << 40,
        _ => return Err(format!("`{s}`: unknown unit (use K, M, G or T)")),
    };
    let v = n * mult as f64;
    if !(v.is_finite() && v >= 1.0 && v < u64::MAX as f64) {
        return Err(format!("`{s}` is out of range"));
    }
    Ok(v as u64)
}
