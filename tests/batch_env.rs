//! `BatchEnv`: determinism across thread counts and blockings, auto-reset, bad input, faults,
//! reset noise.
#![cfg(feature = "mujoco")]

use oac2::env::mujoco::{AutoReset, BatchEnv, MujocoConfig};
use oac2::env::{EnvError, EnvOptions, StepOut, VecEnv, make};
use oac2::rng::{Purpose, stream, uniform};

fn env(id: &str, n: usize, opts: &[(&str, &str)]) -> BatchEnv {
    let o: Vec<(String, String)> = opts
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    BatchEnv::new(MujocoConfig::from_options(id, &o).unwrap(), n).unwrap()
}

/// Uniform actions in `scale·[-1, 1)` for step `t`, the same on every run.
fn actions(t: u64, len: usize, scale: f64) -> Vec<f64> {
    let mut rng = stream(7, Purpose::Testing, t);
    (0..len).map(|_| uniform(&mut rng, -scale, scale)).collect()
}

/// Steps `e` for `steps` steps from reset with seed 3; returns every observation row and flag.
fn rollout(e: &mut BatchEnv, steps: u64) -> (Vec<f64>, Vec<bool>) {
    let (n, od, ad) = (e.num_envs(), e.obs_dim(), e.act_dim());
    let mut obs = vec![0.0; n * od];
    e.reset(3, &mut obs).unwrap();
    let mut out = StepOut::new(n, od, e.term_names().len());
    let (mut all, mut flags) = (obs.clone(), Vec::new());
    for t in 0..steps {
        e.step(&actions(t, n * ad, 1.0), &mut out).unwrap();
        all.extend_from_slice(&out.obs);
        all.extend_from_slice(&out.final_obs);
        all.extend_from_slice(&out.reward);
        flags.extend_from_slice(&out.terminated);
        flags.extend_from_slice(&out.truncated);
    }
    (all, flags)
}

#[test]
fn thread_count_determinism_64_hoppers_1000_steps() {
    let mut runs = Vec::new();
    for threads in [1, 2, 8] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut e = env("Hopper-v5", 64, &[]);
        runs.push(pool.install(|| rollout(&mut e, 1000)));
    }
    // Random actions make hoppers fall within tens of steps: the run includes many resets.
    let resets = runs[0].1.iter().filter(|&&f| f).count();
    assert!(resets > 64, "only {resets} episode ends");
    for r in &runs[1..] {
        assert!(r.1 == runs[0].1, "flags differ");
        let same =
            r.0.iter()
                .zip(&runs[0].0)
                .all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same && r.0.len() == runs[0].0.len(), "observations differ");
    }
}

/// An instance is stepped in whichever working `MjData` its thread holds, after whatever
/// other instances that `MjData` stepped: the bits must not show it.
#[test]
fn an_instance_is_the_same_bits_in_any_batch_size() {
    for id in ["Ant-v5", "Hopper-v5", "HalfCheetah-v5"] {
        same_bits_in_any_batch_size(id);
    }
}

fn same_bits_in_any_batch_size(id: &str) {
    // 130 instances are stepped in blocks of 3, 5 instances in blocks of 1, a single instance
    // on the calling thread.
    let sizes = [130, 5, 1];
    let mut envs: Vec<BatchEnv> = sizes.iter().map(|&n| env(id, n, &[])).collect();
    let ad = envs[0].act_dim();
    let od = envs[0].obs_dim();
    let nt = envs[0].term_names().len();
    let mut outs: Vec<StepOut> = sizes.iter().map(|&n| StepOut::new(n, od, nt)).collect();
    let mut first: Vec<Vec<f64>> = Vec::new();
    for (e, &n) in envs.iter_mut().zip(&sizes) {
        let mut o = vec![0.0; n * od];
        e.reset(11, &mut o).unwrap();
        first.push(o);
    }
    for (o, &n) in first.iter().zip(&sizes) {
        assert_eq!(&first[0][..n * od], &o[..]);
    }
    let mut ends = 0;
    for t in 0..60 {
        let act = actions(t, sizes[0] * ad, 1.0);
        for ((e, out), &n) in envs.iter_mut().zip(outs.iter_mut()).zip(&sizes) {
            e.step(&act[..n * ad], out).unwrap();
        }
        let (a, rest) = outs.split_first().unwrap();
        for (b, &n) in rest.iter().zip(&sizes[1..]) {
            assert_eq!(&a.obs[..n * od], &b.obs[..], "step {t}, N = {n}");
            assert_eq!(
                &a.final_obs[..n * od],
                &b.final_obs[..],
                "step {t}, N = {n}"
            );
            assert_eq!(&a.terms[..n * nt], &b.terms[..], "step {t}, N = {n}");
            assert_eq!(&a.reward[..n], &b.reward[..], "step {t}, N = {n}");
            assert_eq!(&a.terminated[..n], &b.terminated[..], "step {t}, N = {n}");
            assert_eq!(&a.truncated[..n], &b.truncated[..], "step {t}, N = {n}");
        }
        ends += a.terminated[..5].iter().filter(|&&d| d).count();
    }
    // The comparison covers auto-resets, not only the first episode (HalfCheetah never ends
    // before its 1000-step limit).
    assert!(
        ends > 0 || id == "HalfCheetah-v5",
        "{id}: no episode of the first five instances ended"
    );
}

/// `qpos`/`qvel` read the positions and velocities out of an instance's stored state: what
/// `set_state` put there, bit for bit, and what its observation starts from.
#[test]
fn set_state_reads_back_through_qpos_qvel_and_the_observation() {
    for id in ["Hopper-v5", "Ant-v5"] {
        let mut e = env(id, 3, &[]);
        let mut obs = vec![0.0; 3 * e.obs_dim()];
        e.reset(5, &mut obs).unwrap();
        let (nq, nv) = (e.qpos(0).len(), e.qvel(0).len());
        let mut rng = stream(9, Purpose::Testing, 0);
        let mut q: Vec<f64> = e.qpos(2).to_vec();
        for x in q.iter_mut() {
            *x += uniform(&mut rng, -0.05, 0.05);
        }
        let v: Vec<f64> = (0..nv).map(|_| uniform(&mut rng, -0.5, 0.5)).collect();
        let before = e.qpos(1).to_vec();
        e.set_state(2, &q, &v).unwrap();
        assert_eq!(e.qpos(2), &q[..], "{id}");
        assert_eq!(e.qvel(2), &v[..], "{id}");
        assert_eq!(e.qpos(1), &before[..], "{id}: another instance changed");
        let mut o = vec![0.0; e.obs_dim()];
        e.observe(2, &mut o);
        // Both tasks leave out the x (Hopper) or x, y (Ant) coordinates of qpos.
        let skip = if id == "Ant-v5" { 2 } else { 1 };
        assert_eq!(
            &o[..nq - skip],
            &q[skip..],
            "{id}: the observation's positions"
        );
        assert_eq!(
            &o[nq - skip..nq - skip + nv],
            &v[..],
            "{id}: its velocities"
        );
    }
}

#[test]
fn auto_reset_keeps_the_final_observation() {
    // Large random torques topple a hopper quickly.
    let mut e = env("Hopper-v5", 4, &[]);
    let (n, od) = (4, e.obs_dim());
    let mut obs = vec![0.0; n * od];
    e.reset(1, &mut obs).unwrap();
    let mut out = StepOut::new(n, od, e.term_names().len());
    let mut ended = 0;
    for t in 0..200 {
        e.step(&actions(t, n * 3, 1.0), &mut out).unwrap();
        for i in 0..n {
            let (o, f) = (
                &out.obs[i * od..(i + 1) * od],
                &out.final_obs[i * od..(i + 1) * od],
            );
            if out.terminated[i] {
                ended += 1;
                // The terminal step is unhealthy, so it earned no survive reward.
                assert_eq!(
                    out.terms[i * 6 + 5],
                    0.0,
                    "reward_survive of a terminal step"
                );
                // The new episode starts near the initial pose (height 1.25 ± 0.005).
                assert!((o[0] - 1.25).abs() <= 0.005, "reset height {}", o[0]);
                assert_ne!(o, f);
            } else {
                assert_eq!(o, f);
            }
        }
    }
    assert!(ended > 0, "no episode ended");
}

#[test]
fn episodes_are_truncated_at_max_episode_steps() {
    // Without termination, the clock alone ends the episode, on step 1000 exactly.
    let mut e = env("Hopper-v5", 2, &[("terminate_when_unhealthy", "false")]);
    let od = e.obs_dim();
    let mut obs = vec![0.0; 2 * od];
    e.reset(0, &mut obs).unwrap();
    let mut out = StepOut::new(2, od, 6);
    let zeros = vec![0.0; 6];
    for t in 1..=1001 {
        e.step(&zeros, &mut out).unwrap();
        assert_eq!(out.truncated, vec![t % 1000 == 0; 2], "step {t}");
        assert_eq!(out.terminated, vec![false; 2]);
    }
}

#[test]
fn non_finite_actions_are_rejected_with_instance_and_component() {
    let mut e = env("HalfCheetah-v5", 3, &[]);
    let mut out = StepOut::default();
    let mut a = vec![0.0; 3 * 6];
    a[2 * 6 + 4] = f64::INFINITY;
    match e.step(&a, &mut out) {
        Err(EnvError::NonFiniteAction {
            instance,
            component,
            ..
        }) => assert_eq!((instance, component), (2, 4)),
        other => panic!("unexpected {other:?}"),
    }
    assert!(matches!(
        e.step(&a[..5], &mut out),
        Err(EnvError::ActionLength { .. })
    ));
}

#[test]
fn out_of_range_actions_are_clamped_by_mujoco_but_cost_unclipped() {
    let mut e = env("Hopper-v5", 2, &[]);
    let od = e.obs_dim();
    let mut obs = vec![0.0; 2 * od];
    e.reset(5, &mut obs).unwrap();
    // Both instances start from the same state; one gets 1.0, the other 3.0 (clamped to 1.0).
    let (q, v) = (e.qpos(0).to_vec(), e.qvel(0).to_vec());
    e.set_state(1, &q, &v).unwrap();
    let mut out = StepOut::new(2, od, 6);
    e.step(&[1.0, -1.0, 1.0, 3.0, -3.0, 3.0], &mut out).unwrap();
    assert_eq!(&out.final_obs[..od], &out.final_obs[od..]);
    // ctrl cost = 1e-3 · Σ a² with the action as given: 3e-3 and 27e-3.
    assert!((out.terms[4] + 3e-3).abs() < 1e-15 && (out.terms[6 + 4] + 27e-3).abs() < 1e-15);
}

#[test]
fn an_unstable_instance_is_reported_counted_and_reset() {
    let mut e = env("Walker2d-v5", 2, &[]);
    let od = e.obs_dim();
    let mut obs = vec![0.0; 2 * od];
    e.reset(2, &mut obs).unwrap();
    // A velocity beyond MuJoCo's limit (1e10) makes it warn (bad qvel) in the next step.
    let q = e.qpos(1).to_vec();
    let mut v = e.qvel(1).to_vec();
    v[3] = 1e12;
    e.set_state(1, &q, &v).unwrap();
    let mut out = StepOut::new(2, od, 6);
    e.step(&[0.0; 12], &mut out).unwrap();
    assert_eq!(out.unstable, vec![false, true]);
    assert_eq!(out.truncated, vec![false, true]);
    assert_eq!(e.unstable_resets(), 1);
    assert!(
        out.obs
            .iter()
            .chain(&out.final_obs)
            .chain(&out.reward)
            .all(|x| x.is_finite())
    );
    // Reset to a fresh start: velocities back within the noise scale.
    assert!(e.qvel(1).iter().all(|x| x.abs() <= 0.005));
    // The counters were cleared with the reset: the next step is clean.
    e.step(&[0.0; 12], &mut out).unwrap();
    assert_eq!(out.unstable, vec![false, false]);
    assert_eq!(e.unstable_resets(), 1);
}

#[test]
fn reset_noise_follows_the_v5_distributions() {
    // HalfCheetah: qpos ~ qpos0 + U(-0.1, 0.1), qvel ~ 0.1·N(0, 1).
    let n = 400;
    let mut e = env("HalfCheetah-v5", n, &[]);
    let mut obs = vec![0.0; n * e.obs_dim()];
    e.reset(9, &mut obs).unwrap();
    let vs: Vec<f64> = (0..n).flat_map(|i| e.qvel(i).to_vec()).collect();
    let m = vs.len() as f64;
    let mean = vs.iter().sum::<f64>() / m;
    let var = vs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / m;
    // m = 3600 draws: std error of the mean 0.1/60, of the variance 0.01·sqrt(2/3600).
    assert!(mean.abs() < 0.006, "mean {mean}");
    assert!((var - 0.01).abs() < 0.0012, "variance {var}");
    let qmax = (0..n)
        .flat_map(|i| e.qpos(i).to_vec())
        .fold(0.0f64, |a, x| a.max(x.abs()));
    assert!(qmax <= 0.1 && qmax > 0.09, "qpos noise bound {qmax}");

    // Hopper: both uniform in ±0.005 around (qpos0, 0).
    let mut h = env("Hopper-v5", 50, &[]);
    let mut obs = vec![0.0; 50 * h.obs_dim()];
    h.reset(9, &mut obs).unwrap();
    for i in 0..50 {
        assert!((h.qpos(i)[1] - 1.25).abs() <= 0.005);
        assert!(h.qvel(i).iter().all(|v| v.abs() <= 0.005));
    }
    // Different seeds and purposes give different starts; the same seed the same.
    let mut again = env("Hopper-v5", 50, &[]);
    let mut obs2 = vec![0.0; obs.len()];
    again.reset(9, &mut obs2).unwrap();
    assert_eq!(obs, obs2);
    let mut eval = env("Hopper-v5", 50, &[]).with_purpose(Purpose::EvalEnvReset);
    eval.reset(9, &mut obs2).unwrap();
    assert_ne!(obs, obs2);
}

#[test]
fn make_builds_every_task_with_v5_shapes() {
    // (id, obs_dim, act_dim) of Gymnasium v5.
    for (id, od, ad) in [
        ("Hopper-v5", 11, 3),
        ("HalfCheetah-v5", 17, 6),
        ("Ant-v5", 105, 8),
        ("Walker2d-v5", 17, 6),
        ("InvertedPendulum-v5", 4, 1),
    ] {
        let e = make(id, 2, &EnvOptions::default()).unwrap();
        assert_eq!(
            (e.num_envs(), e.obs_dim(), e.act_dim()),
            (2, od, ad),
            "{id}"
        );
    }
    let opts = EnvOptions::parse(&["include_cfrc_ext_in_observation=false".into()]).unwrap();
    assert_eq!(make("Ant-v5", 1, &opts).unwrap().obs_dim(), 27);
    assert!(matches!(
        make("Nope-v0", 1, &EnvOptions::default()),
        Err(EnvError::UnknownEnv { .. })
    ));
}

#[test]
fn a_user_mjcf_file_loads_by_path_with_the_task_semantics() {
    // The embedded Hopper model written to a file and loaded as a user model steps the same.
    let path = std::env::temp_dir().join(format!("oac2-user-hopper-{}.xml", std::process::id()));
    let embedded = MujocoConfig::new("Hopper-v5").unwrap();
    std::fs::write(&path, embedded.task.embedded_model()).unwrap();
    let mut user = embedded.clone();
    user.set("xml_file", path.to_str().unwrap()).unwrap();
    let mut a = BatchEnv::new(embedded, 3).unwrap();
    let mut b = BatchEnv::new(user, 3).unwrap();
    let _ = std::fs::remove_file(&path);
    let (ra, rb) = (rollout(&mut a, 30), rollout(&mut b, 30));
    assert!(ra == rb);
}

#[test]
fn a_restored_snapshot_continues_bit_for_bit() {
    // Ant: its velocity reads the lagged torso xpos, which the snapshot must carry.
    for id in ["Ant-v5", "Hopper-v5"] {
        let mut a = env(id, 6, &[]);
        let (n, od, ad) = (6, a.obs_dim(), a.act_dim());
        let mut obs = vec![0.0; n * od];
        a.reset(4, &mut obs).unwrap();
        let mut out = StepOut::new(n, od, a.term_names().len());
        for t in 0..37 {
            a.step(&actions(t, n * ad, 1.0), &mut out).unwrap();
        }
        let snap = a.snapshot();
        let mut b = env(id, 6, &[]);
        b.restore(&snap).unwrap();
        let mut out_b = out.clone();
        for t in 37..120 {
            a.step(&actions(t, n * ad, 1.0), &mut out).unwrap();
            b.step(&actions(t, n * ad, 1.0), &mut out_b).unwrap();
            assert!(out == out_b, "{id}: step {t} differs after restore");
        }
        assert!(env("Hopper-v5", 5, &[]).restore(&snap).is_err());
    }
}

/// Gymnasium's NEXT_STEP mode is SAME_STEP shifted: the ending step reports the episode's last
/// observation, the next step (its action ignored) the new episode's first with reward 0 and
/// no flags; the physics between is the same bits.
#[test]
fn next_step_autoreset_is_same_step_with_one_reset_step_per_episode() {
    let (mut same, mut next) = (
        env("InvertedPendulum-v5", 1, &[]),
        env("InvertedPendulum-v5", 1, &[]),
    );
    next.set_autoreset_mode(AutoReset::NextStep);
    assert_eq!(next.autoreset_mode(), AutoReset::NextStep);
    let (od, nt) = (same.obs_dim(), same.term_names().len());
    let (mut o1, mut o2) = (vec![0.0; od], vec![0.0; od]);
    same.reset(5, &mut o1).unwrap();
    next.reset(5, &mut o2).unwrap();
    assert_eq!(o1, o2);
    let (mut a, mut b) = (StepOut::new(1, od, nt), StepOut::new(1, od, nt));
    let mut episodes = 0;
    for t in 0..300 {
        let act = actions(t, 1, 3.0);
        same.step(&act, &mut a).unwrap();
        next.step(&act, &mut b).unwrap();
        assert!(!next.reset_step(0));
        assert_eq!(
            (
                a.reward.clone(),
                a.terminated.clone(),
                a.truncated.clone(),
                a.terms.clone()
            ),
            (
                b.reward.clone(),
                b.terminated.clone(),
                b.truncated.clone(),
                b.terms.clone()
            )
        );
        assert_eq!(a.final_obs, b.final_obs);
        if a.terminated[0] || a.truncated[0] {
            episodes += 1;
            assert_eq!(
                b.obs, a.final_obs,
                "the ending step reports the last observation"
            );
            // The reset step: the action is ignored.
            next.step(&[123.0], &mut b).unwrap();
            assert!(next.reset_step(0));
            assert_eq!(
                b.obs, a.obs,
                "then the first observation of the new episode"
            );
            assert_eq!(
                (b.reward[0], b.terminated[0], b.truncated[0]),
                (0.0, false, false)
            );
            assert!(b.terms.iter().all(|&x| x == 0.0));
        } else {
            assert_eq!(a.obs, b.obs);
        }
    }
    assert!(episodes >= 3, "{episodes} episodes");
}

/// `set_state` between the ending step and the reset step replaces the new episode's start.
#[test]
fn next_step_set_state_before_the_reset_step_is_the_reset() {
    let mut e = env("InvertedPendulum-v5", 2, &[]);
    e.set_autoreset_mode(AutoReset::NextStep);
    let (od, nt) = (e.obs_dim(), e.term_names().len());
    let mut obs = vec![0.0; 2 * od];
    e.reset(1, &mut obs).unwrap();
    let mut out = StepOut::new(2, od, nt);
    let mut t = 0;
    while !out.terminated[0] {
        e.step(&[3.0, 0.0], &mut out).unwrap();
        t += 1;
        assert!(t < 200);
    }
    e.set_state(0, &[0.01, -0.02], &[0.1, 0.0]).unwrap();
    let mut want = vec![0.0; od];
    e.observe(0, &mut want);
    e.step(&[3.0, 0.0], &mut out).unwrap();
    assert!(e.reset_step(0) && !e.reset_step(1));
    assert_eq!(&out.obs[..od], &want[..]);
    assert_eq!(e.qpos(0), &[0.01, -0.02]);
}

/// `reset_some`: only the masked instances change; `None` continues their streams; a seed
/// re-seeds exactly as `reset`.
#[test]
fn reset_some_resets_the_masked_instances_from_their_streams() {
    let mut e = env("Hopper-v5", 3, &[]);
    let od = e.obs_dim();
    let mut first = vec![0.0; 3 * od];
    e.reset(9, &mut first).unwrap();
    let mut obs = first.clone();
    e.reset_some(None, Some(&[false, true, false]), &mut obs)
        .unwrap();
    assert_eq!(obs[..od], first[..od]);
    assert_ne!(obs[od..2 * od], first[od..2 * od]);
    assert_eq!(obs[2 * od..], first[2 * od..]);
    let mut again = vec![0.0; 3 * od];
    e.reset_some(Some(9), None, &mut again).unwrap();
    assert_eq!(again, first);
    assert!(matches!(
        e.reset_some(None, Some(&[true]), &mut again),
        Err(EnvError::InvalidOption {
            field: "reset_mask",
            ..
        })
    ));
}

#[test]
fn a_count_of_instances_out_of_range_is_refused_by_name_before_any_allocation() {
    use oac2::env::MAX_INSTANCES;
    // A count whose arrays could never be allocated is an error, not an aborted process.
    for n in [0, MAX_INSTANCES + 1, 1_000_000_000_000, usize::MAX] {
        let config = MujocoConfig::from_options("Ant-v5", &[]).unwrap();
        match BatchEnv::new(config, n) {
            Err(EnvError::InvalidOption { field, value, .. }) => {
                assert_eq!((field, value), ("num_envs", n.to_string()));
            }
            Err(e) => panic!("{n} instances: {e}"),
            Ok(_) => panic!("{n} instances were built"),
        }
    }
    let config = MujocoConfig::from_options("InvertedPendulum-v5", &[]).unwrap();
    let e = BatchEnv::new(config, MAX_INSTANCES).expect("the largest count is allowed");
    assert_eq!(e.num_envs(), MAX_INSTANCES);
}

#[test]
fn options_that_would_never_return_or_start_from_infinity_are_refused_by_name() {
    let opts = |k: &str, v: &str| vec![(k.to_string(), v.to_string())];
    let refused = |id: &str, k: &str, v: &str| -> &'static str {
        match MujocoConfig::from_options(id, &opts(k, v)) {
            Err(EnvError::InvalidOption { field, .. }) => field,
            Ok(config) => match BatchEnv::new(config, 2) {
                Err(EnvError::InvalidOption { field, .. }) => field,
                other => panic!("{id} {k} = {v}: {:?}", other.map(|_| "built")),
            },
            Err(e) => panic!("{id} {k} = {v}: {e}"),
        }
    };
    // One step of 10¹² physics steps would never return.
    for v in ["1001", "1000000000000"] {
        assert_eq!(
            refused("InvertedPendulum-v5", "frame_skip", v),
            "frame_skip"
        );
    }
    for id in ["Hopper-v5", "Ant-v5"] {
        for v in ["inf", "-inf"] {
            assert_eq!(refused(id, "reset_noise_scale", v), "reset_noise_scale");
        }
    }
    // The edges that remain: the largest frame_skip, and a negative scale (Gymnasium's
    // U(-s, s) for s < 0 is the same distribution), whose episodes start finite.
    let mut e = env("InvertedPendulum-v5", 2, &[("frame_skip", "1000")]);
    assert_eq!(e.frame_skip(), 1000);
    let mut obs = vec![0.0; 2 * e.obs_dim()];
    e.reset(0, &mut obs).unwrap();
    let mut e = env("Hopper-v5", 2, &[("reset_noise_scale", "-0.1")]);
    let mut obs = vec![0.0; 2 * e.obs_dim()];
    e.reset(0, &mut obs).unwrap();
    assert!(obs.iter().all(|v| v.is_finite()));
}
