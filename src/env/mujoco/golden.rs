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
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("not a golden file: {0}")]
    Format(String),
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// Where a compared value sits.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Location {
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
    pub env_id: String,
    pub episodes: usize,
    pub steps: usize,
    /// Values compared.
    pub values: usize,
    pub worst_abs: f64,
    pub worst_abs_at: Location,
    pub worst_rel: f64,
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
