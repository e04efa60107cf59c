//! The replay buffer: a ring of transitions `(s, a, r, s', terminated)` in f32.
//!
//! Memory: one transition costs `4·(2·obs_dim + act_dim + 1) + 1` bytes. For Ant
//! (obs 105, act 8) that is `4·219 + 1 = 877` bytes, so the paper's capacity of one million
//! transitions costs **877 MB** (836 MiB); HalfCheetah (17/6) costs 161 MB, Hopper (11/3)
//! 105 MB. Storage grows with use (amortised doubling up to the capacity), so a short run
//! only pays for what it stores.
//!
//! Sampling is deterministic: minibatch indices come from the caller's
//! [`Purpose::ReplaySample`](crate::rng::Purpose::ReplaySample) stream, uniformly over the
//! stored transitions.

use rand_core::Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The paper's replay capacity (Appendix B).
pub const DEFAULT_CAPACITY: usize = 1_000_000;

/// Errors from the replay buffer.
#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum ReplayError {
    #[error("replay buffer dimension `{field}` must be at least {min}, got {value}")]
    BadDimension {
        field: &'static str,
        value: usize,
        min: usize,
    },
    #[error("`{field}` has length {got}, expected {expected}")]
    Length {
        field: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("cannot sample from an empty replay buffer")]
    Empty,
}

/// A minibatch, row-major, `batch × dim` per field.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1.0 where the transition ended in a terminal state (no bootstrapping), else 0.0.
    pub terminated: Vec<f32>,
}

impl Batch {
    /// Number of transitions in the batch.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }
}

/// One stored transition, borrowed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub next_obs: &'a [f32],
    pub terminated: bool,
}

/// Ring buffer of transitions; the oldest is overwritten once `capacity` is reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    /// Next slot to write.
    head: usize,
    /// Number of stored transitions (≤ capacity).
    len: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<bool>,
}

impl Replay {
    /// An empty buffer for `capacity ≥ 1` transitions of the given dimensions.
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Result<Self, ReplayError> {
        for (field, value) in [
            ("obs_dim", obs_dim),
            ("act_dim", act_dim),
            ("capacity", capacity),
        ] {
            if value == 0 {
                return Err(ReplayError::BadDimension {
                    field,
                    value,
                    min: 1,
                });
            }
        }
        Ok(Replay {
            obs_dim,
            act_dim,
            capacity,
            head: 0,
            len: 0,
            obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            terminated: Vec::new(),
        })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Bytes one stored transition costs.
    pub fn bytes_per_transition(obs_dim: usize, act_dim: usize) -> usize {
        4 * (2 * obs_dim + act_dim + 1) + 1
    }

    /// Stores one transition (observations in f64 are rounded to f32).
    pub fn push(
        &mut self,
        obs: &[f64],
        action: &[f64],
        reward: f64,
        next_obs: &[f64],
        terminated: bool,
    ) -> Result<(), ReplayError> {
        let (o, a) = (self.obs_dim, self.act_dim);
        for (field, got, expected) in [
            ("obs", obs.len(), o),
            ("action", action.len(), a),
            ("next_obs", next_obs.len(), o),
        ] {
            if got != expected {
                return Err(ReplayError::Length {
                    field,
                    got,
                    expected,
                });
            }
        }
        let to32 = |x: &f64| *x as f32;
        if self.head == self.reward.len() {
            // Still growing: append.
            self.obs.extend(obs.iter().map(to32));
            self.action.extend(action.iter().map(to32));
            self.reward.push(reward as f32);
            self.next_obs.extend(next_obs.iter().map(to32));
            self.terminated.push(terminated);
        } else {
            let i = self.head;
            for (d, s) in self.obs[i * o..(i + 1) * o].iter_mut().zip(obs) {
                *d = *s as f32;
            }
            for (d, s) in self.action[i * a..(i + 1) * a].iter_mut().zip(action) {
                *d = *s as f32;
            }
            self.reward[i] = reward as f32;
            for (d, s) in self.next_obs[i * o..(i + 1) * o].iter_mut().zip(next_obs) {
                *d = *s as f32;
            }
            self.terminated[i] = terminated;
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    fn index(rng: &mut impl Rng, n: usize) -> usize {
        crate::rng::index_below(rng, n)
    }

    /// Draws `batch_size` transitions uniformly with replacement into `out`, consuming
    /// exactly `batch_size` words of `rng`.
    pub fn sample_into(
        &self,
        batch_size: usize,
        rng: &mut impl Rng,
        out: &mut Batch,
    ) -> Result<(), ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        let (o, a) = (self.obs_dim, self.act_dim);
        out.obs.clear();
        out.action.clear();
        out.reward.clear();
        out.next_obs.clear();
        out.terminated.clear();
        for _ in 0..batch_size {
            let i = Self::index(rng, self.len);
            out.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            out.action
                .extend_from_slice(&self.action[i * a..(i + 1) * a]);
            out.reward.push(self.reward[i]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            out.terminated
                .push(if self.terminated[i] { 1.0 } else { 0.0 });
        }
        Ok(())
    }

    /// Transition in slot `i` (storage order; for tests and inspection).
    pub fn get(&self, i: usize) -> Option<Transition<'_>> {
        if i >= self.len {
            return None;
        }
        let (o, a) = (self.obs_dim, self.act_dim);
        Some(Transition {
            obs: &self.obs[i * o..(i + 1) * o],
            action: &self.action[i * a..(i + 1) * a],
            reward: self.reward[i],
            next_obs: &self.next_obs[i * o..(i + 1) * o],
            terminated: self.terminated[i],
        })
    }
}

/// The whole ring of a [`Replay`] as plain arrays (for checkpoints): the dimensions, the
/// write position `head`, the count `len` and the stored rows in slot order. Generic over the
/// array type: borrowed slices to save without copying, vectors to restore.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayParts<F, B> {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub capacity: usize,
    pub head: usize,
    pub len: usize,
    pub obs: F,
    pub action: F,
    pub reward: F,
    pub next_obs: F,
    pub terminated: B,
}

impl Replay {
    /// The ring, borrowed.
    pub fn parts(&self) -> ReplayParts<&[f32], &[bool]> {
        ReplayParts {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            capacity: self.capacity,
            head: self.head,
            len: self.len,
            obs: &self.obs,
            action: &self.action,
            reward: &self.reward,
            next_obs: &self.next_obs,
            terminated: &self.terminated,
        }
    }

    /// The buffer holding `parts`; checks the dimensions, `len ≤ capacity`, the write
    /// position (`head = len` while growing, `head < capacity` when full) and every array
    /// length (`len` rows).
    pub fn from_parts(p: ReplayParts<Vec<f32>, Vec<bool>>) -> Result<Self, ReplayError> {
        let mut r = Replay::new(p.obs_dim, p.act_dim, p.capacity)?;
        let head_ok = if p.len < p.capacity {
            p.head == p.len
        } else {
            p.head < p.capacity
        };
        if p.len > p.capacity || !head_ok {
            return Err(ReplayError::Length {
                field: "head/len",
                got: p.head,
                expected: p.len % p.capacity,
            });
        }
        let (o, a, n) = (p.obs_dim, p.act_dim, p.len);
        let (no, na) = (n.checked_mul(o), n.checked_mul(a));
        for (field, got, expected) in [
            ("obs", p.obs.len(), no),
            ("action", p.action.len(), na),
            ("reward", p.reward.len(), Some(n)),
            ("next_obs", p.next_obs.len(), no),
            ("terminated", p.terminated.len(), Some(n)),
        ] {
            let expected = expected.unwrap_or(usize::MAX);
            if got != expected {
                return Err(ReplayError::Length {
                    field,
                    got,
                    expected,
                });
            }
        }
        r.head = p.head;
        r.len = p.len;
        r.obs = p.obs;
        r.action = p.action;
        r.reward = p.reward;
        r.next_obs = p.next_obs;
        r.terminated = p.terminated;
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Purpose, stream};

    fn push_k(r: &mut Replay, k: usize) {
        let v = k as f64;
        r.push(
            &[v, -v],
            &[0.5 * v],
            v,
            &[v + 1.0, -v - 1.0],
            k.is_multiple_of(3),
        )
        .unwrap();
    }

    fn owned(r: &Replay) -> ReplayParts<Vec<f32>, Vec<bool>> {
        let p = r.parts();
        ReplayParts {
            obs_dim: p.obs_dim,
            act_dim: p.act_dim,
            capacity: p.capacity,
            head: p.head,
            len: p.len,
            obs: p.obs.to_vec(),
            action: p.action.to_vec(),
            reward: p.reward.to_vec(),
            next_obs: p.next_obs.to_vec(),
            terminated: p.terminated.to_vec(),
        }
    }

    #[test]
    fn a_ring_rebuilt_from_its_parts_samples_and_overwrites_identically() {
        for pushes in [2, 5, 9] {
            let mut a = Replay::new(2, 1, 4).unwrap();
            for k in 0..pushes {
                push_k(&mut a, k);
            }
            let mut b = Replay::from_parts(owned(&a)).unwrap();
            assert_eq!(a, b);
            push_k(&mut a, 100);
            push_k(&mut b, 100);
            assert_eq!(a, b, "the next write lands in the same slot");
            let (mut ba, mut bb) = (Batch::default(), Batch::default());
            a.sample_into(6, &mut stream(1, Purpose::Testing, 0), &mut ba)
                .unwrap();
            b.sample_into(6, &mut stream(1, Purpose::Testing, 0), &mut bb)
                .unwrap();
            assert_eq!(ba, bb);
        }
    }

    #[test]
    fn inconsistent_parts_are_refused_naming_the_field() {
        let mut a = Replay::new(2, 1, 4).unwrap();
        for k in 0..3 {
            push_k(&mut a, k);
        }
        let mut p = owned(&a);
        p.next_obs.pop();
        assert_eq!(
            Replay::from_parts(p),
            Err(ReplayError::Length {
                field: "next_obs",
                got: 5,
                expected: 6
            })
        );
        let mut p = owned(&a);
        p.head = 1;
        assert!(matches!(
            Replay::from_parts(p),
            Err(ReplayError::Length {
                field: "head/len",
                ..
            })
        ));
    }

    #[test]
    fn ring_overwrites_the_oldest_transition() {
        let mut r = Replay::new(2, 1, 3).unwrap();
        for k in 0..5 {
            push_k(&mut r, k);
        }
        assert_eq!(r.len(), 3);
        // Slots hold transitions 3, 4, 2 (slot 0 ← 3, slot 1 ← 4).
        let rewards: Vec<f32> = (0..3).map(|i| r.get(i).unwrap().reward).collect();
        assert_eq!(rewards, vec![3.0, 4.0, 2.0]);
        let t = r.get(0).unwrap();
        assert_eq!(t.obs, &[3.0, -3.0][..]);
        assert_eq!(t.action, &[1.5][..]);
        assert_eq!(t.next_obs, &[4.0, -4.0][..]);
        assert!(t.terminated);
    }

    #[test]
    fn sampling_is_deterministic_and_covers_the_buffer() {
        let mut r = Replay::new(2, 1, 100).unwrap();
        for k in 0..10 {
            push_k(&mut r, k);
        }
        let mut b1 = Batch::default();
        let mut b2 = Batch::default();
        r.sample_into(500, &mut stream(4, Purpose::ReplaySample, 0), &mut b1)
            .unwrap();
        r.sample_into(500, &mut stream(4, Purpose::ReplaySample, 0), &mut b2)
            .unwrap();
        assert_eq!(b1, b2);
        assert_eq!(b1.len(), 500);
        let mut seen = [0usize; 10];
        for j in 0..500 {
            let k = b1.reward[j] as usize;
            seen[k] += 1;
            // Rows stay aligned across fields.
            assert_eq!(b1.obs[2 * j], k as f32);
            assert_eq!(b1.next_obs[2 * j + 1], -(k as f32) - 1.0);
            assert_eq!(
                b1.terminated[j],
                if k.is_multiple_of(3) { 1.0 } else { 0.0 }
            );
        }
        // Expected 50 each; a count outside [20, 90] has probability far below 1e-6.
        assert!(seen.iter().all(|&c| (20..=90).contains(&c)), "{seen:?}");
        let mut b3 = Batch::default();
        r.sample_into(500, &mut stream(5, Purpose::ReplaySample, 0), &mut b3)
            .unwrap();
        assert_ne!(b1, b3);
    }

    #[test]
    fn rejects_wrong_lengths_and_empty_sampling() {
        let mut r = Replay::new(2, 1, 10).unwrap();
        assert_eq!(
            r.push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false),
            Err(ReplayError::Length {
                field: "obs",
                got: 1,
                expected: 2
            })
        );
        let mut b = Batch::default();
        assert_eq!(
            r.sample_into(4, &mut stream(0, Purpose::Testing, 0), &mut b),
            Err(ReplayError::Empty)
        );
        assert!(Replay::new(0, 1, 10).is_err());
    }

    #[test]
    fn ant_sized_million_costs_877_megabytes() {
        assert_eq!(
            Replay::bytes_per_transition(105, 8) * DEFAULT_CAPACITY,
            877_000_000
        );
    }

    #[test]
    fn serde_round_trip_keeps_ring_position() {
        let mut r = Replay::new(2, 1, 3).unwrap();
        for k in 0..4 {
            push_k(&mut r, k);
        }
        let json = serde_json::to_string(&r).unwrap();
        let mut back: Replay = serde_json::from_str(&json).unwrap();
        assert_eq!(back, r);
        push_k(&mut back, 4);
        push_k(&mut r, 4);
        assert_eq!(back, r);
    }
}
