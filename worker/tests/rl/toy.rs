//! A tiny environment for trainer tests: point masses that must reach a target in the unit
//! square, plus a scripted expert for it.

use coalition_worker::rl::{EnvGroup, EpisodeStats, ExpertData, VecEnv, rng::Rng};

/// Observation: `[x, y, target x − x, target y − y]`; action: velocity `(v_x, v_y)` × 0.1.
/// Reward: progress `5·(d_prev − d)` towards the target, `−0.01` per step and `+5` on reaching
/// (distance < 0.15, terminated); truncated at `max_steps`.
pub struct Reach {
    n: usize,
    max_steps: u64,
    pos: Vec<[f32; 2]>,
    target: Vec<[f32; 2]>,
    steps: Vec<u64>,
    ret: Vec<f64>,
    dist: Vec<f32>,
    rng: Rng,
}

impl Reach {
    pub fn new(n: usize, max_steps: u64) -> Self {
        Self {
            n,
            max_steps,
            pos: vec![[0.0; 2]; n],
            target: vec![[0.0; 2]; n],
            steps: vec![0; n],
            ret: vec![0.0; n],
            dist: vec![0.0; n],
            rng: Rng::new(0),
        }
    }

    fn reset_one(&mut self, i: usize) {
        let mut u = || self.rng.next_f64() as f32 * 2.0 - 1.0;
        self.pos[i] = [u(), u()];
        self.target[i] = [u(), u()];
        self.steps[i] = 0;
        self.ret[i] = 0.0;
        let (p, t) = (self.pos[i], self.target[i]);
        self.dist[i] = ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt();
    }

    fn observe(&self, i: usize, o: &mut [f32]) {
        let (p, t) = (self.pos[i], self.target[i]);
        o.copy_from_slice(&[p[0], p[1], t[0] - p[0], t[1] - p[1]]);
    }
}

impl VecEnv for Reach {
    fn obs_dim(&self) -> usize {
        4
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn num_agents(&self) -> usize {
        self.n
    }
    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), String> {
        self.rng = Rng::new(seed);
        for i in 0..self.n {
            self.reset_one(i);
            self.observe(i, &mut obs[i * 4..(i + 1) * 4]);
        }
        Ok(())
    }
    fn step(
        &mut self,
        actions: &[f32],
        obs: &mut [f32],
        final_obs: &mut [f32],
        rewards: &mut [f32],
        terminated: &mut [bool],
        truncated: &mut [bool],
    ) -> Result<Vec<EpisodeStats>, String> {
        let mut out = Vec::new();
        for i in 0..self.n {
            for k in 0..2 {
                self.pos[i][k] = (self.pos[i][k] + 0.1 * actions[i * 2 + k]).clamp(-1.0, 1.0);
            }
            self.steps[i] += 1;
            let (p, t) = (self.pos[i], self.target[i]);
            let dist = ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt();
            let reached = dist < 0.15;
            let progress = 5.0 * (self.dist[i] - dist);
            self.dist[i] = dist;
            let r = progress - 0.01 + if reached { 5.0 } else { 0.0 };
            rewards[i] = r;
            self.ret[i] += r as f64;
            terminated[i] = reached;
            truncated[i] = !reached && self.steps[i] >= self.max_steps;
            if terminated[i] || truncated[i] {
                self.observe(i, &mut final_obs[i * 4..(i + 1) * 4]);
                out.push(EpisodeStats {
                    agent: i,
                    ret: self.ret[i],
                    steps: self.steps[i],
                    success: reached,
                    targets_reached: reached as u64,
                    targets_total: 1,
                    ..Default::default()
                });
                self.reset_one(i);
            }
            self.observe(i, &mut obs[i * 4..(i + 1) * 4]);
        }
        Ok(out)
    }

    fn groups(&mut self, _parts: usize) -> Vec<Box<dyn EnvGroup + '_>> {
        vec![Box::new(self)]
    }

    fn expert_actions(&mut self, actions: &mut [f32]) -> Result<bool, String> {
        let mut o = [0f32; 4];
        for i in 0..self.n {
            self.observe(i, &mut o);
            actions[i * 2..(i + 1) * 2].copy_from_slice(&expert_action(&o));
        }
        Ok(true)
    }
}

/// The scripted expert: head for the target at full speed, with a small deterministic wobble
/// so that its actions are not all ±1.
pub fn expert_action(o: &[f32]) -> [f32; 2] {
    let (dx, dy) = (o[2], o[3]);
    let n = (dx * dx + dy * dy).sqrt().max(1e-6);
    [(dx / n).clamp(-1.0, 1.0), (dy / n).clamp(-1.0, 1.0)]
}

/// Records `episodes` expert episodes on one agent.
pub fn record_expert(episodes: usize, seed: u64) -> ExpertData {
    let mut env = Reach::new(1, 60);
    let mut o = vec![0f32; 4];
    env.reset(seed, &mut o).unwrap();
    let (mut obs, mut act) = (Vec::new(), Vec::new());
    let mut fin = vec![0f32; 4];
    let (mut r, mut te, mut tr) = (vec![0f32], vec![false], vec![false]);
    let mut done = 0;
    while done < episodes {
        let a = expert_action(&o);
        obs.extend_from_slice(&o);
        act.extend_from_slice(&a);
        let eps = env
            .step(&a, &mut o, &mut fin, &mut r, &mut te, &mut tr)
            .unwrap();
        done += eps.len();
    }
    ExpertData::new(obs, act, 4, 2).unwrap()
}

/// A small, fast config for the toy task: `agents` agents, 2 × 32 networks.
pub fn toy_config(
    alg: coalition_worker::rl::Algorithm,
    agents: usize,
) -> coalition_worker::rl::ExperimentConfig {
    let mut c = coalition_worker::rl::ExperimentConfig {
        algorithm: alg,
        num_worlds: 1,
        ..Default::default()
    };
    c.env.coalitions = agents;
    for m in [
        &mut c.networks.policy,
        &mut c.networks.critic,
        &mut c.networks.discriminator,
    ] {
        m.layers = 2;
        m.units = 32;
    }
    c.ppo.rollout_steps = 64;
    c.ppo.num_minibatches = 4;
    c.ppo.update_epochs = 4;
    c.ppo.learning_rate = 1e-3;
    c.ppo.ent_coef = 0.0;
    c.discriminator.num_minibatches = 4;
    c.discriminator.update_epochs = 4;
    c.discriminator.learning_rate = 1e-3;
    c.bc.updates_per_iteration = 50;
    c.bc.batch_size = 64;
    c.bc.learning_rate = 3e-3;
    c.eval_interval = 0;
    c.eval_episodes = 16;
    c.checkpoint_interval = 0;
    c.budget_env_steps = (64 * agents * 30) as u64;
    c
}

/// A trainer on the toy task (expert recorded unless PPO).
pub fn toy_trainer(cfg: coalition_worker::rl::ExperimentConfig) -> coalition_worker::rl::Trainer {
    let n = cfg.num_agents();
    let expert =
        (cfg.algorithm != coalition_worker::rl::Algorithm::Ppo).then(|| record_expert(40, 11));
    coalition_worker::rl::Trainer::with_env(
        cfg,
        Box::new(Reach::new(n, 60)),
        Box::new(Reach::new(4, 60)),
        expert,
    )
    .unwrap()
}
