//! `oac2::export`: the safetensors file read back in Rust (names, PyTorch shapes, values,
//! metadata), the never-clobber rule, and the deterministic action recomputed in Python
//! (NumPy + `safetensors`, tests/python/load_policy.py) from the file alone, to 1e-6.

use std::fs;
use std::path::Path;
use std::process::Command;

use oac2::agent::explore::{Algo, ExploreConfig, Explorer};
use oac2::agent::policy::scale_action;
use oac2::agent::replay::{Batch, Replay};
use oac2::agent::sac::{Sac, SacConfig};
use oac2::export::{
    DEFAULT_FILE_NAME, ExportError, METADATA_KEY, PolicyMeta, export_policy, export_run,
    meta_from_config,
};
use oac2::rng::{Purpose, standard_normal, stream, uniform};
use oac2::train::TrainConfig;
use safetensors::SafeTensors;

const OBS: usize = 5;
const ACT: usize = 2;

/// An agent after `updates` SAC updates on random transitions (so the weights are trained,
/// not the initialisation).
fn trained_sac(updates: usize) -> Sac {
    let config = SacConfig {
        batch_size: 64,
        lr: 1e-3,
        ..SacConfig::default()
    };
    let mut sac = Sac::new(OBS, ACT, config, 11).unwrap();
    let mut replay = Replay::new(OBS, ACT, 1000).unwrap();
    let mut rng = stream(11, Purpose::Testing, 0);
    for _ in 0..500 {
        let s: Vec<f64> = (0..OBS).map(|_| standard_normal(&mut rng)).collect();
        let a: Vec<f64> = (0..ACT).map(|_| uniform(&mut rng, -1.0, 1.0)).collect();
        let s2: Vec<f64> = (0..OBS).map(|_| standard_normal(&mut rng)).collect();
        let r = s[0] - a[0] * a[0];
        replay.push(&s, &a, r, &s2, false).unwrap();
    }
    let mut batch = Batch::default();
    let mut sample_rng = stream(11, Purpose::Testing, 1);
    let mut noise_rng = stream(11, Purpose::Testing, 2);
    for _ in 0..updates {
        replay.sample_into(64, &mut sample_rng, &mut batch).unwrap();
        sac.update(&batch, &mut noise_rng).unwrap();
    }
    sac
}

fn bounds() -> (Vec<f64>, Vec<f64>) {
    (vec![-2.0, -0.4], vec![2.0, 1.0])
}

fn meta() -> PolicyMeta {
    PolicyMeta {
        env: Some("Test-v0".into()),
        algo: Some("oac2".into()),
        seed: Some(11),
        action_bounds: Some(bounds()),
    }
}

/// Observations spread over a few scales (row-major, `n × OBS`).
fn observations(n: usize) -> Vec<f64> {
    let mut rng = stream(3, Purpose::Testing, 7);
    (0..n * OBS)
        .map(|k| standard_normal(&mut rng) * [0.1, 1.0, 3.0][k % 3])
        .collect()
}

/// Our deterministic action, as training's evaluation computes it: `tanh(μ_T)` from the
/// explorer, scaled to the bounds.
fn our_actions(sac: &Sac, obs: &[f64]) -> Vec<f64> {
    let n = obs.len() / OBS;
    let mut explorer = Explorer::new(Algo::Oac2, ExploreConfig::default());
    let mut a = vec![0.0; n * ACT];
    explorer.act_deterministic(sac, obs, &mut a).unwrap();
    let (low, high) = bounds();
    for (k, x) in a.iter_mut().enumerate() {
        *x = scale_action(*x, low[k % ACT], high[k % ACT]);
    }
    a
}

#[test]
fn file_holds_policy_params_with_pytorch_shapes_and_metadata() {
    let sac = trained_sac(20);
    let fresh = Sac::new(OBS, ACT, sac.config.clone(), 11).unwrap();
    assert_ne!(
        sac.policy.layers()[0].weight(),
        fresh.policy.layers()[0].weight(),
        "updates changed the weights"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(DEFAULT_FILE_NAME);
    let info = export_policy(&sac, &meta(), &path, false).unwrap();
    let bytes = fs::read(&path).unwrap();
    assert_eq!(info.bytes, bytes.len());
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let ours: Vec<_> = sac
        .named_params()
        .into_iter()
        .filter(|(n, _, _)| n.starts_with("policy."))
        .collect();
    // Hidden [256, 256]: three layers, weight + bias each.
    assert_eq!(ours.len(), 6);
    assert_eq!((info.tensors, st.len()), (6, 6));
    for (name, shape, data) in &ours {
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        assert_eq!(t.shape(), shape.as_slice(), "{name}");
        let values: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(values.as_slice(), *data, "{name}");
    }
    // PyTorch nn.Linear convention: weight is [out, in].
    let w0 = st.tensor("policy.layer0.weight").unwrap();
    assert_eq!(w0.shape(), &[256, OBS]);
    assert_eq!(
        st.tensor("policy.layer2.weight").unwrap().shape(),
        &[2 * ACT, 256]
    );
    assert_eq!(
        info.parameters,
        OBS * 256 + 256 + 256 * 256 + 256 + 256 * 2 * ACT + 2 * ACT
    );

    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta_map = header.metadata().as_ref().unwrap();
    let j: serde_json::Value = serde_json::from_str(&meta_map[METADATA_KEY]).unwrap();
    assert_eq!(j["obs_dim"], OBS);
    assert_eq!(j["act_dim"], ACT);
    assert_eq!(j["sizes"], serde_json::json!([OBS, 256, 256, 2 * ACT]));
    assert_eq!(
        j["activations"],
        serde_json::json!(["relu", "relu", "identity"])
    );
    assert_eq!(j["log_std_min"], -20.0);
    assert_eq!(j["log_std_max"], 2.0);
    assert_eq!(j["action_low"], serde_json::json!([-2.0, -0.4]));
    assert_eq!(j["action_high"], serde_json::json!([2.0, 1.0]));
    assert_eq!(j["env"], "Test-v0");
    assert_eq!(j["seed"], 11);
    assert_eq!(j["params_sha256"], sac.params_sha256());

    // Same policy, same bytes (the metadata is one key, so no hash-map order leaks in).
    let again = dir.path().join("again.safetensors");
    export_policy(&sac, &meta(), &again, false).unwrap();
    assert_eq!(fs::read(&again).unwrap(), bytes);
}

#[test]
fn export_never_replaces_a_file_unless_forced() {
    let sac = trained_sac(2);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.safetensors");
    fs::write(&path, b"precious").unwrap();
    let err = export_policy(&sac, &meta(), &path, false).unwrap_err();
    assert!(
        matches!(&err, ExportError::Exists { path: p } if p == &path),
        "{err:?}"
    );
    assert!(err.to_string().contains("--force"), "{err}");
    assert_eq!(fs::read(&path).unwrap(), b"precious");
    export_policy(&sac, &meta(), &path, true).unwrap();
    assert!(SafeTensors::deserialize(&fs::read(&path).unwrap()).is_ok());
    // No temporary files are left beside it.
    let names: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("p.safetensors")]);
}

#[test]
fn force_replaces_an_earlier_export_never_a_folder_a_device_or_a_link() {
    let sac = trained_sac(2);
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("a-folder");
    fs::create_dir(&folder).unwrap();
    let target = dir.path().join("target.txt");
    fs::write(&target, b"precious").unwrap();
    let link = dir.path().join("link.safetensors");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    // `/dev/null` exists on every Unix; as root the rename would have replaced the device.
    for path in [folder.as_path(), link.as_path(), Path::new("/dev/null")] {
        for force in [false, true] {
            let err = export_policy(&sac, &meta(), path, force).unwrap_err();
            assert!(
                matches!(&err, ExportError::NotAFile { .. }),
                "{path:?}: {err:?}"
            );
        }
    }
    assert!(folder.is_dir() && fs::read_link(&link).unwrap() == target);
    assert_eq!(fs::read(&target).unwrap(), b"precious");
    use std::os::unix::fs::FileTypeExt;
    assert!(
        fs::metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device()
    );
}

#[test]
fn bad_bounds_are_refused_and_nothing_is_written() {
    let sac = trained_sac(0);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.safetensors");
    let short = PolicyMeta {
        action_bounds: Some((vec![-1.0], vec![1.0])),
        ..PolicyMeta::default()
    };
    assert!(matches!(
        export_policy(&sac, &short, &path, false).unwrap_err(),
        ExportError::BoundsShape {
            field: "low",
            expected: ACT,
            got: 1
        }
    ));
    let inverted = PolicyMeta {
        action_bounds: Some((vec![-1.0, 1.0], vec![1.0, f64::NAN])),
        ..PolicyMeta::default()
    };
    assert!(matches!(
        export_policy(&sac, &inverted, &path, false).unwrap_err(),
        ExportError::BadBounds { index: 1, .. }
    ));
    assert!(!path.exists());
}

#[test]
fn run_export_names_a_missing_or_policy_less_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.safetensors");
    let missing = dir.path().join("nope");
    assert!(matches!(
        export_run(&missing, &out, false).unwrap_err(),
        ExportError::RunNotFound { path } if path == missing
    ));
    assert!(matches!(
        export_run(dir.path(), &out, false).unwrap_err(),
        ExportError::Train(oac2::train::TrainError::NoCheckpoint { .. })
    ));
    assert!(!out.exists());
}

#[test]
fn metadata_from_a_config_has_the_env_action_bounds() {
    let config = TrainConfig {
        env: "Pendulum-v1".into(),
        algo: Algo::Oac,
        seed: 4,
        ..TrainConfig::default()
    };
    let m = meta_from_config(&config).unwrap();
    // Gymnasium Pendulum-v1: torque in [−2, 2].
    assert_eq!(m.action_bounds, Some((vec![-2.0], vec![2.0])));
    assert_eq!(
        (m.env.as_deref(), m.algo.as_deref(), m.seed),
        (Some("Pendulum-v1"), Some("oac"), Some(4))
    );
}

/// Runs the NumPy loader; `None` (with the reason) when python3 or its modules are missing.
fn python_actions(policy: &Path, obs: &[f64]) -> Result<Vec<Vec<f64>>, String> {
    python_actions_dim(policy, obs, OBS)
}

/// [`python_actions`] for observations of length `obs_dim`.
fn python_actions_dim(policy: &Path, obs: &[f64], obs_dim: usize) -> Result<Vec<Vec<f64>>, String> {
    let dir = policy.parent().unwrap();
    let rows: Vec<&[f64]> = obs.chunks(obs_dim).collect();
    let obs_path = dir.join("obs.json");
    fs::write(&obs_path, serde_json::to_string(&rows).unwrap()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/load_policy.py");
    let probe = Command::new("python3")
        .args(["-c", "import numpy, safetensors.numpy"])
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if !probe.status.success() {
        return Err(format!(
            "python3 lacks numpy or safetensors ({})",
            String::from_utf8_lossy(&probe.stderr).trim()
        ));
    }
    let out = Command::new("python3")
        .arg(&script)
        .arg(policy)
        .arg(&obs_path)
        .output()
        .expect("python3 ran a moment ago");
    assert!(
        out.status.success(),
        "load_policy.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    Ok(j["action"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| {
            row.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect())
}

#[test]
fn python_numpy_forward_pass_gives_our_deterministic_action() {
    let sac = trained_sac(30);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(DEFAULT_FILE_NAME);
    export_policy(&sac, &meta(), &path, false).unwrap();
    let n = 16;
    let obs = observations(n);
    let ours = our_actions(&sac, &obs);
    let theirs = match python_actions(&path, &obs) {
        Ok(a) => a,
        Err(why) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CI must run the Python check: {why}"
            );
            eprintln!("skipping the Python check: {why}");
            return;
        }
    };
    assert_eq!(theirs.len(), n);
    let mut worst = 0.0f64;
    for (i, row) in theirs.iter().enumerate() {
        assert_eq!(row.len(), ACT);
        for (j, &x) in row.iter().enumerate() {
            worst = worst.max((x - ours[i * ACT + j]).abs());
        }
    }
    eprintln!("worst |python − rust| deterministic action: {worst:e}");
    assert!(worst <= 1e-6, "worst difference {worst:e}");
    // The actions are not trivially equal (e.g. all saturated at a bound).
    let spread = ours.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x))
        - ours.iter().fold(f64::INFINITY, |m, &x| m.min(x));
    assert!(spread > 0.05, "actions barely vary: spread {spread}");
}

#[test]
fn cli_export_reports_a_run_without_a_saved_policy() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let oac2 = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(env!("CARGO_BIN_EXE_oac2"))
            .args(args)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, stderr) = oac2(&["export".as_ref(), run.as_os_str()]);
    assert_eq!(code, Some(1));
    assert!(stderr.contains("does not exist"), "{stderr}");
    fs::create_dir_all(&run).unwrap();
    let (code, stderr) = oac2(&[
        "export".as_ref(),
        run.as_os_str(),
        "--format".as_ref(),
        "safetensors".as_ref(),
    ]);
    assert_eq!(code, Some(1));
    assert!(stderr.contains("no checkpoint in"), "{stderr}");
    assert!(!run.join(DEFAULT_FILE_NAME).exists());
    // An unknown format is a usage error (exit 2).
    let (code, _) = oac2(&[
        "export".as_ref(),
        run.as_os_str(),
        "--format".as_ref(),
        "onnx".as_ref(),
    ]);
    assert_eq!(code, Some(2));
}

/// The whole path a user takes: `oac2 train` (a short Pendulum run), `oac2 export RUN`, then
/// the file alone in Python gives the deterministic action of the run's saved policy.
#[test]
fn exported_training_run_reproduces_its_deterministic_action_in_python() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("Pendulum-v1_oac2_s3");
    let oac2 = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_oac2"))
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "oac2 {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let run_s = run.to_str().unwrap();
    oac2(&[
        "train",
        "--env",
        "Pendulum-v1",
        "--algo",
        "oac2",
        "--seed",
        "3",
        "--total-steps",
        "700",
        "--warmup",
        "300",
        "--epoch-steps",
        "200",
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        "1",
        "--out",
        run_s,
    ]);
    oac2(&["export", run_s]);
    let file = run.join(DEFAULT_FILE_NAME);
    let (config, sac) = oac2::train::load_policy(&run).unwrap();
    assert_eq!((sac.obs_dim(), sac.act_dim()), (3, 1));
    let n = 12;
    let mut r = stream(5, Purpose::Testing, 0);
    let obs: Vec<f64> = (0..n * 3).map(|_| uniform(&mut r, -8.0, 8.0)).collect();
    let mut ours = vec![0.0; n];
    Explorer::new(config.algo, config.explore)
        .act_deterministic(&sac, &obs, &mut ours)
        .unwrap();
    for x in &mut ours {
        *x = scale_action(*x, -2.0, 2.0);
    }
    let theirs = match python_actions_dim(&file, &obs, 3) {
        Ok(a) => a,
        Err(why) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CI must run the Python check: {why}"
            );
            eprintln!("skipping the Python check: {why}");
            return;
        }
    };
    let worst = theirs
        .iter()
        .zip(&ours)
        .map(|(row, &a)| {
            assert_eq!(row.len(), 1);
            (row[0] - a).abs()
        })
        .fold(0.0f64, f64::max);
    assert!(worst <= 1e-6, "worst |python − rust| {worst:e}");
}
