//! The run configuration: every hyperparameter of a run in one TOML file.
//!
//! Defaults are the paper's (Appendix B) except the environment; a file needs only the keys
//! it changes. Unknown keys are errors naming the key (with line and column), out-of-range
//! values are errors naming the key and the value ([`TrainConfig::validate`]). The resolved
//! configuration is saved as `config.toml` in the run folder; `oac2 train --print-config`
//! prints it.
//!
//! ```toml
//! env = "Hopper-v5"
//! algo = "oac2"
//! seed = 0
//! total_steps = 1000000
//! checkpoint_every = 10
//!
//! [env_options]              # Gymnasium keyword arguments, checked by env::make
//! ctrl_cost_weight = 0.001
//!
//! [sac]
//! hidden = [256, 256]
//!
//! [explore]
//! delta = 23.53
//! ```

use super::TrainError;
use crate::agent::explore::{Algo, ExploreConfig};
use crate::agent::replay::DEFAULT_CAPACITY;
use crate::agent::sac::SacConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Everything that determines a run. Defaults are the paper's (Appendix B), except the
/// environment. Field order is the order of `config.toml` (plain keys, then tables).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Task name, e.g. `Pendulum-v1`, `Hopper-v5`.
    pub env: String,
    /// Exploration rule: `sac`, `oac`, `oac2` or `oac2-trust-region`.
    pub algo: Algo,
    /// The run's seed (keys every random stream).
    pub seed: u64,
    /// Environment steps in total, warm-up included (paper: 1e6).
    pub total_steps: u64,
    /// Training environment instances `N`, stepped together.
    pub num_envs: usize,
    /// Warm-up steps with uniform random actions, rounded up to a multiple of `N`
    /// (paper: 10 000).
    pub warmup: u64,
    /// Environment steps per epoch (a multiple of `N`); also the updates per epoch (paper: 1000).
    pub epoch_steps: u64,
    /// Evaluation episodes per epoch, run as that many eval instances (paper: 10).
    pub eval_episodes: usize,
    /// Replay capacity in transitions (paper: 1e6).
    pub replay_capacity: usize,
    /// Write a checkpoint every this many epochs (and at the end, and on SIGINT/SIGTERM).
    pub checkpoint_every: u64,
    /// Task options (Gymnasium keyword arguments such as `ctrl_cost_weight`, plus
    /// `frame_skip`, `max_episode_steps`, `xml_file`), checked by [`crate::env::make`]. In TOML
    /// a table of strings or numbers (read back sorted by name; each option is independent).
    #[serde(with = "env_table")]
    pub env_options: Vec<(String, String)>,
    /// The SAC update (`[sac]`).
    pub sac: SacConfig,
    /// OAC/OAC2 exploration (`[explore]`).
    pub explore: ExploreConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            env: "Pendulum-v1".into(),
            algo: Algo::Sac,
            seed: 0,
            total_steps: 1_000_000,
            num_envs: 1,
            warmup: 10_000,
            epoch_steps: 1000,
            eval_episodes: 10,
            replay_capacity: DEFAULT_CAPACITY,
            checkpoint_every: 10,
            env_options: Vec::new(),
            sac: SacConfig::default(),
            explore: ExploreConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Warm-up steps actually taken (a multiple of `N`).
    pub fn warmup_steps(&self) -> u64 {
        self.warmup.div_ceil(self.num_envs.max(1) as u64) * self.num_envs.max(1) as u64
    }

    /// Number of epochs after the warm-up that fit in `total_steps`.
    pub fn epochs(&self) -> u64 {
        self.total_steps.saturating_sub(self.warmup_steps()) / self.epoch_steps.max(1)
    }

    /// Environment steps a complete run takes (warm-up plus whole epochs).
    pub fn run_steps(&self) -> u64 {
        self.warmup_steps() + self.epochs() * self.epoch_steps
    }

    /// Parses a TOML document (keys not given keep their defaults) and validates it. `origin`
    /// names the document in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Self, TrainError> {
        let config: TrainConfig = toml::from_str(text).map_err(|e| TrainError::ConfigFile {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads and validates the TOML file at `path`.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = crate::files::read_text(path).map_err(|source| TrainError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// The TOML text of the resolved configuration (every key), as saved in `config.toml`.
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).unwrap_or_else(|e| format!("# unprintable: {e}\n"));
        format!(
            "# oac2 run configuration (every key; defaults are the paper's Appendix B).\n\
             # sac.target_entropy, when absent, is -|A|.\n{body}"
        )
    }

    /// Builds one instance of the task with the options, as the run will: unknown tasks and
    /// option names or values are errors naming them ([`crate::env::make`]). Then checks that
    /// the memory the configuration implies ([`TrainConfig::memory`]) fits this machine's
    /// physical memory, so a run that could never fit fails before anything is created.
    pub fn check_env(&self) -> Result<(), TrainError> {
        let options = crate::env::EnvOptions {
            purpose: crate::rng::Purpose::EnvReset,
            overrides: self.env_options.clone(),
        };
        let env = crate::env::make(&self.env, 1, &options)?;
        let need = self.memory(env.obs_dim(), env.act_dim(), env.instance_bytes());
        match physical_memory() {
            Some(have) if need.total() > have as f64 => Err(TrainError::TooMuchMemory {
                need: need.describe(self),
                have: gigabytes(have as f64),
            }),
            _ => Ok(()),
        }
    }

    /// About how much memory a run of this configuration needs at its largest (the replay
    /// full), for observation and action sizes `obs_dim`, `act_dim` and environment instances
    /// of `instance_bytes` each.
    pub fn memory(&self, obs_dim: usize, act_dim: usize, instance_bytes: usize) -> Memory {
        let (o, a) = (obs_dim as f64, act_dim as f64);
        // Parameters of a [in, hidden..., out] MLP.
        let params = |inp: f64, out: f64| {
            let mut widths = vec![inp];
            widths.extend(self.sac.hidden.iter().map(|&w| w as f64));
            widths.push(out);
            widths.windows(2).map(|w| (w[0] + 1.0) * w[1]).sum::<f64>()
        };
        let widths: f64 = self.sac.hidden.iter().map(|&w| w as f64).sum();
        let batch = self.sac.batch_size as f64;
        Memory {
            // The README's formula: f32 obs, next obs, action, reward and a terminal byte.
            replay: self.replay_capacity as f64 * (4.0 * (2.0 * o + a + 1.0) + 1.0),
            // f32 weights, gradients and two Adam moments; the critics also have targets.
            networks: 4.0 * (4.0 * params(o, 2.0 * a) + 2.0 * 5.0 * params(o + a, 1.0)),
            // The minibatch and the activations of every pass over it (a generous count).
            batches: batch * (4.0 * (2.0 * o + a + 2.0) + 4.0 * 32.0 * (widths + o + a)),
            envs: (self.num_envs + self.eval_episodes) as f64
                * (instance_bytes as f64 + 8.0 * 4.0 * (o + a * a + a)),
        }
    }

    /// Checks every value's range; the error names the TOML key and the value.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |field, value: String, expected| {
            Err(TrainError::InvalidConfig {
                field,
                value,
                expected,
            })
        };
        // Floats as Rust's `{:?}` writes them: `1e300`, not three hundred digits.
        let num = |x: f64| format!("{x:?}");
        if self.env.trim().is_empty() {
            return bad("env", format!("{:?}", self.env), "a task name");
        }
        if self.num_envs == 0 {
            return bad("num_envs", "0".into(), "at least 1");
        }
        if self.num_envs > MAX_INSTANCES {
            return bad(
                "num_envs",
                self.num_envs.to_string(),
                "at most 1048576 (2^20)",
            );
        }
        if self.epoch_steps == 0 || !self.epoch_steps.is_multiple_of(self.num_envs as u64) {
            return bad(
                "epoch_steps",
                self.epoch_steps.to_string(),
                "a positive multiple of num_envs",
            );
        }
        if self.warmup_steps() == 0 {
            return bad(
                "warmup",
                "0".into(),
                "at least 1 (the replay must hold a transition before the first update)",
            );
        }
        if self.epochs() == 0 {
            return bad(
                "total_steps",
                self.total_steps.to_string(),
                "at least warmup + epoch_steps",
            );
        }
        if self.eval_episodes == 0 {
            return bad("eval_episodes", "0".into(), "at least 1");
        }
        if self.eval_episodes > MAX_INSTANCES {
            return bad(
                "eval_episodes",
                self.eval_episodes.to_string(),
                "at most 1048576 (2^20; one instance each)",
            );
        }
        if self.replay_capacity == 0 {
            return bad("replay_capacity", "0".into(), "at least 1");
        }
        if self.replay_capacity > MAX_REPLAY {
            return bad(
                "replay_capacity",
                self.replay_capacity.to_string(),
                "at most 1099511627776 (2^40) transitions",
            );
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "0".into(), "at least 1 (epochs)");
        }
        let s = &self.sac;
        if !(s.gamma >= 0.0 && s.gamma <= 1.0) {
            return bad("sac.gamma", num(s.gamma), "in [0, 1]");
        }
        if !(s.tau > 0.0 && s.tau <= 1.0) {
            return bad("sac.tau", num(s.tau), "in (0, 1]");
        }
        if s.batch_size == 0 {
            return bad("sac.batch_size", "0".into(), "at least 1");
        }
        if s.batch_size > MAX_BATCH {
            return bad(
                "sac.batch_size",
                s.batch_size.to_string(),
                "at most 16777216 (2^24)",
            );
        }
        if let Some(w) = s.hidden.iter().find(|&&w| w == 0) {
            return bad("sac.hidden", format!("{w}"), "layer widths of at least 1");
        }
        if let Some(w) = s.hidden.iter().find(|&&w| w > MAX_WIDTH) {
            return bad(
                "sac.hidden",
                format!("{w}"),
                "layer widths of at most 65536 (2^16)",
            );
        }
        if s.hidden.len() > MAX_LAYERS {
            return bad(
                "sac.hidden",
                format!("{} layers", s.hidden.len()),
                "at most 64 hidden layers",
            );
        }
        // Values beyond these pass as numbers but overflow in the first updates (α = e^x,
        // sums over a batch): bad input, refused before anything is created.
        let moderate = |x: f64| x.abs() <= MAX_MAGNITUDE;
        if !(s.lr > 0.0 && s.lr <= 1.0) {
            return bad("sac.lr", num(s.lr), "a number in (0, 1]");
        }
        if !moderate(s.beta_lb) {
            return bad("sac.beta_lb", num(s.beta_lb), MODERATE);
        }
        if let Some(h) = s.target_entropy.filter(|h| !moderate(*h)) {
            return bad("sac.target_entropy", num(h), MODERATE);
        }
        if s.init_log_alpha.abs() > MAX_LOG_ALPHA || s.init_log_alpha.is_nan() {
            return bad(
                "sac.init_log_alpha",
                num(s.init_log_alpha),
                "a number in [-20, 20] (α = e^x)",
            );
        }
        let e = &self.explore;
        if !(e.delta > 0.0 && moderate(e.delta)) {
            return bad("explore.delta", num(e.delta), "a number in (0, 1e6]");
        }
        if !moderate(e.beta_ub) {
            return bad("explore.beta_ub", num(e.beta_ub), MODERATE);
        }
        if !moderate(e.min_entropy) {
            return bad("explore.min_entropy", num(e.min_entropy), MODERATE);
        }
        Ok(())
    }
}

/// The largest magnitude of `sac.beta_lb`, `sac.target_entropy`, `explore.delta`,
/// `explore.beta_ub` and `explore.min_entropy` (the paper's are below 25).
pub const MAX_MAGNITUDE: f64 = 1e6;

/// What [`MAX_MAGNITUDE`] allows, for errors.
const MODERATE: &str = "a number in [-1e6, 1e6]";

/// The largest `|sac.init_log_alpha|`: α from 2·10⁻⁹ to 5·10⁸.
pub const MAX_LOG_ALPHA: f64 = 20.0;

/// The largest `num_envs` and `eval_episodes` (one environment instance each).
pub const MAX_INSTANCES: usize = crate::env::MAX_INSTANCES;
/// The largest `sac.batch_size`.
pub const MAX_BATCH: usize = 1 << 24;
/// The widest hidden layer of `sac.hidden`.
pub const MAX_WIDTH: usize = 1 << 16;
/// The most hidden layers of `sac.hidden`.
pub const MAX_LAYERS: usize = 64;
/// The largest `replay_capacity`.
pub const MAX_REPLAY: usize = 1 << 40;

/// The memory a configuration implies, in bytes, by part ([`TrainConfig::memory`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Memory {
    /// The replay buffer when full.
    pub replay: f64,
    /// Actor and critics with their gradients, Adam moments and target critics.
    pub networks: f64,
    /// A minibatch and the activations of the update's passes over it.
    pub batches: f64,
    /// The training and evaluation environment instances and their buffers.
    pub envs: f64,
}

impl Memory {
    /// The sum of the parts, in bytes.
    pub fn total(&self) -> f64 {
        self.replay + self.networks + self.batches + self.envs
    }

    /// "1.2 TB (replay 1.2 TB at replay_capacity = …, networks …, …)".
    fn describe(&self, c: &TrainConfig) -> String {
        format!(
            "{} (replay {} for replay_capacity = {}; networks {} for sac.hidden = {:?}; \
             minibatches {} for sac.batch_size = {}; environments {} for num_envs = {} and \
             eval_episodes = {})",
            gigabytes(self.total()),
            gigabytes(self.replay),
            c.replay_capacity,
            gigabytes(self.networks),
            c.sac.hidden,
            gigabytes(self.batches),
            c.sac.batch_size,
            gigabytes(self.envs),
            c.num_envs,
            c.eval_episodes,
        )
    }
}

/// `bytes` in GB (10⁹), or TB/MB when that reads better.
fn gigabytes(bytes: f64) -> String {
    if bytes >= 1e12 {
        format!("{:.1} TB", bytes / 1e12)
    } else if bytes >= 1e9 {
        format!("{:.1} GB", bytes / 1e9)
    } else {
        format!("{:.1} MB", bytes / 1e6)
    }
}

/// This machine's physical memory in bytes (`MemTotal` of `/proc/meminfo`; `None` elsewhere).
fn physical_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// `env_options` as a TOML table `name = value`. Values may be strings, integers, floats or
/// booleans and are kept as their text; on output a value that reads back as the same number
/// (or boolean) is written bare, anything else as a string, so the table round-trips.
mod env_table {
    use serde::de::{self, MapAccess, Visitor};
    use serde::ser::SerializeMap;
    use serde::{Deserializer, Serializer};
    use std::fmt;

    pub fn serialize<S: Serializer>(v: &[(String, String)], s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(v.len()))?;
        let mut sorted: Vec<&(String, String)> = v.iter().collect();
        sorted.sort_by(|a, b| a.0.cmp(&b.0));
        for (k, val) in sorted {
            if let Ok(i) = val.parse::<i64>()
                && i.to_string() == *val
            {
                m.serialize_entry(k, &i)?;
            } else if let Ok(f) = val.parse::<f64>()
                && f.is_finite()
                && format!("{f:?}") == *val
            {
                m.serialize_entry(k, &f)?;
            } else if val == "true" || val == "false" {
                m.serialize_entry(k, &(val == "true"))?;
            } else {
                m.serialize_entry(k, val)?;
            }
        }
        m.end()
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<(String, String)>, D::Error> {
        d.deserialize_map(Table)
    }

    struct Table;

    impl<'de> Visitor<'de> for Table {
        type Value = Vec<(String, String)>;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a table of option = string or number")
        }

        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
            let mut out = Vec::new();
            while let Some((k, v)) = map.next_entry::<String, Scalar>()? {
                out.push((k, v.0));
            }
            Ok(out)
        }
    }

    /// One option value as text.
    struct Scalar(String);

    impl<'de> de::Deserialize<'de> for Scalar {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            d.deserialize_any(ScalarVisitor)
        }
    }

    struct ScalarVisitor;

    impl<'de> Visitor<'de> for ScalarVisitor {
        type Value = Scalar;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a string, number or boolean")
        }
        fn visit_str<E: de::Error>(self, v: &str) -> Result<Scalar, E> {
            Ok(Scalar(v.to_string()))
        }
        fn visit_i64<E: de::Error>(self, v: i64) -> Result<Scalar, E> {
            Ok(Scalar(v.to_string()))
        }
        fn visit_u64<E: de::Error>(self, v: u64) -> Result<Scalar, E> {
            Ok(Scalar(v.to_string()))
        }
        fn visit_f64<E: de::Error>(self, v: f64) -> Result<Scalar, E> {
            Ok(Scalar(format!("{v:?}")))
        }
        fn visit_bool<E: de::Error>(self, v: bool) -> Result<Scalar, E> {
            Ok(Scalar(v.to_string()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_appendix_b() {
        let c = TrainConfig::default();
        assert_eq!(
            (c.total_steps, c.warmup, c.epoch_steps, c.eval_episodes),
            (1_000_000, 10_000, 1000, 10)
        );
        assert_eq!(c.replay_capacity, 1_000_000);
        assert_eq!(
            (c.sac.gamma, c.sac.tau, c.sac.batch_size),
            (0.99, 0.005, 256)
        );
        assert_eq!((c.sac.hidden.clone(), c.sac.lr), (vec![256, 256], 3e-4));
        assert_eq!(c.sac.target_entropy, None);
        assert_eq!(
            (c.explore.delta, c.explore.beta_ub, c.explore.min_entropy),
            (23.53, 4.66, -6.0)
        );
    }

    #[test]
    fn the_resolved_toml_reads_back_as_the_same_config() {
        let c = TrainConfig {
            env: "Hopper-v5".into(),
            algo: Algo::Oac2TrustRegion,
            seed: 3,
            env_options: vec![
                ("ctrl_cost_weight".into(), "0.001".into()),
                ("frame_skip".into(), "4".into()),
                ("xml_file".into(), "my model.xml".into()),
                ("reset_noise_scale".into(), "1e-3".into()),
            ],
            sac: SacConfig {
                target_entropy: Some(-2.5),
                hidden: vec![64, 32],
                ..SacConfig::default()
            },
            ..TrainConfig::default()
        };
        let text = c.to_toml();
        assert!(text.contains("algo = \"oac2-trust-region\""), "{text}");
        assert!(text.contains("frame_skip = 4"), "{text}");
        // A TOML table has no order: options come back sorted by name.
        let mut sorted = c.clone();
        sorted.env_options.sort();
        assert_eq!(
            TrainConfig::from_toml(&text, Path::new("x")).unwrap(),
            sorted
        );
        let d = TrainConfig::default();
        assert_eq!(
            TrainConfig::from_toml(&d.to_toml(), Path::new("x")).unwrap(),
            d
        );
    }

    #[test]
    fn the_range_edges_are_accepted() {
        for text in [
            "[sac]\nlr = 1.0\ninit_log_alpha = -20.0\ntarget_entropy = -1e6\n",
            "[sac]\ninit_log_alpha = 20.0\nbeta_lb = 1e6\n",
            "[explore]\ndelta = 1e6\nbeta_ub = -1e6\nmin_entropy = 1e6\n",
        ] {
            let c = TrainConfig::from_toml(text, Path::new("c.toml"));
            assert!(c.is_ok(), "{text}: {c:?}");
        }
    }

    #[test]
    fn unknown_keys_are_errors_naming_the_key() {
        for (text, key) in [
            ("bogus = 1\n", "bogus"),
            ("[sac]\ngama = 0.9\n", "gama"),
            ("[explore]\ndelta = 1.0\nepsilon = 2\n", "epsilon"),
        ] {
            let e = TrainConfig::from_toml(text, Path::new("c.toml")).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(key) && msg.contains("c.toml"), "{msg}");
        }
    }

    #[test]
    fn out_of_range_values_are_errors_naming_key_and_value() {
        for (text, key, value) in [
            ("[sac]\ngamma = 1.5\n", "sac.gamma", "1.5"),
            ("[sac]\ntau = 0.0\n", "sac.tau", "0.0"),
            ("[sac]\nlr = -1.0\n", "sac.lr", "-1.0"),
            ("[sac]\nhidden = [64, 0]\n", "sac.hidden", "0"),
            ("[explore]\ndelta = -2.0\n", "explore.delta", "-2.0"),
            // Numbers whose first updates overflow (they ended runs mid-way, blaming the
            // environment or a gradient, after the folder was written).
            ("[sac]\nlr = 1e300\n", "sac.lr", "1e300"),
            ("[sac]\nlr = 1.5\n", "sac.lr", "1.5"),
            (
                "[sac]\ninit_log_alpha = 1000.0\n",
                "sac.init_log_alpha",
                "1000.0",
            ),
            (
                "[sac]\ninit_log_alpha = -20.5\n",
                "sac.init_log_alpha",
                "-20.5",
            ),
            (
                "[sac]\ntarget_entropy = 1e308\n",
                "sac.target_entropy",
                "1e308",
            ),
            ("[sac]\nbeta_lb = -1e7\n", "sac.beta_lb", "-10000000.0"),
            ("[explore]\ndelta = 1e308\n", "explore.delta", "1e308"),
            ("[explore]\nbeta_ub = 2e6\n", "explore.beta_ub", "2000000.0"),
            (
                "[explore]\nmin_entropy = -1e300\n",
                "explore.min_entropy",
                "-1e300",
            ),
            ("checkpoint_every = 0\n", "checkpoint_every", "0"),
            ("num_envs = 3\nepoch_steps = 100\n", "epoch_steps", "100"),
        ] {
            match TrainConfig::from_toml(text, Path::new("c.toml")) {
                Err(TrainError::InvalidConfig {
                    field, value: v, ..
                }) => {
                    assert_eq!((field, v.as_str()), (key, value), "{text}")
                }
                other => panic!("{text}: unexpected {other:?}"),
            }
        }
    }
}
