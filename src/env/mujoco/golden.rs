//! Replaying golden-format files (`shared/golden/*.json`, recorded from Gymnasium 1.x on MuJoCo
//! 3.17.0) through [`BatchEnv`]: how parity with Gymnasium is checked, here and on a user's
//! machine (`oac2 verify-golden`).
//!
//! Per episode: [`BatchEnv::set_state`] with the recorded `init_qpos`/`init_qvel` (Gymnasium's
//! reset without the noise), compare `obs0` and the reset `info` (`reset_info`), then for
//! every recorded step apply its action and compare obs, qpos, qvel, reward, every `info`
//! term, and the terminated/truncated flags.
//! The task and its options come from the file's `env_id` and `make_kwargs` (`xml_file` names
//! Gymnasium's bundled file and is ignored: the embedded model is used).
//!
//! A value passes when `|got − want| ≤ tol · max(1, |want|)`; the report gives the worst
//! absolute and relative errors and where they occur.

use super::{BatchEnv, MujocoConfig};
use crate::env::{EnvError, StepOut, VecEnv};
use serde_json::Value;
use std::path::Path;
use thiserror::Error;

/// Default tolerance of [`GoldenReport::passed`].
pub const DEFAULT_TOL: f64 = 1e-9;

/// Errors reading or replaying a golden file.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum GoldenError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The text is not a golden file (bad JSON or a missing or mistyped field); the message names it.
    #[error("not a golden file: {0}")]
    Format(String),
    /// A header field disagrees with the task replayed (the recording is of something else).
    #[error("header field `{field}` is {found}, but {expected}")]
    Header {
        /// The header field, e.g. `obs_dim` or `model_xml_sha256`.
        field: &'static str,
        /// Its value in the file.
        found: String,
        /// What the task replayed has.
        expected: String,
    },
    /// Building or stepping the environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// Where a compared value sits.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Location {
    /// Episode number within the file, from 0.
    pub episode: usize,
    /// `None` for the observation after reset.
    pub step: Option<usize>,
    /// `obs`, `qpos`, `qvel`, `reward` or an info key.
    pub what: String,
    /// Index within `what` (0 for scalars).
    pub index: usize,
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.step {
            Some(s) => write!(f, "episode {} step {} ", self.episode, s)?,
            None => write!(f, "episode {} reset ", self.episode)?,
        }
        write!(f, "{}[{}]", self.what, self.index)
    }
}

/// The result of replaying one file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoldenReport {
    /// The task replayed.
    pub env_id: String,
    /// Episodes replayed.
    pub episodes: usize,
    /// Steps replayed, over all episodes.
    pub steps: usize,
    /// Values compared.
    pub values: usize,
    /// Largest `|got − want|`.
    pub worst_abs: f64,
    /// Where [`GoldenReport::worst_abs`] occurred.
    pub worst_abs_at: Location,
    /// Largest `|got − want| / |want|` over values with `want ≠ 0`.
    pub worst_rel: f64,
    /// Where [`GoldenReport::worst_rel`] occurred.
    pub worst_rel_at: Location,
    /// Largest `|got − want| / max(1, |want|)`: what the tolerance bounds.
    pub worst_scaled: f64,
    /// Flag disagreements and missing terms, one line each.
    pub mismatches: Vec<String>,
}

impl GoldenReport {
    /// No mismatch and every value within `tol`.
    pub fn passed(&self, tol: f64) -> bool {
        self.mismatches.is_empty() && self.worst_scaled <= tol
    }

    fn compare(&mut self, got: f64, want: f64, at: impl Fn() -> Location) {
        self.values += 1;
        let (abs, rel, scaled) = if got == want || (got.is_nan() && want.is_nan()) {
            (0.0, 0.0, 0.0)
        } else {
            let d = (got - want).abs();
            let d = if d.is_nan() { f64::INFINITY } else { d };
            let rel = if want != 0.0 {
                d / want.abs()
            } else {
                f64::INFINITY
            };
            (d, rel, d / want.abs().max(1.0))
        };
        if abs > self.worst_abs {
            self.worst_abs = abs;
            self.worst_abs_at = at();
        }
        if rel > self.worst_rel {
            self.worst_rel = rel;
            self.worst_rel_at = at();
        }
        self.worst_scaled = self.worst_scaled.max(scaled);
    }
}

/// Replays the golden file at `path`.
pub fn verify_file(path: &Path) -> Result<GoldenReport, GoldenError> {
    let text = std::fs::read_to_string(path).map_err(|source| GoldenError::Io {
        path: path.display().to_string(),
        source,
    })?;
    verify_str(&text)
}

/// Gymnasium's model file of each task and its SHA-256 (`model_xml_sha256` of the recordings
/// and of `shared/models/*.facts.json`): a recording of any other model is not of this task.
const GYMNASIUM_MODELS: &[(&str, &str, &str)] = &[
    (
        "Ant-v5",
        "ant.xml",
        "cd5f83ef0ea35b0969e65d360c5bacd5b74ccaef6b27e4433b5168c605e3e2be",
    ),
    (
        "HalfCheetah-v5",
        "half_cheetah.xml",
        "11797a5d69e8ac955e89ca6fdd3a0087f1c990094fda401ac51420de1b6c5494",
    ),
    (
        "Hopper-v5",
        "hopper.xml",
        "3ce93a055ffdcd83c0c701d2400768e40d2cbb9532f3c4ae33377c27f8b39f9e",
    ),
    (
        "InvertedPendulum-v5",
        "inverted_pendulum.xml",
        "80910a9af85cd47072be82d6f92c5e6a115d0eecc3eb464e58542b285c89fb7f",
    ),
    (
        "Walker2d-v5",
        "walker2d_v5.xml",
        "6bed53a6cc3ca73c4fe8ac3486d3b4228927264a6454f4ef16d3eed3c58bc09d",
    ),
];

/// Checks the header of `root` against the task `env` replays: the model (file name and
/// SHA-256), the MuJoCo version, the sizes, the action bounds and the control step.
fn check_header(root: &Value, env: &BatchEnv, env_id: &str) -> Result<(), GoldenError> {
    let mismatch = |field, found: &Value, expected: String| {
        Err(GoldenError::Header {
            field,
            found: found.to_string(),
            expected,
        })
    };
    let (_, xml, sha) = GYMNASIUM_MODELS
        .iter()
        .find(|(id, _, _)| *id == env_id)
        .ok_or_else(|| GoldenError::Format(format!("no Gymnasium model known for {env_id}")))?;
    let found = field(root, "model_xml_sha256")?;
    if found.as_str() != Some(sha) {
        return mismatch(
            "model_xml_sha256",
            found,
            format!("{env_id} is Gymnasium's {xml} with SHA-256 {sha}"),
        );
    }
    if let Some(found) = root.get("make_kwargs").and_then(|k| k.get("xml_file"))
        && found.as_str() != Some(xml)
    {
        return mismatch(
            "make_kwargs.xml_file",
            found,
            format!("{env_id} replays Gymnasium's {xml}"),
        );
    }
    if let Some(found) = root.get("mujoco_version")
        && found.as_str() != Some(crate::env::mujoco::MUJOCO_VERSION)
    {
        return mismatch(
            "mujoco_version",
            found,
            format!(
                "this build replays MuJoCo {}",
                crate::env::mujoco::MUJOCO_VERSION
            ),
        );
    }
    for (name, ours) in [("obs_dim", env.obs_dim()), ("act_dim", env.act_dim())] {
        let found = field(root, name)?;
        if found.as_u64() != Some(ours as u64) {
            return mismatch(name, found, format!("{env_id} has {ours}"));
        }
    }
    let (low, high) = env.action_bounds();
    for (name, ours) in [("action_low", low), ("action_high", high)] {
        if let Some(found) = root.get(name)
            && floats(found)? != ours
        {
            return mismatch(name, found, format!("{env_id}'s bounds are {ours:?}"));
        }
    }
    if let Some(found) = root.get("model_timestep") {
        let ours = env.model().opt().timestep;
        if float(found)? != ours {
            return mismatch(
                "model_timestep",
                found,
                format!("{env_id}'s model has {ours}"),
            );
        }
    }
    if let Some(found) = root.get("dt") {
        let dt = env.model().opt().timestep * env.frame_skip() as f64;
        if float(found)? != dt {
            return mismatch("dt", found, format!("timestep × frame_skip = {dt}"));
        }
    }
    Ok(())
}

/// Replays a golden file given as JSON text.
pub fn verify_str(text: &str) -> Result<GoldenReport, GoldenError> {
    let root: Value = serde_json::from_str(text).map_err(|e| GoldenError::Format(e.to_string()))?;
    let env_id = field(&root, "env_id")?
        .as_str()
        .ok_or_else(|| GoldenError::Format("env_id is not a string".into()))?;
    let mut config = MujocoConfig::new(env_id)?;
    if let Some(kw) = root.get("make_kwargs").and_then(Value::as_object) {
        for (k, v) in kw {
            if k != "xml_file" {
                config.set(k, &option_text(v))?;
            }
        }
    }
    if let Some(fs) = root.get("frame_skip") {
        config.set("frame_skip", &option_text(fs))?;
    }
    if let Some(m) = root.get("max_episode_steps") {
        config.set("max_episode_steps", &option_text(m))?;
    }
    let mut env = BatchEnv::new(config, 1)?;
    check_header(&root, &env, env_id)?;
    env.set_auto_reset(false);
    let names: Vec<&'static str> = env.term_names().to_vec();
    let (od, nt) = (env.obs_dim(), names.len());
    let mut out = StepOut::new(1, od, nt);
    let mut obs = vec![0.0; od];
    let mut report = GoldenReport {
        env_id: env_id.to_string(),
        ..GoldenReport::default()
    };
    let episodes = field(&root, "episodes")?
        .as_array()
        .ok_or_else(|| GoldenError::Format("episodes is not a list".into()))?;
    if episodes.is_empty() {
        return Err(GoldenError::Format(
            "episodes is empty: nothing to replay".into(),
        ));
    }
    for (e, ep) in episodes.iter().enumerate() {
        report.episodes += 1;
        let qpos = floats(field(ep, "init_qpos")?)?;
        let qvel = floats(field(ep, "init_qvel")?)?;
        env.set_state(0, &qpos, &qvel)?;
        env.observe(0, &mut obs);
        compare_vec(
            &mut report,
            &obs,
            &floats(field(ep, "obs0")?)?,
            e,
            None,
            "obs",
        );
        if let Some(info) = ep.get("reset_info").and_then(Value::as_object) {
            let ours = env.reset_info(0);
            for (k, v) in info {
                match ours.iter().find(|(n, _)| n == k) {
                    Some(&(_, got)) => {
                        let want = float(v)?;
                        report.compare(got, want, || loc(e, None, k, 0));
                    }
                    None => report
                        .mismatches
                        .push(format!("episode {e} reset: info `{k}` is not computed")),
                }
            }
        }
        let steps = field(ep, "steps")?
            .as_array()
            .ok_or_else(|| GoldenError::Format("steps is not a list".into()))?;
        if steps.is_empty() {
            // It would pass without a step compared.
            return Err(GoldenError::Format(format!(
                "episode {e}: steps is empty: nothing to replay"
            )));
        }
        for (s, st) in steps.iter().enumerate() {
            report.steps += 1;
            let action = floats(field(st, "action")?)?;
            env.step(&action, &mut out)?;
            let at = Some(s);
            compare_vec(
                &mut report,
                &out.final_obs,
                &floats(field(st, "obs")?)?,
                e,
                at,
                "obs",
            );
            if let Some(q) = st.get("qpos") {
                compare_vec(&mut report, env.qpos(0), &floats(q)?, e, at, "qpos");
            }
            if let Some(v) = st.get("qvel") {
                compare_vec(&mut report, env.qvel(0), &floats(v)?, e, at, "qvel");
            }
            let want = float(field(st, "reward")?)?;
            report.compare(out.reward[0], want, || loc(e, at, "reward", 0));
            if let Some(info) = st.get("info").and_then(Value::as_object) {
                for (k, v) in info {
                    match names.iter().position(|n| n == k) {
                        Some(j) => {
                            let want = float(v)?;
                            report.compare(out.terms[j], want, || loc(e, at, k, 0));
                        }
                        None => report
                            .mismatches
                            .push(format!("episode {e} step {s}: info `{k}` is not computed")),
                    }
                }
            }
            for (flag, got) in [
                ("terminated", out.terminated[0]),
                ("truncated", out.truncated[0]),
            ] {
                let want = field(st, flag)?
                    .as_bool()
                    .ok_or_else(|| GoldenError::Format(format!("{flag} is not a boolean")))?;
                if got != want {
                    report.mismatches.push(format!(
                        "episode {e} step {s}: {flag} is {got}, recorded {want}"
                    ));
                }
            }
            if out.unstable[0] {
                report.mismatches.push(format!(
                    "episode {e} step {s}: MuJoCo flagged the simulation unstable"
                ));
            }
        }
    }
    Ok(report)
}

fn loc(episode: usize, step: Option<usize>, what: &str, index: usize) -> Location {
    Location {
        episode,
        step,
        what: what.to_string(),
        index,
    }
}

fn compare_vec(
    report: &mut GoldenReport,
    got: &[f64],
    want: &[f64],
    e: usize,
    s: Option<usize>,
    what: &'static str,
) {
    if got.len() != want.len() {
        report.mismatches.push(format!(
            "episode {e} step {s:?}: {what} has {} values, recorded {}",
            got.len(),
            want.len()
        ));
        return;
    }
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        report.compare(*g, *w, || loc(e, s, what, i));
    }
}

fn field<'a>(v: &'a Value, key: &str) -> Result<&'a Value, GoldenError> {
    v.get(key)
        .ok_or_else(|| GoldenError::Format(format!("missing field `{key}`")))
}

/// A number, or one of the strings `inf`, `-inf`, `nan` the recorder writes.
fn float(v: &Value) -> Result<f64, GoldenError> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => match s.as_str() {
            "inf" => Some(f64::INFINITY),
            "-inf" => Some(f64::NEG_INFINITY),
            "nan" => Some(f64::NAN),
            t => t.parse().ok(),
        },
        _ => None,
    }
    .ok_or_else(|| GoldenError::Format(format!("expected a number, found {v}")))
}

fn floats(v: &Value) -> Result<Vec<f64>, GoldenError> {
    v.as_array()
        .ok_or_else(|| GoldenError::Format(format!("expected a list of numbers, found {v}")))?
        .iter()
        .map(float)
        .collect()
}

/// A `make_kwargs` value in the text form [`MujocoConfig::set`] reads.
fn option_text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Array(items) => items.iter().map(option_text).collect::<Vec<_>>().join(","),
        other => other.to_string(),
    }
}
