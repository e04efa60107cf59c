//! # oac2
//!
//! Verified optimistic exploration for off-policy actor-critic RL: SAC, OAC and OAC2 on
//! batched MuJoCo environments, with exact critic Hessians from a small autodiff tape.
//!
//! Rooms, in data-flow order: [`env`](mod@env) → [`explore`] → `agent` → `train`; [`autodiff`] and [`nn`]
//! serve the agent (networks, losses, exact critic Hessians).

#![forbid(unsafe_op_in_unsafe_fn)]

pub mod agent;
pub mod autodiff;
pub mod env;
pub mod explore;
pub mod export;
pub mod files;
// nn's docs link its private kernels (e.g. the AVX-512 paths); those links resolve with
// `cargo doc --document-private-items` and are meant for readers of the source.
#[allow(rustdoc::private_intra_doc_links)]
pub mod nn;
#[cfg(feature = "python")]
mod python;
pub mod rng;
pub mod sweep;
pub mod train;
