//! Arbitrary bytes into the checkpoint decoder. Invariants, not just "no panic":
//! - mode 0 (first byte even): the rest is a whole file. `decode` may succeed only if the file
//!   is exactly `64 + len` bytes and its SHA-256 (recomputed here from the spec, not by the
//!   library) matches; a success re-encodes to a file that decodes to the same encoding.
//! - mode 1 (first byte odd): the rest is a payload, wrapped here in a valid header; the
//!   container checks must then pass, so the only allowed failures are payload decode errors.
//!   The same payload is also decoded as a run checkpoint (`train::checkpoint`); whatever
//!   decodes must then rebuild (replay ring, agent, configuration) with an error or a value,
//!   never a panic, and a rebuilt ring must sample.
#![no_main]

use libfuzzer_sys::fuzz_target;
use oac2::agent::replay::{Batch, Replay};
use oac2::agent::sac::Sac;
use oac2::rng::StreamState;
use oac2::train::TrainConfig;
use oac2::train::checkpoint;
use oac2::train::checkpoint_file::{FormatError, decode, encode};
use sha2::{Digest, Sha256};

const SCHEMA: u32 = 3;

/// Covers varints, floats, strings, options, bools, fixed arrays and u128.
type Payload = (
    u32,
    Vec<f32>,
    String,
    Vec<(u8, Option<i64>)>,
    bool,
    Vec<StreamState>,
);

/// The 64-byte header of the documented format, built independently of the library.
fn header_for(payload: &[u8], schema: u32) -> Vec<u8> {
    let mut h = Vec::with_capacity(64);
    h.extend_from_slice(b"OAC2CKPT");
    h.extend_from_slice(&1u32.to_le_bytes()); // format version
    h.extend_from_slice(&1u32.to_le_bytes()); // postcard
    h.extend_from_slice(&schema.to_le_bytes());
    h.extend_from_slice(&0u32.to_le_bytes()); // reserved
    h.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let mut hasher = Sha256::new();
    hasher.update(payload);
    hasher.update(&h);
    h.extend_from_slice(&hasher.finalize());
    h
}

fn checksum_matches(file: &[u8]) -> bool {
    if file.len() < 64 {
        return false;
    }
    let len = u64::from_le_bytes(file[24..32].try_into().unwrap());
    if file.len() as u64 != 64 + len {
        return false;
    }
    let mut hasher = Sha256::new();
    hasher.update(&file[64..]);
    hasher.update(&file[..32]);
    hasher.finalize().as_slice() == &file[32..64]
}

fn check_reencoding(value: &Payload) {
    let once = encode(SCHEMA, value).expect("a decoded value must encode");
    let back: Payload = decode(&once, SCHEMA).expect("our own encoding must decode");
    let twice = encode(SCHEMA, &back).unwrap();
    assert_eq!(once, twice, "encode ∘ decode is not stable");
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    if mode % 2 == 0 {
        let result = decode::<Payload>(rest, SCHEMA);
        if let Ok(value) = &result {
            assert!(
                checksum_matches(rest),
                "decode accepted a file whose checksum fails"
            );
            check_reencoding(value);
        }
        if let Err(FormatError::ChecksumMismatch { .. }) = &result {
            assert!(
                !checksum_matches(rest),
                "checksum reported bad but it matches"
            );
        }
    } else {
        let mut file = header_for(rest, SCHEMA);
        file.extend_from_slice(rest);
        match decode::<Payload>(&file, SCHEMA) {
            Ok(value) => check_reencoding(&value),
            Err(FormatError::Payload { .. } | FormatError::PayloadTrailing { .. }) => {}
            Err(other) => panic!("valid container rejected: {other}"),
        }
        let mut run_file = header_for(rest, checkpoint::RUN_SCHEMA);
        run_file.extend_from_slice(rest);
        match checkpoint::decode(&run_file) {
            Ok(ck) => {
                let _ = TrainConfig::from_toml(&ck.config_toml, std::path::Path::new("fuzz"));
                let _ = Sac::from_state(ck.sac);
                if let Some(parts) = ck.replay.into_parts()
                    && let Ok(replay) = Replay::from_parts(parts)
                    && !replay.is_empty()
                {
                    let mut batch = Batch::default();
                    let mut rng = oac2::rng::stream(0, oac2::rng::Purpose::Testing, 0);
                    replay.sample_into(4, &mut rng, &mut batch).unwrap();
                    assert_eq!(batch.len(), 4);
                }
            }
            Err(FormatError::Payload { .. } | FormatError::PayloadTrailing { .. }) => {}
            Err(other) => panic!("valid run container rejected: {other}"),
        }
    }
});
