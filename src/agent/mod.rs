//! The agent: tanh-Gaussian policy semantics, replay buffer, exploration per step, and the
//! SAC update shared by SAC, OAC and OAC2.

pub mod explore;
pub mod policy;
pub mod replay;
pub mod sac;
