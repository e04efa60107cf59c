//! Learning-curve plots: loading run folders, the band maths on hand-computed inputs, typed
//! errors naming file and column, and real images of the requested size.

use std::fs;
use std::path::{Path, PathBuf};

use oac2::rng::{Purpose, standard_normal, stream};
use oac2::train::plot::{
    Aggregate, MetaSource, PlotError, PlotOptions, aggregate, aggregate_with, concave_table,
    interpolate, load_run, mean_std, parse_run_name, plot_runs, trailing_mean,
};
use proptest::prelude::*;

const HEADER: &str = "epoch,env_steps,eval_return_mean,eval_return_std";

/// Writes a run folder `root/name` with `metrics.csv` rows `(env_steps, return)` and, when
/// given, a `concave_fraction` column and a `run.json`.
fn write_run(
    root: &Path,
    name: &str,
    rows: &[(f64, f64)],
    concave: Option<&[f64]>,
    run_json: Option<&str>,
) -> PathBuf {
    let dir = root.join(name);
    fs::create_dir_all(&dir).unwrap();
    let mut csv = String::from(HEADER);
    if concave.is_some() {
        csv.push_str(",concave_fraction");
    }
    csv.push('\n');
    for (i, (s, r)) in rows.iter().enumerate() {
        csv.push_str(&format!("{},{s},{r},1.0", i + 1));
        if let Some(c) = concave {
            csv.push_str(&format!(",{}", c[i]));
        }
        csv.push('\n');
    }
    fs::write(dir.join("metrics.csv"), csv).unwrap();
    if let Some(j) = run_json {
        fs::write(dir.join("run.json"), j).unwrap();
    }
    dir
}

#[test]
fn interpolation_is_linear_between_samples() {
    let xs = [0.0, 10.0, 30.0];
    let ys = [0.0, 100.0, 60.0];
    let got = interpolate(&xs, &ys, &[0.0, 2.5, 10.0, 20.0, 30.0]);
    // 2.5 is a quarter of [0,10]: 25; 20 is half of [10,30]: (100+60)/2.
    assert_eq!(got, vec![0.0, 25.0, 100.0, 80.0, 60.0]);
}

#[test]
fn mean_std_is_the_population_formula() {
    // Seeds 1, 2, 3 at one point: mean 2, variance ((1)+(0)+(1))/3.
    let (m, s) = mean_std(&[vec![1.0, 10.0], vec![2.0, 10.0], vec![3.0, 10.0]]);
    assert_eq!(m, vec![2.0, 10.0]);
    assert!((s[0] - (2.0f64 / 3.0).sqrt()).abs() < 1e-15);
    assert_eq!(s[1], 0.0);
}

#[test]
fn band_is_mean_and_std_of_seeds_interpolated_onto_a_common_grid() {
    let dir = tempfile::tempdir().unwrap();
    // Seed A sampled at 0, 10, 20; seed B only at 0 and 20 (so B(10) = 20 by interpolation).
    let a = write_run(
        dir.path(),
        "Hopper-v5_oac2_s0",
        &[(0.0, 0.0), (10.0, 10.0), (20.0, 20.0)],
        None,
        None,
    );
    let b = write_run(
        dir.path(),
        "Hopper-v5_oac2_s1",
        &[(0.0, 10.0), (20.0, 30.0)],
        None,
        None,
    );
    let runs = vec![load_run(&a).unwrap(), load_run(&b).unwrap()];
    let curves = aggregate(&runs, 3).unwrap();
    assert_eq!(curves.len(), 1);
    let c = &curves[0];
    assert_eq!(
        (c.env.as_str(), c.algo.as_str(), c.seeds),
        ("Hopper-v5", "oac2", 2)
    );
    assert_eq!(c.steps, vec![0.0, 10.0, 20.0]);
    // A = (0, 10, 20), B = (10, 20, 30): mean (5, 15, 25), population std 5 everywhere.
    assert_eq!(c.mean, vec![5.0, 15.0, 25.0]);
    assert_eq!(c.std, vec![5.0, 5.0, 5.0]);
}

/// The IQM aggregate, by hand: four seeds with returns 0, 10, 20, 1000 at step 0 and 10, 30,
/// 50, 70 at step 10. The IQM of four values keeps the middle two: (10 + 20)/2 = 15 and
/// (30 + 50)/2 = 40, while the mean is 257.5 and 40. A resample's IQM is the largest value
/// whenever three or four of its four draws are the largest (probability 4·3/4⁴ + 1/4⁴ = 13/256
/// ≈ 5.1 % > 2.5 %), so the 95 % interval is exactly [smallest, largest]: [0, 1000] and
/// [10, 70]. The draws are the same on every call, and a bad level is refused.
#[test]
fn iqm_band_is_the_interquartile_mean_with_a_bootstrap_interval() {
    let dir = tempfile::tempdir().unwrap();
    let runs: Vec<_> = [(0.0, 10.0), (10.0, 30.0), (20.0, 50.0), (1000.0, 70.0)]
        .iter()
        .enumerate()
        .map(|(k, &(r0, r1))| {
            let name = format!("Ant-v5_sac_s{k}");
            load_run(&write_run(
                dir.path(),
                &name,
                &[(0.0, r0), (10.0, r1)],
                None,
                None,
            ))
            .unwrap()
        })
        .collect();
    let curves = aggregate_with(&runs, 2, Aggregate::IQM_95).unwrap();
    let c = &curves[0];
    assert_eq!(c.center, vec![15.0, 40.0]);
    assert_eq!(c.mean, vec![257.5, 40.0]);
    assert_eq!(
        (c.lower.clone(), c.upper.clone()),
        (vec![0.0, 10.0], vec![1000.0, 70.0])
    );
    // At 80 %, the 10 % quantile is above the 5.1 % mass at the smallest value.
    let narrow = Aggregate::Iqm {
        confidence: 0.8,
        resamples: 20_000,
        seed: 3,
    };
    let n = &aggregate_with(&runs, 2, narrow).unwrap()[0];
    assert!(n.lower[1] > 10.0 && n.upper[1] < 70.0, "{n:?}");
    assert!(n.lower[1] <= 40.0 && 40.0 <= n.upper[1], "{n:?}");
    let again = aggregate_with(&runs, 2, Aggregate::IQM_95).unwrap();
    assert_eq!((&again[0].lower, &again[0].upper), (&c.lower, &c.upper));
    let bad = Aggregate::Iqm {
        confidence: 1.5,
        resamples: 2000,
        seed: 0,
    };
    assert!(matches!(
        aggregate_with(&runs, 2, bad),
        Err(PlotError::BadInterval { .. })
    ));
}

#[test]
fn grid_spans_only_the_steps_every_seed_covers() {
    let dir = tempfile::tempdir().unwrap();
    let long = write_run(
        dir.path(),
        "Ant-v5_sac_s0",
        &[(1000.0, 1.0), (2000.0, 2.0), (3000.0, 3.0), (4000.0, 4.0)],
        None,
        None,
    );
    let short = write_run(
        dir.path(),
        "Ant-v5_sac_s1",
        &[(500.0, 1.0), (2500.0, 2.0)],
        None,
        None,
    );
    let runs = vec![load_run(&long).unwrap(), load_run(&short).unwrap()];
    let c = &aggregate(&runs, 11).unwrap()[0];
    assert_eq!(c.steps.len(), 11);
    assert_eq!(c.steps[0], 1000.0);
    assert_eq!(c.steps[10], 2500.0);
    // Disjoint ranges are an error naming the group.
    let late = write_run(
        dir.path(),
        "Ant-v5_sac_s2",
        &[(5000.0, 1.0), (6000.0, 2.0)],
        None,
        None,
    );
    let runs = vec![load_run(&long).unwrap(), load_run(&late).unwrap()];
    let err = aggregate(&runs, 11).unwrap_err();
    assert!(
        matches!(&err, PlotError::NoCommonSteps { env, algo, .. } if env == "Ant-v5" && algo == "sac"),
        "{err:?}"
    );
}

#[test]
fn concave_table_averages_per_run_means() {
    let dir = tempfile::tempdir().unwrap();
    let rows = [(1000.0, 1.0), (2000.0, 2.0)];
    let r1 = write_run(
        dir.path(),
        "Hopper-v5_oac2_s0",
        &rows,
        Some(&[0.1, 0.2]),
        None,
    );
    let r2 = write_run(
        dir.path(),
        "Hopper-v5_oac2_s1",
        &rows,
        Some(&[0.3, 0.3]),
        None,
    );
    let r3 = write_run(dir.path(), "Hopper-v5_sac_s0", &rows, None, None);
    let runs: Vec<_> = [r1, r2, r3].iter().map(|p| load_run(p).unwrap()).collect();
    let table = concave_table(&runs);
    assert_eq!(table.len(), 1, "runs without the column are left out");
    let row = &table[0];
    assert_eq!(
        (row.env.as_str(), row.algo.as_str(), row.runs),
        ("Hopper-v5", "oac2", 2)
    );
    // Per-run means 0.15 and 0.3: mean 0.225, population std 0.075.
    assert!((row.mean - 0.225).abs() < 1e-12, "{}", row.mean);
    assert!((row.std - 0.075).abs() < 1e-12, "{}", row.std);
}

#[test]
fn missing_column_error_names_file_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("Hopper-v5_sac_s0");
    fs::create_dir_all(&run).unwrap();
    fs::write(
        run.join("metrics.csv"),
        "epoch,env_steps,eval_return_std\n1,1000,3.0\n",
    )
    .unwrap();
    let err = load_run(&run).unwrap_err();
    match &err {
        PlotError::MissingColumn { path, column } => {
            assert_eq!(path, &run.join("metrics.csv"));
            assert_eq!(*column, "eval_return_mean");
        }
        other => panic!("{other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("metrics.csv") && msg.contains("eval_return_mean"),
        "{msg}"
    );
}

#[test]
fn bad_cells_name_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("Hopper-v5_sac_s0");
    fs::create_dir_all(&run).unwrap();
    fs::write(
        run.join("metrics.csv"),
        format!("{HEADER}\n1,1000,3.0,1.0\n2,2000,nan,1.0\n"),
    )
    .unwrap();
    let err = load_run(&run).unwrap_err();
    assert!(
        matches!(&err, PlotError::BadNumber { line: 3, column, value, .. } if column == "eval_return_mean" && value == "nan"),
        "{err:?}"
    );
    fs::write(
        run.join("metrics.csv"),
        format!("{HEADER}\n1,2000,3.0,1.0\n2,1000,4.0,1.0\n"),
    )
    .unwrap();
    assert!(matches!(
        load_run(&run).unwrap_err(),
        PlotError::StepsNotIncreasing { line: 3, .. }
    ));
    fs::write(run.join("metrics.csv"), format!("{HEADER}\n1,1000,3.0\n")).unwrap();
    assert!(matches!(
        load_run(&run).unwrap_err(),
        PlotError::RowLength {
            line: 2,
            expected: 4,
            found: 3,
            ..
        }
    ));
    fs::write(run.join("metrics.csv"), format!("{HEADER}\n")).unwrap();
    assert!(matches!(
        load_run(&run).unwrap_err(),
        PlotError::NoRows { .. }
    ));
}

#[test]
fn run_identity_from_run_json_or_folder_name() {
    let m = parse_run_name("HalfCheetah-v5_oac_s12").unwrap();
    assert_eq!(
        (m.env.as_str(), m.algo.as_str(), m.seed),
        ("HalfCheetah-v5", "oac", Some(12))
    );
    let m = parse_run_name("Pendulum-v1_sac").unwrap();
    assert_eq!(
        (m.env.as_str(), m.algo.as_str(), m.seed),
        ("Pendulum-v1", "sac", None)
    );
    assert!(parse_run_name("justaname").is_none());
    assert!(parse_run_name("_sac").is_none());

    let dir = tempfile::tempdir().unwrap();
    let rows = [(1.0, 1.0)];
    let named = write_run(
        dir.path(),
        "whatever",
        &rows,
        None,
        Some(r#"{"env": "Walker2d-v5", "algo": "oac2", "seed": 4}"#),
    );
    let r = load_run(&named).unwrap();
    assert_eq!(r.meta.source, MetaSource::RunJson);
    assert_eq!(
        (r.meta.env.as_str(), r.meta.algo.as_str(), r.meta.seed),
        ("Walker2d-v5", "oac2", Some(4))
    );
    let unnamed = write_run(dir.path(), "whatever2", &rows, None, None);
    assert!(matches!(
        load_run(&unnamed).unwrap_err(),
        PlotError::UnknownRunName { path } if path == unnamed
    ));
    let broken = write_run(dir.path(), "x_sac", &rows, None, Some("{\"env\": 3}"));
    assert!(matches!(
        load_run(&broken).unwrap_err(),
        PlotError::RunJson { path, .. } if path == broken.join("run.json")
    ));
}

/// Three seeds each of SAC and OAC2 on one env, noisy saturating curves.
fn synthetic_runs(root: &Path) -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    for (k, (algo, scale)) in [("sac", 2500.0), ("oac2", 3100.0)].into_iter().enumerate() {
        for seed in 0..3u64 {
            let mut rng = stream(seed, Purpose::Testing, k as u64);
            let rows: Vec<(f64, f64)> = (1..=50)
                .map(|e| {
                    let s = e as f64 * 5000.0 + seed as f64 * 300.0;
                    let r =
                        scale * (1.0 - (-s / 80_000.0).exp()) + 120.0 * standard_normal(&mut rng);
                    (s, r)
                })
                .collect();
            let concave: Vec<f64> = (0..50).map(|e| 0.15 + 0.001 * e as f64).collect();
            dirs.push(write_run(
                root,
                &format!("Hopper-v5_{algo}_s{seed}"),
                &rows,
                Some(&concave),
                None,
            ));
        }
    }
    dirs
}

/// Decodes a PNG: (width, height, RGB(A) bytes, bytes per pixel).
fn decode_png(path: &Path) -> (u32, u32, Vec<u8>, usize) {
    let decoder = png::Decoder::new(fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let bpp = info.color_type.samples();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf, bpp)
}

#[test]
fn png_has_requested_size_and_shows_curves_and_bands() {
    let dir = tempfile::tempdir().unwrap();
    let runs = synthetic_runs(dir.path());
    let out = dir.path().join("curves.png");
    let opts = PlotOptions {
        width: 900,
        height: 600,
        ..PlotOptions::default()
    };
    let report = plot_runs(&runs, &out, &opts).unwrap();
    assert_eq!(report.curves.len(), 2);
    assert!(report.curves.iter().all(|c| c.seeds == 3));
    let (w, h, pixels, bpp) = decode_png(&out);
    assert_eq!((w, h), (900, 600));
    let px = |i: usize| (pixels[i * bpp], pixels[i * bpp + 1], pixels[i * bpp + 2]);
    let n = (w * h) as usize;
    let non_white = (0..n).filter(|&i| px(i) != (255, 255, 255)).count();
    assert!(
        non_white > n / 100,
        "image nearly blank: {non_white} of {n} pixels drawn"
    );
    // The OAC2 line colour (44, 160, 44) and a light green band tint both appear.
    let line = (0..n).filter(|&i| px(i) == (44, 160, 44)).count();
    assert!(line > 500, "oac2 line barely visible: {line} pixels");
    let band = (0..n)
        .filter(|&i| {
            let (r, g, b) = px(i);
            g > 200 && r < 235 && b < 235 && g > r + 10 && (r as i32 - b as i32).abs() < 20
        })
        .count();
    assert!(band > 500, "oac2 band barely visible: {band} pixels");
    // Concave table: both algorithms had the column (0.15 + 0.001·e, e = 0..49 → mean 0.1745).
    assert_eq!(report.concave.len(), 2);
    for row in &report.concave {
        assert!((row.mean - 0.1745).abs() < 1e-12, "{row:?}");
    }
    assert!(report.concave_table.contains("Hopper-v5"));
    assert!(
        report.concave_table.contains("17.45 %"),
        "{}",
        report.concave_table
    );
}

#[test]
fn svg_output_follows_the_extension() {
    let dir = tempfile::tempdir().unwrap();
    let runs = synthetic_runs(dir.path());
    let out = dir.path().join("curves.svg");
    plot_runs(&runs, &out, &PlotOptions::default()).unwrap();
    let svg = fs::read_to_string(&out).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(80)]);
    assert!(svg.contains("width=\"1200\"") && svg.contains("height=\"800\""));
    for text in [
        "oac2 (3 seeds)",
        "sac (3 seeds)",
        "environment steps",
        "Hopper-v5",
    ] {
        assert!(svg.contains(text), "missing `{text}`");
    }
    let bad = dir.path().join("curves.jpg");
    assert!(matches!(
        plot_runs(&runs, &bad, &PlotOptions::default()).unwrap_err(),
        PlotError::UnsupportedFormat { extension, .. } if extension == "jpg"
    ));
    assert!(!bad.exists());
    assert!(matches!(
        plot_runs(&[], &out, &PlotOptions::default()).unwrap_err(),
        PlotError::NoRuns
    ));
    let nowhere = dir.path().join("no/such/folder/curves.png");
    assert!(matches!(
        plot_runs(&runs, &nowhere, &PlotOptions::default()).unwrap_err(),
        PlotError::NoOutputFolder { path } if path == nowhere
    ));
}

#[test]
fn run_identity_from_summary_json_then_config_toml() {
    let dir = tempfile::tempdir().unwrap();
    let rows = [(1.0, 1.0)];
    // The folder name would say Ant-v5/sac: the run's own files win.
    let run = write_run(dir.path(), "Ant-v5_sac_s9", &rows, None, None);
    fs::write(
        run.join("config.toml"),
        "env = \"Hopper-v5\"\nalgo = \"oac\"\nseed = 2\n\n[sac]\ngamma = 0.99\n",
    )
    .unwrap();
    let r = load_run(&run).unwrap();
    assert_eq!(r.meta.source, MetaSource::ConfigToml);
    assert_eq!(
        (r.meta.env.as_str(), r.meta.algo.as_str(), r.meta.seed),
        ("Hopper-v5", "oac", Some(2))
    );
    // summary.json (as `oac2 train` writes it, extra keys and all) comes before config.toml.
    fs::write(
        run.join("summary.json"),
        "{\n  \"env\": \"Walker2d-v5\",\n  \"algo\": \"oac2\",\n  \"seed\": 5,\n  \"epochs\": 3,\n  \
         \"final_eval_return_mean\": null,\n  \"params_sha256\": \"ab\"\n}\n",
    )
    .unwrap();
    let r = load_run(&run).unwrap();
    assert_eq!(r.meta.source, MetaSource::SummaryJson);
    assert_eq!(
        (r.meta.env.as_str(), r.meta.algo.as_str(), r.meta.seed),
        ("Walker2d-v5", "oac2", Some(5))
    );
    // A config.toml without env/algo falls back to the folder name; broken TOML is an error.
    let other = write_run(dir.path(), "Ant-v5_sac_s1", &rows, None, None);
    fs::write(other.join("config.toml"), "[sac]\ngamma = 0.99\n").unwrap();
    let r = load_run(&other).unwrap();
    assert_eq!(r.meta.source, MetaSource::FolderName);
    assert_eq!(r.meta.seed, Some(1));
    fs::write(other.join("config.toml"), "env = \n").unwrap();
    assert!(matches!(
        load_run(&other).unwrap_err(),
        PlotError::ConfigToml { path, .. } if path == other.join("config.toml")
    ));
    fs::write(other.join("summary.json"), "{\"env\": \"x\"}").unwrap();
    assert!(matches!(
        load_run(&other).unwrap_err(),
        PlotError::SummaryJson { path, .. } if path == other.join("summary.json")
    ));
}

#[test]
fn missing_and_empty_runs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("Hopper-v5_sac_s0");
    assert!(matches!(
        load_run(&missing).unwrap_err(),
        PlotError::RunNotFound { path } if path == missing
    ));
    fs::create_dir_all(&missing).unwrap();
    let err = load_run(&missing).unwrap_err();
    assert!(
        matches!(&err, PlotError::NoMetrics { path } if path == &missing),
        "{err:?}"
    );
    assert!(err.to_string().contains("metrics.csv"), "{err}");
    fs::write(missing.join("metrics.csv"), "").unwrap();
    assert!(matches!(
        load_run(&missing).unwrap_err(),
        PlotError::NoRows { .. }
    ));
}

/// Runs the `oac2` binary: (success, stdout, stderr).
fn oac2(args: &[&std::ffi::OsStr]) -> (bool, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Synthetic runs labelled only by their summary.json (folder names `run0`, `run1`, …).
fn runs_with_summaries(root: &Path) -> Vec<PathBuf> {
    let runs = synthetic_runs(root);
    runs.iter()
        .enumerate()
        .map(|(k, r)| {
            let name = r.file_name().unwrap().to_str().unwrap().to_string();
            let meta = oac2::train::plot::parse_run_name(&name).unwrap();
            let dest = root.join(format!("run{k}"));
            fs::rename(r, &dest).unwrap();
            fs::write(
                dest.join("summary.json"),
                format!(
                    "{{\"env\": \"{}\", \"algo\": \"{}\", \"seed\": {}}}",
                    meta.env,
                    meta.algo,
                    meta.seed.unwrap()
                ),
            )
            .unwrap();
            dest
        })
        .collect()
}

#[test]
fn cli_plot_writes_png_and_svg_and_prints_the_concave_table() {
    let dir = tempfile::tempdir().unwrap();
    let runs = runs_with_summaries(dir.path());
    let png = dir.path().join("curves.png");
    let mut args: Vec<&std::ffi::OsStr> = vec!["plot".as_ref()];
    args.extend(runs.iter().map(|r| r.as_os_str()));
    let mut png_args = args.clone();
    png_args.extend(["-o".as_ref(), png.as_os_str()]);
    png_args.extend(["--width", "640", "--height", "480"].map(std::ffi::OsStr::new));
    let (ok, stdout, stderr) = oac2(&png_args);
    assert!(ok, "{stderr}");
    let bytes = fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    let (w, h, _, _) = decode_png(&png);
    assert_eq!((w, h), (640, 480));
    // One line per curve, then the table (both algorithms: 0.15 + 0.001·e, e < 50 → 17.45 %).
    assert!(stdout.contains("Hopper-v5 sac: 3 seeds"), "{stdout}");
    assert!(stdout.contains("Hopper-v5 oac2: 3 seeds"), "{stdout}");
    let table: Vec<&str> = stdout.lines().filter(|l| l.contains("17.45 %")).collect();
    assert_eq!(table.len(), 2, "{stdout}");

    let svg = dir.path().join("curves.svg");
    let mut svg_args = args.clone();
    svg_args.extend(["-o".as_ref(), svg.as_os_str()]);
    let (ok, _, stderr) = oac2(&svg_args);
    assert!(ok, "{stderr}");
    let text = fs::read_to_string(&svg).unwrap();
    assert!(text.starts_with("<svg"));
    for label in ["sac (3 seeds)", "oac2 (3 seeds)", "evaluation return"] {
        assert!(text.contains(label), "svg lacks `{label}`");
    }
}

#[test]
fn cli_plot_fails_clearly_on_a_missing_or_empty_run() {
    let dir = tempfile::tempdir().unwrap();
    let runs = synthetic_runs(dir.path());
    let out = dir.path().join("curves.png");
    let missing = dir.path().join("Hopper-v5_oac_s0");
    let (ok, _, stderr) = oac2(&[
        "plot".as_ref(),
        runs[0].as_os_str(),
        missing.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert!(!ok);
    assert!(
        stderr.contains("does not exist") && stderr.contains("Hopper-v5_oac_s0"),
        "{stderr}"
    );
    fs::create_dir_all(&missing).unwrap();
    fs::write(missing.join("metrics.csv"), format!("{HEADER}\n")).unwrap();
    let (ok, _, stderr) = oac2(&[
        "plot".as_ref(),
        missing.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert!(!ok);
    assert!(stderr.contains("no data rows"), "{stderr}");
    assert!(!out.exists(), "no image on error");
}

/// `oac2 report`'s tables on synthetic runs: returns at 25k/50k by hand (mean ± sample std),
/// the Welch test between `sac` and `sb3-sac` (t by hand), OAC2's concave fraction in %, and
/// steps per second from ours (timing.csv, seconds per epoch) and a peer's cumulative `wall_s`.
#[test]
fn report_tables_from_csvs() {
    use oac2::train::report::{ReportOptions, load, tables};
    let dir = tempfile::tempdir().unwrap();
    let ours = |name: &str, r: [f64; 2], concave: &str| {
        let d = dir.path().join(name);
        fs::create_dir_all(&d).unwrap();
        fs::write(
            d.join("metrics.csv"),
            format!(
                "epoch,env_steps,eval_return_mean,concave_fraction\n1,11000,1,{concave}\n\
                 2,25000,{},{concave}\n3,50000,{},{concave}\n",
                r[0], r[1]
            ),
        )
        .unwrap();
        fs::write(
            d.join("timing.csv"),
            "epoch,env_steps,wall_s\n1,11000,5\n2,25000,100\n3,50000,150\n",
        )
        .unwrap();
        d
    };
    let peer = |name: &str, r: [f64; 2]| {
        let d = dir.path().join(name);
        fs::create_dir_all(&d).unwrap();
        fs::write(
            d.join("metrics.csv"),
            format!(
                "env_steps,eval_return_mean,eval_return_std,wall_s\n11000,1,0,50\n\
                 25000,{},0,750\n50000,{},0,2050\n",
                r[0], r[1]
            ),
        )
        .unwrap();
        fs::write(
            d.join("run.json"),
            r#"{"env": "Hopper-v5", "algo": "sb3-sac"}"#,
        )
        .unwrap();
        d
    };
    let runs = [
        ours("Hopper-v5_sac_s0", [100.0, 1000.0], ""),
        ours("Hopper-v5_sac_s1", [300.0, 2000.0], ""),
        ours("Hopper-v5_oac2_s0", [200.0, 1500.0], "0.1"),
        ours("Hopper-v5_oac2_s1", [200.0, 1500.0], "0.3"),
        peer("sb3_a", [150.0, 900.0]),
        peer("sb3_b", [250.0, 1100.0]),
    ];
    let loaded: Vec<_> = runs.iter().map(|d| load(d).unwrap()).collect();
    let md = tables(&loaded, &ReportOptions::default());
    // sac at 25k: 100, 300 → 200 ± 141 (sample std 100·√2); at 50k 1500 ± 707.
    assert!(
        md.contains("| Hopper-v5 | sac | 200 ± 141 (2) | 1500 ± 707 (2) | — |"),
        "{md}"
    );
    // Welch at 50k: t = (1500 − 1000)/√(707.1²/2 + 141.4²/2) = 500/509.9 = 0.98.
    assert!(
        md.contains("| Hopper-v5 | 50k | sac | 1500 ± 707 (2) | sb3-sac | 1000 ± 141 (2) | 0.98 |"),
        "{md}"
    );
    // OAC2 concave: runs 10 % and 30 % → 20.00 ± 14.14; the paper's Hopper figure beside it.
    assert!(
        md.contains("| Hopper-v5 | oac2 | 20.00 ± 14.14 (2) | 15.11 ± 0.33 |"),
        "{md}"
    );
    // Ours: (50000 − 11000)/(100 + 150) = 156.0 steps/s; the peer's (50000 − 11000)/2000 = 19.5.
    assert!(
        md.contains("| Hopper-v5_sac_s0 | 50000 | no (50 %) | 156.0 |"),
        "{md}"
    );
    assert!(md.contains("| sb3_a | 50000 | no (50 %) | 19.5 |"), "{md}");
}

/// A run stopped for a quiet benchmark window (`scripts/reproduce.sh pause`) lists its pauses
/// in `pauses.csv`; its steps per second leave them out, for ours (seconds per epoch) and for a
/// peer (cumulative `wall_s`) alike, and a pause its epoch cannot hold (redone after a resume)
/// is ignored.
#[test]
fn report_speed_leaves_out_the_pauses_a_run_lists() {
    use oac2::train::report::load;
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("Hopper-v5_sac_s0");
    fs::create_dir_all(&ours).unwrap();
    fs::write(
        ours.join("metrics.csv"),
        "epoch,env_steps,eval_return_mean\n1,11000,1\n2,12000,2\n3,13000,3\n",
    )
    .unwrap();
    fs::write(
        ours.join("timing.csv"),
        "epoch,env_steps,wall_s\n1,11000,5\n2,12000,610\n3,13000,10\n",
    )
    .unwrap();
    // Without pauses: 2000 steps in 620 s.
    let before = load(&ours).unwrap().steps_per_s(11_000).unwrap();
    assert!((before - 2000.0 / 620.0).abs() < 1e-12, "{before}");
    // 600 s after the row at 11000 (held by epoch 2's 610 s); 900 s after 12000 cannot be held
    // by epoch 3's 10 s.
    fs::write(
        ours.join("pauses.csv"),
        "after_env_steps,seconds\n11000,600.0\n12000,900\n",
    )
    .unwrap();
    let after = load(&ours).unwrap().steps_per_s(11_000).unwrap();
    assert!((after - 2000.0 / 20.0).abs() < 1e-12, "{after}");

    let peer = dir.path().join("sb3");
    fs::create_dir_all(&peer).unwrap();
    fs::write(
        peer.join("metrics.csv"),
        "env_steps,eval_return_mean,wall_s\n11000,1,50\n12000,2,1100\n13000,3,1150\n",
    )
    .unwrap();
    fs::write(
        peer.join("run.json"),
        r#"{"env": "Hopper-v5", "algo": "sb3-sac"}"#,
    )
    .unwrap();
    fs::write(
        peer.join("pauses.csv"),
        "after_env_steps,seconds\n11000,1000\n",
    )
    .unwrap();
    let peer_speed = load(&peer).unwrap().steps_per_s(11_000).unwrap();
    assert!((peer_speed - 2000.0 / 100.0).abs() < 1e-12, "{peer_speed}");

    fs::write(peer.join("pauses.csv"), "after,seconds\n11000,1000\n").unwrap();
    let err = load(&peer).unwrap_err().to_string();
    assert!(
        err.contains("pauses.csv") && err.contains("after_env_steps"),
        "{err}"
    );
}

#[test]
fn issue_12_a_folder_given_twice_is_one_seed() {
    let dir = tempfile::tempdir().unwrap();
    let runs = synthetic_runs(dir.path());
    let out = dir.path().join("curves.svg");
    // The same folder under two spellings, beside another seed.
    let again = runs[0].join("..").join(runs[0].file_name().unwrap());
    let report = plot_runs(
        &[runs[0].clone(), again, runs[1].clone()],
        &out,
        &PlotOptions::default(),
    )
    .unwrap();
    assert_eq!(report.curves.len(), 1);
    assert_eq!(report.curves[0].seeds, 2, "two seeds, not three");
}

#[test]
fn issue_12_an_image_too_large_to_draw_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let runs = synthetic_runs(dir.path());
    let out = dir.path().join("curves.png");
    let mut args: Vec<&std::ffi::OsStr> = vec!["plot".as_ref(), runs[0].as_os_str()];
    args.extend(["-o".as_ref(), out.as_os_str()]);
    args.extend(["--width", "100000", "--height", "100000"].map(std::ffi::OsStr::new));
    let (ok, _, stderr) = oac2(&args);
    assert!(!ok);
    assert!(
        stderr.contains("100000×100000 is too large") && stderr.contains("10000×10000"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.exists());
}

/// `oac2 report` counts a folder given several times (under any spelling) once, as `oac2 plot`
/// does: `base base ./base other` is two seeds, not four.
#[test]
fn report_counts_a_folder_given_twice_as_one_seed() {
    let dir = tempfile::tempdir().unwrap();
    let json = r#"{"env": "Hopper-v5", "algo": "sac", "seed": 0}"#;
    write_run(
        dir.path(),
        "base",
        &[(25_000.0, 100.0), (50_000.0, 1000.0)],
        None,
        Some(json),
    );
    write_run(
        dir.path(),
        "other",
        &[(25_000.0, 300.0), (50_000.0, 2000.0)],
        None,
        Some(&json.replace("0}", "1}")),
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
        .current_dir(dir.path())
        .args(["report", "base", "base", "./base", "other"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // 100 and 300 → 200 ± 141 over 2 seeds (with `base` thrice: 150 ± 100 over 4).
    assert!(
        stdout.contains("| Hopper-v5 | sac | 200 ± 141 (2) | 1500 ± 707 (2) |"),
        "{stdout}"
    );
}

/// `oac2 report --total-steps 1000000` tabulates 250k / 500k / 1M (a quarter, half and all of
/// the budget); `--at` picks the columns; a step count of 0 is refused by name.
#[test]
fn report_columns_follow_the_budget_or_at() {
    let dir = tempfile::tempdir().unwrap();
    let json = r#"{"env": "Hopper-v5", "algo": "sac", "seed": 0}"#;
    let rows: Vec<(f64, f64)> = [100_000, 250_000, 500_000, 1_000_000]
        .iter()
        .map(|s| (*s as f64, *s as f64 / 1000.0))
        .collect();
    write_run(dir.path(), "r", &rows, None, Some(json));
    let report = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
            .current_dir(dir.path())
            .args(["report", "r"])
            .args(args)
            .output()
            .unwrap()
    };
    let budget = report(&["--total-steps", "1000000"]);
    let text = String::from_utf8_lossy(&budget.stdout);
    assert!(budget.status.success(), "{budget:?}");
    assert!(text.contains("| env | algo | 250k | 500k | 1M |"), "{text}");
    assert!(
        text.contains("| Hopper-v5 | sac | 250 ± 0 (1) | 500 ± 0 (1) | 1000 ± 0 (1) |"),
        "{text}"
    );
    let at = report(&["--total-steps", "1000000", "--at", "100000,1000000"]);
    let text = String::from_utf8_lossy(&at.stdout);
    assert!(
        text.contains("| Hopper-v5 | sac | 100 ± 0 (1) | 1000 ± 0 (1) |"),
        "{text}"
    );
    for bad in [["--at", "100000,0"], ["--total-steps", "-5"]] {
        let out = report(&bad);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{stderr}");
        assert!(
            stderr.contains("is not a whole number of environment steps >= 1"),
            "{stderr}"
        );
    }
}

/// `last 10 %` is each run's mean over its evaluations after 90 % of the budget up to the
/// budget, then mean ± std over the runs that reached the budget: a run cut short, or one with
/// a missing evaluation in that span, does not count.
#[test]
fn report_last_tenth_is_the_mean_of_each_runs_final_evaluations() {
    use oac2::train::report::{ReportOptions, load, tables};
    let dir = tempfile::tempdir().unwrap();
    let rows = |last: u64, offset: f64| -> Vec<(f64, f64)> {
        (80..=last)
            .map(|k| (k as f64 * 1000.0, k as f64 + offset))
            .collect()
    };
    // Returns 91 … 100 after 90k: mean 95.5; the second seed 13 higher: 108.5.
    let a = write_run(dir.path(), "Hopper-v5_sac_s0", &rows(100, 0.0), None, None);
    let b = write_run(dir.path(), "Hopper-v5_sac_s1", &rows(100, 13.0), None, None);
    // Stopped at 95k: not in `last 10 %` (its 95k evaluation still counts at 95k).
    let c = write_run(dir.path(), "Hopper-v5_sac_s2", &rows(95, 0.0), None, None);
    let runs = [a, b, c].map(|r| load(&r).unwrap());
    assert_eq!(
        runs[0].last_tenth_mean("eval_return_mean", 100_000),
        Some(95.5)
    );
    assert_eq!(runs[2].last_tenth_mean("eval_return_mean", 100_000), None);
    // At a budget of 90k the span is 82k … 90k (after 81k): returns 82 … 90, mean 86.
    assert_eq!(
        runs[2].last_tenth_mean("eval_return_mean", 90_000),
        Some(86.0)
    );
    let md = tables(&runs, &ReportOptions::default());
    // At 100k: 100, 113 and nothing from the run cut short; last 10 %: 95.5 and 108.5, mean
    // 102, sample std 9.19.
    assert!(
        md.contains("| Hopper-v5 | sac | — | — | 106 ± 9 (2) | 102 ± 9 (2) |"),
        "{md}"
    );
    assert!(md.contains("| 25k | 50k | 100k | last 10 % |"), "{md}");
    // A gap in the span: that run no longer counts.
    let gap = dir.path().join("Hopper-v5_sac_s1/metrics.csv");
    let text = std::fs::read_to_string(&gap).unwrap();
    let cut: String = text
        .lines()
        .map(|l| {
            if l.split(',').nth(1) == Some("93000") {
                "14,93000,,1.0".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&gap, cut + "\n").unwrap();
    let run = load(&dir.path().join("Hopper-v5_sac_s1")).unwrap();
    assert_eq!(run.last_tenth_mean("eval_return_mean", 100_000), None);
}

#[test]
fn an_interval_out_of_range_is_refused_whatever_the_aggregate() {
    let dir = tempfile::tempdir().unwrap();
    write_run(
        dir.path(),
        "r",
        &[(25_000.0, 100.0), (50_000.0, 1000.0)],
        None,
        None,
    );
    let run = dir.path().join("r");
    let out = dir.path().join("p.svg");
    for (flag, value) in [
        ("--confidence", "1.5"),
        ("--confidence", "NaN"),
        ("--confidence", "0"),
        ("--resamples", "0"),
        ("--resamples", "1000001"),
    ] {
        for aggregate in ["mean-std", "iqm"] {
            let (ok, _, stderr) = oac2(&[
                "plot".as_ref(),
                run.as_os_str(),
                "--out".as_ref(),
                out.as_os_str(),
                "--aggregate".as_ref(),
                aggregate.as_ref(),
                flag.as_ref(),
                value.as_ref(),
            ]);
            assert!(
                !ok && stderr.contains("confidence level"),
                "{flag} {value} {aggregate}: {stderr}"
            );
            assert!(!out.exists());
        }
    }
}

proptest! {
    /// The trailing mean over `n` obeys the sliding-window recurrence once the window is full
    /// (`n·m[i] − n·m[i−1] = y[i] − y[i−n]`), is the running mean before that, and lies within
    /// its window's range; `n = 1` is the identity.
    #[test]
    fn trailing_mean_is_a_sliding_window(
        ys in prop::collection::vec(-5000.0f64..5000.0, 1..60),
        n in 1usize..20,
    ) {
        let m = trailing_mean(&ys, n);
        prop_assert_eq!(m.len(), ys.len());
        prop_assert_eq!(trailing_mean(&ys, 1), ys.clone());
        let mut running = 0.0;
        for i in 0..ys.len() {
            if i < n {
                running += ys[i];
                let want = running / (i + 1) as f64;
                prop_assert!((m[i] - want).abs() <= 1e-9 * (1.0 + want.abs()), "{} vs {}", m[i], want);
            } else {
                let lhs = n as f64 * (m[i] - m[i - 1]);
                let rhs = ys[i] - ys[i - n];
                prop_assert!((lhs - rhs).abs() <= 1e-8 * 5000.0 * n as f64, "{lhs} vs {rhs}");
            }
            let window = &ys[(i + 1).saturating_sub(n)..=i];
            let lo = window.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = window.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            prop_assert!(m[i] >= lo - 1e-9 && m[i] <= hi + 1e-9);
        }
    }
}

/// `oac2 plot --smooth 10` ends each curve at the mean of each run's last ten evaluations —
/// what `oac2 report` computes independently as `last 10 %` of a 100k budget evaluated every
/// 1000 steps; `--smooth 0` is refused by name and writes no image.
#[test]
fn plot_smoothing_ends_where_the_reports_last_tenth_does() {
    use oac2::train::report::{load, quarter_half_whole};
    let dir = tempfile::tempdir().unwrap();
    let json = |seed: u64| format!(r#"{{"env": "Hopper-v5", "algo": "sac", "seed": {seed}}}"#);
    let mut runs = Vec::new();
    for seed in 0..3u64 {
        let mut noise = stream(seed, Purpose::Testing, 7);
        let rows: Vec<(f64, f64)> = (11..=100)
            .map(|k| {
                (
                    k as f64 * 1000.0,
                    10.0 * k as f64 + 300.0 * standard_normal(&mut noise),
                )
            })
            .collect();
        runs.push(write_run(
            dir.path(),
            &format!("r{seed}"),
            &rows,
            None,
            Some(&json(seed)),
        ));
    }
    let out = dir.path().join("s.png");
    let plotted = plot_runs(
        &runs,
        &out,
        &PlotOptions {
            smooth: 10,
            ..PlotOptions::default()
        },
    )
    .unwrap();
    let curve = &plotted.curves[0];
    let last = curve.mean.len() - 1;
    assert_eq!(curve.steps[last], 100_000.0);
    let finals: Vec<f64> = runs
        .iter()
        .map(|r| {
            load(r)
                .unwrap()
                .last_tenth_mean("eval_return_mean", 100_000)
                .unwrap()
        })
        .collect();
    let want = finals.iter().sum::<f64>() / 3.0;
    assert!(
        (curve.mean[last] - want).abs() < 1e-9,
        "{} vs {want}",
        curve.mean[last]
    );
    // Unsmoothed it ends at the 100k evaluations themselves, which differ.
    let raw = plot_runs(&runs, &out, &PlotOptions::default()).unwrap();
    assert!((raw.curves[0].mean[last] - want).abs() > 1e-6);
    assert_eq!(quarter_half_whole(100_000).last(), Some(&100_000));

    let refused = dir.path().join("refused.png");
    let cli = std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
        .arg("plot")
        .args(&runs)
        .args(["--smooth", "0", "-o"])
        .arg(&refused)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&cli.stderr);
    assert!(!cli.status.success(), "{stderr}");
    assert!(
        stderr.contains("smoothing over 0 evaluations: expected 1 (no smoothing) to 10000"),
        "{stderr}"
    );
    assert!(!refused.exists());
    let smoothed = std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
        .arg("plot")
        .args(&runs)
        .args(["--smooth", "10", "-o"])
        .arg(&refused)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&smoothed.stdout);
    assert!(
        stdout.starts_with("mean ± std over seeds, each run smoothed over its last 10 evaluations"),
        "{stdout}"
    );
}

/// A `metrics.csv` that a run is still appending to can be read mid-line: `oac2 plot` and
/// `oac2 report` leave that unfinished last line out (and say so on stderr) instead of failing
/// on it or reading a cut number (`8.` of `8.5`) as a value.
#[test]
fn plot_and_report_leave_out_a_last_line_without_its_newline() {
    let dir = tempfile::tempdir().unwrap();
    let run = write_run(
        dir.path(),
        "Hopper-v5_sac_s0",
        &[(11_000.0, 5.0), (12_000.0, 7.0)],
        None,
        None,
    );
    let csv = run.join("metrics.csv");
    let mut text = fs::read_to_string(&csv).unwrap();
    text.push_str("3,13000,8.");
    fs::write(&csv, &text).unwrap();
    let data = load_run(&run).unwrap();
    assert_eq!(data.env_steps, [11_000.0, 12_000.0]);
    assert!(data.unfinished_line);
    let table = oac2::train::report::load(&run).unwrap();
    assert!(table.unfinished_line);
    assert_eq!(table.at("eval_return_mean", 12_000), Some(7.0));
    assert_eq!(table.at("eval_return_mean", 13_000), None);
    let out = dir.path().join("cut.png");
    let report = plot_runs(std::slice::from_ref(&run), &out, &PlotOptions::default()).unwrap();
    assert_eq!(report.unfinished, std::slice::from_ref(&csv));
    for args in [vec!["plot", "-o", out.to_str().unwrap()], vec!["report"]] {
        let cli = std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
            .args(&args)
            .arg(&run)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&cli.stderr);
        assert!(cli.status.success(), "{args:?}: {stderr}");
        assert!(
            stderr.contains("its last line has no newline") && stderr.contains("left out"),
            "{args:?}: {stderr}"
        );
    }
    // Finished with its newline, the row counts and nothing is said.
    text.push_str("5,1\n");
    fs::write(&csv, &text).unwrap();
    let whole = load_run(&run).unwrap();
    assert_eq!(whole.env_steps, [11_000.0, 12_000.0, 13_000.0]);
    assert_eq!(whole.eval_return_mean[2], 8.5);
    assert!(!whole.unfinished_line);
}
