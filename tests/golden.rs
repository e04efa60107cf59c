//! Parity with Gymnasium v5: every golden file replays within 1e-9, through the library and
//! through `oac2 verify-golden`; a tampered file is caught.
#![cfg(feature = "mujoco")]

use oac2::env::mujoco::golden::{DEFAULT_TOL, verify_file, verify_str};
use std::path::PathBuf;

fn fixtures() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("fixture folder")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_golden_file_replays_within_tolerance() {
    let files = fixtures();
    assert_eq!(files.len(), 8, "expected the eight golden files");
    for f in files {
        let r = verify_file(&f).unwrap();
        assert!(
            r.steps > 0 && r.values > 0,
            "{}: nothing compared",
            f.display()
        );
        assert!(
            r.passed(DEFAULT_TOL),
            "{}: worst abs {} at {}, mismatches {:?}",
            f.display(),
            r.worst_abs,
            r.worst_abs_at,
            r.mismatches
        );
    }
}

#[test]
fn a_perturbed_observation_and_a_flipped_flag_are_reported() {
    let path = fixtures()
        .into_iter()
        .find(|p| p.ends_with("Hopper-v5.json"))
        .unwrap();
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let step = &mut v["episodes"][0]["steps"][2];
    let x = step["obs"][3].as_f64().unwrap();
    step["obs"][3] = serde_json::json!(x + 1e-6);
    let r = verify_str(&v.to_string()).unwrap();
    assert!(!r.passed(DEFAULT_TOL));
    assert!(
        r.worst_abs > 0.9e-6 && r.worst_abs < 1.1e-6,
        "{}",
        r.worst_abs
    );
    assert_eq!((r.worst_abs_at.step, r.worst_abs_at.index), (Some(2), 3));

    let step = &mut v["episodes"][0]["steps"][2];
    step["obs"][3] = serde_json::json!(x);
    step["terminated"] = serde_json::json!(true);
    let r = verify_str(&v.to_string()).unwrap();
    assert!(!r.passed(DEFAULT_TOL));
    assert_eq!(r.mismatches.len(), 1, "{:?}", r.mismatches);
}

#[test]
fn a_perturbed_or_unknown_reset_info_term_is_reported_at_the_reset() {
    let path = fixtures()
        .into_iter()
        .find(|p| p.ends_with("Ant-v5.json"))
        .unwrap();
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let info = &mut v["episodes"][1]["reset_info"];
    let d = info["distance_from_origin"].as_f64().unwrap();
    info["distance_from_origin"] = serde_json::json!(d + 1e-6);
    let r = verify_str(&v.to_string()).unwrap();
    assert!(!r.passed(DEFAULT_TOL));
    assert!(
        r.worst_abs > 0.9e-6 && r.worst_abs < 1.1e-6,
        "{}",
        r.worst_abs
    );
    let at = &r.worst_abs_at;
    assert_eq!(
        (at.episode, at.step, at.what.as_str()),
        (1, None, "distance_from_origin")
    );

    let info = v["episodes"][1]["reset_info"].as_object_mut().unwrap();
    info.insert("distance_from_origin".into(), serde_json::json!(d));
    info.insert("z_position".into(), serde_json::json!(0.0));
    let r = verify_str(&v.to_string()).unwrap();
    assert!(r.worst_scaled <= DEFAULT_TOL, "{}", r.worst_scaled);
    assert_eq!(r.mismatches.len(), 1, "{:?}", r.mismatches);
    assert!(r.mismatches[0].contains("z_position"), "{:?}", r.mismatches);
}

#[cfg(feature = "cli")]
#[test]
fn verify_golden_command_passes_on_all_fixtures_and_fails_on_a_bad_tolerance() {
    let bin = env!("CARGO_BIN_EXE_oac2");
    let files = fixtures();
    // Started from another directory: the binary must find libmujoco through its rpath.
    let out = std::process::Command::new(bin)
        .arg("verify-golden")
        .args(&files)
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        text.lines().filter(|l| l.starts_with("PASS")).count(),
        8,
        "{text}"
    );

    // A file whose first recorded reward is off by 1e-6 fails, with exit code 1.
    let hopper = files
        .iter()
        .find(|p| p.ends_with("Hopper-v5.json"))
        .unwrap();
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(hopper).unwrap()).unwrap();
    let r = v["episodes"][0]["steps"][0]["reward"].as_f64().unwrap();
    v["episodes"][0]["steps"][0]["reward"] = serde_json::json!(r + 1e-6);
    let bad = std::env::temp_dir().join(format!("oac2-bad-golden-{}.json", std::process::id()));
    std::fs::write(&bad, v.to_string()).unwrap();
    let out = std::process::Command::new(bin)
        .arg("verify-golden")
        .arg(&bad)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&bad);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("FAIL"));
}

fn hopper() -> serde_json::Value {
    let path = fixtures()
        .into_iter()
        .find(|p| p.ends_with("Hopper-v5.json"))
        .unwrap();
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A recording with nothing to replay, or whose header describes another model or task,
/// does not pass: it is an error naming what is wrong.
#[test]
fn issue_12_empty_recordings_and_edited_headers_do_not_pass() {
    use serde_json::json;
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit, &str); 10] = [
        (
            "no episodes",
            |v| v["episodes"] = json!([]),
            "episodes is empty",
        ),
        (
            "no steps",
            |v| {
                for ep in v["episodes"].as_array_mut().unwrap() {
                    ep["steps"] = json!([]);
                }
            },
            "episode 0: steps is empty",
        ),
        (
            "one episode without steps",
            |v| {
                let last = v["episodes"].as_array().unwrap().len() - 1;
                v["episodes"][last]["steps"] = json!([]);
            },
            "steps is empty",
        ),
        (
            "model timestep",
            |v| v["model_timestep"] = json!(0.0),
            "`model_timestep` is 0.0",
        ),
        ("obs_dim", |v| v["obs_dim"] = json!(12), "`obs_dim` is 12"),
        ("act_dim", |v| v["act_dim"] = json!(2), "`act_dim` is 2"),
        (
            "model sha",
            |v| v["model_xml_sha256"] = json!("00".repeat(32)),
            "`model_xml_sha256`",
        ),
        (
            "xml_file",
            |v| v["make_kwargs"]["xml_file"] = json!("my_hopper.xml"),
            "`make_kwargs.xml_file` is \"my_hopper.xml\"",
        ),
        (
            "mujoco version",
            |v| v["mujoco_version"] = json!("2.3.7"),
            "`mujoco_version`",
        ),
        ("dt", |v| v["dt"] = json!(0.01), "`dt` is 0.01"),
    ];
    for (what, edit, needle) in cases {
        let mut v = hopper();
        edit(&mut v);
        let e = verify_str(&v.to_string()).expect_err(what).to_string();
        assert!(e.contains(needle), "{what}: {e}");
    }
    // Untouched, the header is accepted.
    assert!(
        verify_str(&hopper().to_string())
            .unwrap()
            .passed(DEFAULT_TOL)
    );
}

#[cfg(feature = "cli")]
#[test]
fn issue_12_a_non_finite_or_negative_tolerance_is_refused() {
    let hopper = fixtures()
        .into_iter()
        .find(|p| p.ends_with("Hopper-v5.json"))
        .unwrap();
    for tol in ["nan", "inf", "-1e-9", "-0.5"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
            .args(["verify-golden", "--tol", tol])
            .arg(&hopper)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "--tol {tol}: {out:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(tol) && stderr.contains("finite number >= 0"),
            "--tol {tol}: {stderr}"
        );
        assert!(out.stdout.is_empty(), "--tol {tol}: nothing replayed");
    }
}
