//! `coalition._native`: the simulator and the deterministic policy of `coalition-worker`, and
//! the service's protobuf schema, exposed to Python for the `coalition` package
//! (`python/coalition/`).
//!
//! The Python side owns every array: it allocates numpy buffers once and passes them to
//! [`Sim::reset`] and [`Sim::step`], which fill them through the buffer protocol, so a step
//! allocates no Python objects but the list of finished episodes.

use std::path::Path;

use coalition_worker::rl::ExperimentConfig;
use coalition_worker::rl::policy;
use coalition_worker::sim::{ACT_DIM, EpisodeInfo, VecSim};
use coalition_worker::threads::{Threads, machine_threads};
use pyo3::buffer::{Element, PyBuffer};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Parses and validates a TOML spec; a bad spec raises `ValueError` naming the field.
fn parse_spec(spec_toml: &str) -> PyResult<ExperimentConfig> {
    ExperimentConfig::from_toml_str(spec_toml).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The TOML text of a spec given as JSON (a Python dict), so that a dict is parsed and
/// validated by exactly the code a TOML file goes through.
#[pyfunction]
fn spec_toml_from_json(spec_json: &str) -> PyResult<String> {
    let value: toml::Value =
        serde_json::from_str(spec_json).map_err(|e| PyValueError::new_err(format!("spec: {e}")))?;
    toml::to_string(&value).map_err(|e| PyValueError::new_err(format!("spec: {e}")))
}

/// `env.coalitions` of a TOML spec (validated).
/// A spec with every default filled in, as JSON (the trainer's `ExperimentConfig`): what a
/// baseline outside Coalition reads its hyper-parameters from.
#[pyfunction]
fn resolved_spec_json(spec_toml: &str) -> PyResult<String> {
    serde_json::to_string(&parse_spec(spec_toml)?).map_err(|e| PyValueError::new_err(e.to_string()))
}

#[pyfunction]
fn spec_coalitions(spec_toml: &str) -> PyResult<usize> {
    Ok(parse_spec(spec_toml)?.env.coalitions)
}

/// `num_worlds` of a TOML spec (validated).
#[pyfunction]
fn spec_num_worlds(spec_toml: &str) -> PyResult<usize> {
    Ok(parse_spec(spec_toml)?.num_worlds)
}

/// Copies `src` into the Python buffer `dst`, naming the argument if its size or type differs.
fn fill<T: Element + Copy>(
    py: Python<'_>,
    name: &str,
    dst: &PyBuffer<T>,
    src: &[T],
) -> PyResult<()> {
    dst.copy_from_slice(py, src)
        .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}

/// Copies the Python buffer `src` into `dst`, naming the argument if its size or type differs.
fn read<T: Element + Copy>(
    py: Python<'_>,
    name: &str,
    src: &PyBuffer<T>,
    dst: &mut [T],
) -> PyResult<()> {
    src.copy_to_slice(py, dst)
        .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}

/// `num_worlds` warehouses of a spec's `[env]`, stepped together (`sim::VecSim`): agent `i`
/// is coalition `i % coalitions` of world `i / coalitions`; finished episodes auto-reset in
/// the same step.
#[pyclass(module = "coalition._native", unsendable)]
struct Sim {
    sim: VecSim,
    max_steps: usize,
    actions: Vec<f32>,
    obs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

#[pymethods]
impl Sim {
    /// A simulator of the spec `spec_toml` (TOML text) with `num_worlds` worlds.
    #[new]
    fn new(spec_toml: &str, num_worlds: usize) -> PyResult<Self> {
        let cfg = parse_spec(spec_toml)?;
        let max_steps = cfg.env.max_steps;
        let sim =
            VecSim::new(cfg.env, num_worlds).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let (n, d) = (sim.num_agents(), sim.obs_dim());
        Ok(Self {
            sim,
            max_steps,
            actions: vec![0.0; n * ACT_DIM],
            obs: vec![0.0; n * d],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
        })
    }

    /// Floats per agent observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.sim.obs_dim()
    }

    /// Floats per agent action (5: UGV a_x, a_y; UAV a_x, a_y, a_z; each in [−1, 1]).
    #[getter]
    fn act_dim(&self) -> usize {
        self.sim.act_dim()
    }

    /// Worlds × coalitions.
    #[getter]
    fn num_agents(&self) -> usize {
        self.sim.num_agents()
    }

    /// Coalitions per world.
    #[getter]
    fn coalitions(&self) -> usize {
        self.sim.config().coalitions
    }

    /// Control steps after which an episode is truncated.
    #[getter]
    fn max_steps(&self) -> usize {
        self.max_steps
    }

    /// The simulator config as JSON (layout, rewards, sensors, …).
    #[getter]
    fn env_config_json(&self) -> String {
        serde_json::to_string(self.sim.config()).unwrap_or_default()
    }

    /// Rebuilds every world from `seed` and writes the first observations into `obs`
    /// (float32, `num_agents × obs_dim`, C-contiguous).
    fn reset(&mut self, py: Python<'_>, seed: u64, obs: PyBuffer<f32>) -> PyResult<()> {
        self.sim.reset(seed, &mut self.obs);
        fill(py, "obs", &obs, &self.obs)
    }

    /// Steps every world once with `actions` (float32, `num_agents × 5`) and writes the new
    /// observations, rewards and flags (`terminated`, `truncated`: uint8). Rows whose
    /// episode ended hold the next episode's first observation, and their last one is
    /// written to the same row of `final_obs` (other rows of `final_obs` are left as they
    /// were). Returns the finished episodes' records as dicts.
    #[allow(clippy::too_many_arguments)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyBuffer<f32>,
        obs: PyBuffer<f32>,
        rewards: PyBuffer<f32>,
        terminated: PyBuffer<u8>,
        truncated: PyBuffer<u8>,
        final_obs: PyBuffer<f32>,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        read(py, "actions", &actions, &mut self.actions)?;
        self.sim.step(
            &self.actions,
            &mut self.obs,
            &mut self.rewards,
            &mut self.terminated,
            &mut self.truncated,
        );
        fill(py, "obs", &obs, &self.obs)?;
        fill(py, "rewards", &rewards, &self.rewards)?;
        let flags = |v: &[bool]| v.iter().map(|&b| b as u8).collect::<Vec<u8>>();
        fill(py, "terminated", &terminated, &flags(&self.terminated))?;
        fill(py, "truncated", &truncated, &flags(&self.truncated))?;
        if self.sim.finished().is_empty() {
            return Ok(Vec::new());
        }
        fill(py, "final_obs", &final_obs, self.sim.final_obs())?;
        self.sim
            .finished()
            .iter()
            .map(|e| episode_dict(py, e))
            .collect()
    }
}

/// A finished episode's record as a dict (the fields of `sim::EpisodeInfo` but the path).
fn episode_dict<'py>(py: Python<'py>, e: &EpisodeInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("agent", e.agent)?;
    d.set_item("world", e.world)?;
    d.set_item("coalition", e.coalition)?;
    d.set_item("episode_return", e.episode_return)?;
    d.set_item("steps", e.steps)?;
    d.set_item("success", e.success)?;
    d.set_item("terminated", e.terminated)?;
    d.set_item("truncated", e.truncated)?;
    d.set_item("targets_total", e.targets_total)?;
    d.set_item("targets_reached", e.targets_reached)?;
    d.set_item("bad_targets", e.bad_targets)?;
    d.set_item("uav_airborne_steps", e.uav_airborne_steps)?;
    d.set_item("battery_failure", e.battery_failure)?;
    let c = PyDict::new(py);
    c.set_item("ugv_obstacle", e.collisions.ugv_obstacle)?;
    c.set_item("ugv_agent", e.collisions.ugv_agent)?;
    c.set_item("uav_obstacle", e.collisions.uav_obstacle)?;
    c.set_item("uav_agent", e.collisions.uav_agent)?;
    d.set_item("collisions", c)?;
    Ok(d)
}

/// Raw little-endian bytes of a reference rollout: observations, rewards, flags, final
/// observations.
type RolloutBytes = (Vec<u8>, Vec<u8>, Vec<u8>, Vec<u8>);

/// The reference the Python tests hold `coalition.VecEnv` to: `steps` steps of a `VecSim`
/// driven straight from Rust with `actions` (`steps × num_agents × 5`), returning every
/// observation (the reset's, then each step's), reward, `terminated`/`truncated` flag and
/// final observation (zeros where no episode ended) as raw little-endian bytes.
#[pyfunction]
fn reference_rollout(
    py: Python<'_>,
    spec_toml: &str,
    num_worlds: usize,
    seed: u64,
    actions: PyBuffer<f32>,
) -> PyResult<RolloutBytes> {
    let cfg = parse_spec(spec_toml)?;
    let mut sim =
        VecSim::new(cfg.env, num_worlds).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let (n, d) = (sim.num_agents(), sim.obs_dim());
    let all_actions = actions.to_vec(py)?;
    if all_actions.len() % (n * ACT_DIM) != 0 {
        return Err(PyValueError::new_err(format!(
            "actions: {} floats is not a whole number of steps of {n} × {ACT_DIM}",
            all_actions.len()
        )));
    }
    let mut obs = vec![0f32; n * d];
    sim.reset(seed, &mut obs);
    let (mut all_obs, mut all_rewards, mut all_flags, mut all_final) =
        (obs.clone(), Vec::new(), Vec::new(), Vec::new());
    let (mut rewards, mut terminated, mut truncated) =
        (vec![0f32; n], vec![false; n], vec![false; n]);
    for a in all_actions.chunks_exact(n * ACT_DIM) {
        sim.step(a, &mut obs, &mut rewards, &mut terminated, &mut truncated);
        all_obs.extend_from_slice(&obs);
        all_rewards.extend_from_slice(&rewards);
        for i in 0..n {
            all_flags.push(terminated[i] as u8);
            all_flags.push(truncated[i] as u8);
            let row = &sim.final_obs()[i * d..(i + 1) * d];
            if terminated[i] || truncated[i] {
                all_final.extend_from_slice(row);
            } else {
                all_final.extend(std::iter::repeat_n(0f32, d));
            }
        }
    }
    let bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    Ok((
        bytes(&all_obs),
        bytes(&all_rewards),
        all_flags,
        bytes(&all_final),
    ))
}

/// The deterministic actions (float32, `n × act_dim`) of the policy file at `path` for raw
/// observations `obs` (`n × obs_dim`), computed by the trainer's own code (candle): what
/// the tests hold the numpy `coalition.Policy` to.
#[pyfunction]
fn reference_policy_actions(py: Python<'_>, path: &str, obs: PyBuffer<f32>) -> PyResult<Vec<f32>> {
    let file = policy::load(Path::new(path)).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let mut x = obs.to_vec(py)?;
    let d = file.policy.net.in_dim();
    if x.len() % d != 0 {
        return Err(PyValueError::new_err(format!(
            "obs: {} floats is not a whole number of rows of {d}",
            x.len()
        )));
    }
    file.obs_norm.normalize(&mut x);
    file.policy
        .act_deterministic(&x, x.len() / d)
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// τ_E of a spec exactly as the trainer gets it (`rl::data::load_expert`: the spec's
/// `dataset.path`, else recorded in-process with the scripted demonstrator): observations and
/// actions as little-endian float32 bytes (rows of `obs_dim` and 5), and each episode's
/// (first row, length, success).
#[pyfunction]
fn demonstrations(py: Python<'_>, spec_toml: &str) -> PyResult<Demonstrations> {
    use coalition_worker::demo::Dataset;
    use coalition_worker::rl::data;
    use coalition_worker::sim::ObsLayout;
    let cfg = parse_spec(spec_toml)?;
    let err = |e: String| PyValueError::new_err(e);
    let ds = py.detach(|| match &cfg.dataset.path {
        Some(p) => Dataset::load(p, &ObsLayout::from_config(&cfg.env))
            .map_err(|e| format!("dataset.path {}: {e}", p.display())),
        None => Threads::new(machine_threads())
            .and_then(|threads| data::record_for(&cfg, &threads).map_err(|e| e.to_string())),
    });
    let ds = ds.map_err(err)?;
    let bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let episodes = ds
        .episodes()
        .iter()
        .map(|e| (e.start, e.len, e.success))
        .collect();
    Ok((
        bytes(ds.observations()),
        bytes(ds.actions()),
        ds.obs_dim(),
        episodes,
    ))
}

/// What [`demonstrations`] returns.
type Demonstrations = (Vec<u8>, Vec<u8>, usize, Vec<(u64, u64, bool)>);

/// The service's protobuf schema (`proto/`, compiled into this module at build time): the
/// encoded `FileDescriptorSet` that `coalition.Client` builds its message classes from.
#[pyfunction]
fn proto_descriptor_set() -> &'static [u8] {
    coalition_proto::FILE_DESCRIPTOR_SET
}

/// The module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Sim>()?;
    m.add_function(wrap_pyfunction!(spec_toml_from_json, m)?)?;
    m.add_function(wrap_pyfunction!(spec_coalitions, m)?)?;
    m.add_function(wrap_pyfunction!(spec_num_worlds, m)?)?;
    m.add_function(wrap_pyfunction!(reference_rollout, m)?)?;
    m.add_function(wrap_pyfunction!(proto_descriptor_set, m)?)?;
    m.add_function(wrap_pyfunction!(reference_policy_actions, m)?)?;
    m.add_function(wrap_pyfunction!(demonstrations, m)?)?;
    m.add_function(wrap_pyfunction!(resolved_spec_json, m)?)?;
    Ok(())
}
