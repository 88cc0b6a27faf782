//! The versioned, self-describing demonstration dataset format (τ_E), checked on load.
//!
//! File layout (all integers and floats little-endian):
//!
//! | bytes | what |
//! | --- | --- |
//! | 8 | magic `COALDEMO` |
//! | 4 | format version (u32, currently 1) |
//! | 8 | header length H (u64) |
//! | H | header, UTF-8 JSON: [`DatasetHeader`] (observation layout and its description, `obs_dim`, action layout, `act_dim`, config and its SHA-256, episode boundaries and outcomes, per-scenario summary) |
//! | 8 | step count N (u64) |
//! | 4·N·obs_dim | observations, row-major, one row per step |
//! | 4·N·act_dim | actions, row-major |
//! | 32 | SHA-256 of every byte before it |
//!
//! `load` refuses a file with another magic or version, a length that does not match its
//! header (truncated or padded), a bad checksum, inconsistent episode boundaries, or an
//! observation layout other than the expected one — it never returns a partial dataset.

use crate::sim::SimConfig;
use crate::sim::obs::{ACT_DIM, ACT_LAYOUT, ObsLayout};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// File magic.
pub const MAGIC: &[u8; 8] = b"COALDEMO";
/// Current format version.
pub const FORMAT_VERSION: u32 = 1;

/// Why a dataset could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// File system error.
    #[error("dataset {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// Not a Coalition dataset.
    #[error("not a Coalition demonstration dataset (bad magic)")]
    BadMagic,
    /// Another format version.
    #[error(
        "dataset format version {found} is not supported (this build reads version {FORMAT_VERSION})"
    )]
    UnsupportedVersion {
        /// Version in the file.
        found: u32,
    },
    /// The file is shorter or longer than its header says.
    #[error("dataset is truncated or corrupt: expected {expected} bytes, found {found}")]
    Truncated {
        /// Bytes the header implies.
        expected: u64,
        /// Bytes present.
        found: u64,
    },
    /// The checksum does not match.
    #[error("dataset is corrupt: SHA-256 checksum mismatch")]
    Checksum,
    /// The header is not valid JSON or is inconsistent.
    #[error("dataset header is invalid: {0}")]
    Header(String),
    /// Recorded for another observation layout.
    #[error(
        "dataset was recorded for another observation layout:\n  dataset:  {found}\n  expected: {expected}"
    )]
    LayoutMismatch {
        /// The layout the caller expects.
        expected: String,
        /// The layout in the file.
        found: String,
    },
}

/// One recorded episode: where its steps are and how it went.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// Scenario letter (a–d), if recorded for one.
    pub scenario: Option<String>,
    /// Seed of the episode's reset.
    pub seed: u64,
    /// First step row.
    pub start: u64,
    /// Steps.
    pub len: u64,
    /// All targets reached.
    pub success: bool,
    /// Extrinsic return.
    pub episode_return: f32,
    /// Contact starts in all (UGV + UAV, obstacle + agent).
    pub collisions: u32,
    /// Bad-target events.
    pub bad_targets: u32,
    /// UAV airborne steps.
    pub uav_airborne_steps: u32,
}

/// Per-scenario demonstrator record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenarioSummary {
    /// Scenario letter.
    pub scenario: String,
    /// Episodes attempted.
    pub attempts: u32,
    /// Episodes the demonstrator completed (only these are in the dataset).
    pub successes: u32,
    /// Steps recorded.
    pub steps: u64,
    /// Mean return of the recorded episodes.
    pub mean_return: f32,
}

/// The self-describing JSON header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetHeader {
    /// Format version (same as the binary field).
    pub format_version: u32,
    /// Observation layout.
    pub obs_layout: ObsLayout,
    /// `ObsLayout::describe()` of the layout.
    pub obs_description: String,
    /// Floats per observation.
    pub obs_dim: usize,
    /// Action layout description.
    pub act_layout: String,
    /// Floats per action.
    pub act_dim: usize,
    /// The simulator config the demonstrations were recorded with (targets per scenario
    /// aside).
    pub config: SimConfig,
    /// Hex SHA-256 of the config's JSON.
    pub config_hash: String,
    /// What recorded it.
    pub recorder: String,
    /// Episodes, in row order.
    pub episodes: Vec<EpisodeMeta>,
    /// Per-scenario summary.
    pub summary: Vec<ScenarioSummary>,
}

/// A demonstration dataset: (observation, action) rows with episode boundaries.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    header: DatasetHeader,
    obs: Vec<f32>,
    act: Vec<f32>,
}

/// Hex SHA-256 of a config's JSON.
pub fn config_hash(cfg: &SimConfig) -> String {
    let json = serde_json::to_vec(cfg).unwrap_or_default();
    hex::encode(Sha256::digest(&json))
}

impl Dataset {
    /// A dataset from rows; checks that sizes and episode boundaries agree.
    pub fn new(
        config: SimConfig,
        recorder: impl Into<String>,
        episodes: Vec<EpisodeMeta>,
        summary: Vec<ScenarioSummary>,
        obs: Vec<f32>,
        act: Vec<f32>,
    ) -> Result<Self, DatasetError> {
        let layout = ObsLayout::from_config(&config);
        let header = DatasetHeader {
            format_version: FORMAT_VERSION,
            obs_layout: layout,
            obs_description: layout.describe(),
            obs_dim: layout.dim(),
            act_layout: ACT_LAYOUT.to_string(),
            act_dim: ACT_DIM,
            config_hash: config_hash(&config),
            config,
            recorder: recorder.into(),
            episodes,
            summary,
        };
        let d = Self { header, obs, act };
        d.check()?;
        Ok(d)
    }

    fn check(&self) -> Result<(), DatasetError> {
        let h = &self.header;
        let bad = |m: String| Err(DatasetError::Header(m));
        if h.obs_dim != h.obs_layout.dim() || h.obs_description != h.obs_layout.describe() {
            return bad("obs_dim / obs_description disagree with obs_layout".into());
        }
        if h.act_dim != ACT_DIM || h.act_layout != ACT_LAYOUT {
            return bad(format!(
                "action layout must be {ACT_DIM} floats: {ACT_LAYOUT}"
            ));
        }
        if h.obs_dim == 0 || !self.obs.len().is_multiple_of(h.obs_dim) {
            return bad("observation rows do not divide obs_dim".into());
        }
        let n = (self.obs.len() / h.obs_dim) as u64;
        if self.act.len() as u64 != n * h.act_dim as u64 {
            return bad("observation and action row counts differ".into());
        }
        let mut next = 0;
        for (i, e) in h.episodes.iter().enumerate() {
            if e.start != next || e.len == 0 {
                return bad(format!(
                    "episode {i} does not start where episode {} ended",
                    i.max(1) - 1
                ));
            }
            next += e.len;
        }
        if next != n {
            return bad(format!("episodes cover {next} steps, the file holds {n}"));
        }
        if h.config_hash != config_hash(&h.config) {
            return bad("config_hash does not match config".into());
        }
        Ok(())
    }

    /// The header.
    pub fn header(&self) -> &DatasetHeader {
        &self.header
    }

    /// The observation layout.
    pub fn obs_layout(&self) -> ObsLayout {
        self.header.obs_layout
    }

    /// Floats per observation.
    pub fn obs_dim(&self) -> usize {
        self.header.obs_dim
    }

    /// Floats per action (5).
    pub fn act_dim(&self) -> usize {
        self.header.act_dim
    }

    /// Number of (o, a) rows.
    pub fn len(&self) -> usize {
        self.obs.len() / self.header.obs_dim
    }

    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Episodes, in row order.
    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.header.episodes
    }

    /// Per-scenario summary.
    pub fn summary(&self) -> &[ScenarioSummary] {
        &self.header.summary
    }

    /// All observations, `len · obs_dim`, row-major.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// All actions, `len · act_dim`, row-major.
    pub fn actions(&self) -> &[f32] {
        &self.act
    }

    /// Row `i`: (observation, action).
    pub fn pair(&self, i: usize) -> (&[f32], &[f32]) {
        let (d, a) = (self.obs_dim(), self.act_dim());
        (&self.obs[i * d..(i + 1) * d], &self.act[i * a..(i + 1) * a])
    }

    /// Every (observation, action) row in order.
    pub fn pairs(&self) -> impl Iterator<Item = (&[f32], &[f32])> {
        self.obs
            .chunks_exact(self.obs_dim())
            .zip(self.act.chunks_exact(self.act_dim()))
    }

    /// The file bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).unwrap_or_default();
        let mut out = Vec::with_capacity(header.len() + 4 * (self.obs.len() + self.act.len()) + 64);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u64).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&(self.len() as u64).to_le_bytes());
        for x in self.obs.iter().chain(&self.act) {
            out.extend_from_slice(&x.to_le_bytes());
        }
        let sum = Sha256::digest(&out);
        out.extend_from_slice(&sum);
        out
    }

    /// Parses and checks file bytes; `expected` is the observation layout the caller will
    /// feed the data to (refused if different).
    pub fn from_bytes(bytes: &[u8], expected: &ObsLayout) -> Result<Self, DatasetError> {
        let found = bytes.len() as u64;
        let short = |expected: u64| DatasetError::Truncated { expected, found };
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(if bytes.len() < 8 {
                short(8)
            } else {
                DatasetError::BadMagic
            });
        }
        let u32_at = |o: usize| {
            bytes
                .get(o..o + 4)
                .map(|b| u32::from_le_bytes(b.try_into().unwrap_or([0; 4])))
        };
        let u64_at = |o: usize| {
            bytes
                .get(o..o + 8)
                .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
        };
        let version = u32_at(8).ok_or_else(|| short(12))?;
        if version != FORMAT_VERSION {
            return Err(DatasetError::UnsupportedVersion { found: version });
        }
        let hlen = u64_at(12).ok_or_else(|| short(20))?;
        let hend = 20u64.checked_add(hlen).ok_or_else(|| short(u64::MAX))?;
        if hend + 8 + 32 > found {
            return Err(short(hend + 8 + 32));
        }
        let hend = hend as usize;
        let n = u64_at(hend).ok_or_else(|| short(hend as u64 + 8))?;
        // Checksum first: nothing of a corrupt file is interpreted further.
        let body_end = found - 32;
        let sum = Sha256::digest(&bytes[..body_end as usize]);
        let header: DatasetHeader = match serde_json::from_slice(&bytes[20..hend]) {
            Ok(h) => h,
            Err(e) => {
                if sum[..] != bytes[body_end as usize..] {
                    return Err(DatasetError::Checksum);
                }
                return Err(DatasetError::Header(e.to_string()));
            }
        };
        let row = (header.obs_dim as u64 + header.act_dim as u64) * 4;
        let expected_len = (hend as u64 + 8)
            .checked_add(n.checked_mul(row).ok_or_else(|| short(u64::MAX))?)
            .and_then(|x| x.checked_add(32))
            .ok_or_else(|| short(u64::MAX))?;
        if expected_len != found {
            return Err(short(expected_len));
        }
        if sum[..] != bytes[body_end as usize..] {
            return Err(DatasetError::Checksum);
        }
        if header.format_version != FORMAT_VERSION {
            return Err(DatasetError::Header(
                "format_version differs from the file's".into(),
            ));
        }
        if header.obs_layout != *expected || header.obs_description != expected.describe() {
            return Err(DatasetError::LayoutMismatch {
                expected: expected.describe(),
                found: header.obs_description.clone(),
            });
        }
        let floats = |from: usize, count: usize| -> Vec<f32> {
            bytes[from..from + 4 * count]
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        };
        let start = hend + 8;
        let no = n as usize * header.obs_dim;
        let na = n as usize * header.act_dim;
        let obs = floats(start, no);
        let act = floats(start + 4 * no, na);
        let d = Self { header, obs, act };
        d.check()?;
        Ok(d)
    }

    /// Writes the file (to a temporary name first, then renamed, so a crash never leaves a
    /// half-written dataset under `path`).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), DatasetError> {
        let path = path.as_ref();
        let io = |source| DatasetError::Io {
            path: path.display().to_string(),
            source,
        };
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.to_bytes()).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads and checks a file recorded for `expected`.
    pub fn load(path: impl AsRef<Path>, expected: &ObsLayout) -> Result<Self, DatasetError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| DatasetError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes, expected)
    }
}
