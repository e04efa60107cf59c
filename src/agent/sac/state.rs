//! The whole learning state of a [`Sac`] as plain data, for checkpoints: networks, target
//! networks, `log α` and the three Adam optimisers (moments and step counts).
//!
//! [`Sac::state`] and [`Sac::from_state`] are the only coupling between the checkpoint format
//! and the agent's internals: scratch buffers are not state (every update overwrites them), so
//! an agent rebuilt from its state continues bit for bit.

use super::{AgentError, Sac, SacConfig, Scratch};
use crate::nn::{Adam, Mlp};
use serde::{Deserialize, Serialize};

/// Everything an update reads or writes, owned (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SacState {
    pub config: SacConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policy: Mlp<f32>,
    pub q1: Mlp<f32>,
    pub q2: Mlp<f32>,
    pub q1_target: Mlp<f32>,
    pub q2_target: Mlp<f32>,
    pub log_alpha: f32,
    pub policy_opt: Adam<f32>,
    pub critic_opt: Adam<f32>,
    pub alpha_opt: Adam<f32>,
}

impl Sac {
    /// A copy of the learning state.
    pub fn state(&self) -> SacState {
        SacState {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            policy: self.policy.clone(),
            q1: self.q1.clone(),
            q2: self.q2.clone(),
            q1_target: self.q1_target.clone(),
            q2_target: self.q2_target.clone(),
            log_alpha: self.log_alpha,
            policy_opt: self.policy_opt.clone(),
            critic_opt: self.critic_opt.clone(),
            alpha_opt: self.alpha_opt.clone(),
        }
    }

    /// The agent with learning state `state`. Checks that the networks fit `obs_dim → act_dim`
    /// (policy `obs → 2·act`, critics and targets `obs + act → 1`, targets shaped like their
    /// critics) and that `log α` is finite; the optimisers check their moments on every step.
    pub fn from_state(state: SacState) -> Result<Sac, AgentError> {
        let (o, d) = (state.obs_dim, state.act_dim);
        let bad = |field: &'static str, value: String| AgentError::InvalidOption {
            field,
            value,
            expected: "a network of the shape the agent's obs_dim/act_dim imply",
        };
        let dims = |m: &Mlp<f32>| (m.in_dim(), m.out_dim());
        if o == 0 || d == 0 {
            return Err(AgentError::InvalidOption {
                field: "obs_dim/act_dim",
                value: format!("{o}/{d}"),
                expected: "both at least 1",
            });
        }
        // A damaged checkpoint can hold any dimensions: the widths they imply must exist.
        let (Some(policy_out), Some(critic_in)) = (d.checked_mul(2), o.checked_add(d)) else {
            return Err(AgentError::InvalidOption {
                field: "obs_dim/act_dim",
                value: format!("{o}/{d}"),
                expected: "dimensions whose sum and 2·act_dim fit in a machine word",
            });
        };
        if dims(&state.policy) != (o, policy_out) {
            return Err(bad("policy", format!("{:?}", dims(&state.policy))));
        }
        for (field, net) in [
            ("q1", &state.q1),
            ("q2", &state.q2),
            ("q1_target", &state.q1_target),
            ("q2_target", &state.q2_target),
        ] {
            if dims(net) != (critic_in, 1) {
                return Err(bad(field, format!("{:?}", dims(net))));
            }
        }
        for (field, target, critic) in [
            ("q1_target", &state.q1_target, &state.q1),
            ("q2_target", &state.q2_target, &state.q2),
        ] {
            if target.param_lens() != critic.param_lens() {
                return Err(bad(field, format!("{:?}", target.param_lens())));
            }
        }
        if !state.log_alpha.is_finite() {
            return Err(AgentError::InvalidOption {
                field: "log_alpha",
                value: state.log_alpha.to_string(),
                expected: "a finite number",
            });
        }
        Ok(Sac {
            config: state.config,
            obs_dim: o,
            act_dim: d,
            policy: state.policy,
            q1: state.q1,
            q2: state.q2,
            q1_target: state.q1_target,
            q2_target: state.q2_target,
            log_alpha: state.log_alpha,
            policy_opt: state.policy_opt,
            critic_opt: state.critic_opt,
            alpha_opt: state.alpha_opt,
            scratch: Scratch::default(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::replay::Batch;
    use crate::rng::{self, Purpose};

    fn batch(b: usize, o: usize, d: usize) -> Batch {
        let mut r = rng::stream(3, Purpose::Testing, 0);
        let mut draw = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| rng::uniform(&mut r, -1.0, 1.0) as f32)
                .collect()
        };
        Batch {
            obs: draw(b * o),
            action: draw(b * d),
            reward: draw(b),
            next_obs: draw(b * o),
            terminated: (0..b).map(|i| (i % 5 == 0) as u8 as f32).collect(),
        }
    }

    #[test]
    fn an_agent_rebuilt_from_its_state_continues_bit_for_bit() {
        let config = SacConfig {
            hidden: vec![16, 16],
            batch_size: 8,
            ..SacConfig::default()
        };
        let mut a = Sac::new(3, 2, config, 5).unwrap();
        let mut noise = rng::stream(5, Purpose::UpdateNoise, 0);
        let bt = batch(8, 3, 2);
        for _ in 0..3 {
            a.update(&bt, &mut noise).unwrap();
        }
        let mut b = Sac::from_state(a.state()).unwrap();
        let mut noise_b = noise.clone();
        for _ in 0..3 {
            a.update(&bt, &mut noise).unwrap();
            b.update(&bt, &mut noise_b).unwrap();
        }
        assert_eq!(a.params_sha256(), b.params_sha256());
        assert_eq!(a.state(), b.state());
    }

    #[test]
    fn dimensions_too_large_for_the_widths_they_imply_are_refused_not_overflowed() {
        // Found by the checkpoint_decode fuzz target: `2 · act_dim` overflowed.
        let a = Sac::new(3, 2, SacConfig::default(), 0).unwrap();
        for (o, d) in [
            (3, usize::MAX / 2 + 1),
            (usize::MAX, 2),
            (usize::MAX - 1, 2),
        ] {
            let mut s = a.state();
            (s.obs_dim, s.act_dim) = (o, d);
            match Sac::from_state(s) {
                Err(AgentError::InvalidOption { field, value, .. }) => {
                    assert_eq!(field, "obs_dim/act_dim");
                    assert_eq!(value, format!("{o}/{d}"));
                }
                other => panic!("{o}/{d}: unexpected {other:?}"),
            }
        }
    }

    #[test]
    fn a_state_whose_policy_does_not_fit_the_dimensions_is_refused() {
        let a = Sac::new(3, 2, SacConfig::default(), 0).unwrap();
        let mut s = a.state();
        s.act_dim = 1;
        match Sac::from_state(s) {
            Err(AgentError::InvalidOption { field, .. }) => assert_eq!(field, "policy"),
            other => panic!("unexpected {other:?}"),
        }
    }
}
