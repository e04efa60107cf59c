//! The checkpoint container: round trips, the documented byte layout, typed errors for every
//! kind of damage, read-only failure, and crash safety (simulated and with real SIGKILLs).

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use oac2::rng::{Purpose, stream, uniform};
use oac2::train::checkpoint_file::{
    CheckpointError, FORMAT_VERSION, FormatError, HEADER_LEN, MAGIC, decode, encode, read,
    read_header, stale_temp_files, verify, write_atomic,
};
use proptest::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

const SCHEMA: u32 = 7;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
enum Mode {
    Sac,
    Oac { beta_ub: f64 },
    Oac2 { epsilon: f64, delta: f64 },
}

/// A stand-in for a training state: counters, an RNG position, weights, flags, an enum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Payload {
    step: u64,
    word_pos: u128,
    name: String,
    weights: Vec<f32>,
    terminated: Vec<bool>,
    mode: Mode,
    alpha: Option<f64>,
}

fn sample_payload() -> Payload {
    Payload {
        step: 123_456,
        word_pos: (1u128 << 100) + 5,
        name: "critic1.layer0.weight".into(),
        weights: (0..1000).map(|i| (i as f32 * 0.37).sin()).collect(),
        terminated: (0..100).map(|i| i % 7 == 0).collect(),
        mode: Mode::Oac2 {
            epsilon: -6.0,
            delta: 23.53,
        },
        alpha: Some(0.2),
    }
}

fn payload_strategy() -> impl Strategy<Value = Payload> {
    let mode = prop_oneof![
        Just(Mode::Sac),
        (-10.0f64..10.0).prop_map(|beta_ub| Mode::Oac { beta_ub }),
        ((-10.0f64..0.0), (0.0f64..50.0))
            .prop_map(|(epsilon, delta)| Mode::Oac2 { epsilon, delta }),
    ];
    (
        any::<u64>(),
        any::<u128>(),
        "[a-z0-9._]{0,24}",
        prop::collection::vec(-1e6f32..1e6, 0..200),
        prop::collection::vec(any::<bool>(), 0..50),
        mode,
        prop::option::of(0.0f64..10.0),
    )
        .prop_map(
            |(step, word_pos, name, weights, terminated, mode, alpha)| Payload {
                step,
                word_pos,
                name,
                weights,
                terminated,
                mode,
                alpha,
            },
        )
}

fn invalid_reason(err: CheckpointError, path: &Path) -> FormatError {
    match err {
        CheckpointError::Invalid { path: p, reason } => {
            assert_eq!(p, path, "error must name the file");
            reason
        }
        other => panic!("expected an Invalid error, got {other:?}"),
    }
}

/// Every file in `dir` with its bytes, to prove a failed read changed nothing.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut v: Vec<_> = fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let b = fs::read(&p).unwrap();
            (p, b)
        })
        .collect();
    v.sort();
    v
}

proptest! {
    #[test]
    fn decode_inverts_encode(p in payload_strategy()) {
        let bytes = encode(SCHEMA, &p).unwrap();
        prop_assert_eq!(decode::<Payload>(&bytes, SCHEMA).unwrap(), p);
    }

    #[test]
    fn encoding_is_deterministic(p in payload_strategy()) {
        prop_assert_eq!(encode(SCHEMA, &p).unwrap(), encode(SCHEMA, &p.clone()).unwrap());
    }

    #[test]
    fn every_single_bit_flip_is_rejected(p in payload_strategy(), pos in any::<prop::sample::Index>(), bit in 0u8..8) {
        let mut bytes = encode(SCHEMA, &p).unwrap();
        let i = pos.index(bytes.len());
        bytes[i] ^= 1 << bit;
        prop_assert!(decode::<Payload>(&bytes, SCHEMA).is_err(), "flip of bit {} at byte {} accepted", bit, i);
    }

    #[test]
    fn every_strict_prefix_is_rejected(p in payload_strategy(), cut in any::<prop::sample::Index>()) {
        let bytes = encode(SCHEMA, &p).unwrap();
        let n = cut.index(bytes.len());
        let err = decode::<Payload>(&bytes[..n], SCHEMA).unwrap_err();
        prop_assert!(
            matches!(err, FormatError::TruncatedHeader { .. } | FormatError::TruncatedPayload { .. }),
            "prefix of {} bytes gave {:?}", n, err
        );
    }
}

#[test]
fn header_fields_sit_at_the_documented_offsets() {
    let p = sample_payload();
    let bytes = encode(SCHEMA, &p).unwrap();
    assert_eq!(&bytes[0..8], b"OAC2CKPT");
    assert_eq!(&bytes[0..8], &MAGIC);
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 1);
    assert_eq!(FORMAT_VERSION, 1);
    assert_eq!(u32::from_le_bytes(bytes[12..16].try_into().unwrap()), 1); // postcard
    assert_eq!(
        u32::from_le_bytes(bytes[16..20].try_into().unwrap()),
        SCHEMA
    );
    assert_eq!(u32::from_le_bytes(bytes[20..24].try_into().unwrap()), 0);
    let len = u64::from_le_bytes(bytes[24..32].try_into().unwrap());
    assert_eq!(HEADER_LEN, 64);
    assert_eq!(len as usize, bytes.len() - 64);
    // The payload is exactly postcard's encoding of the value.
    assert_eq!(&bytes[64..], postcard::to_allocvec(&p).unwrap().as_slice());
    // Checksum = SHA-256(payload ‖ header[0..32]), computed here independently.
    let mut h = Sha256::new();
    h.update(&bytes[64..]);
    h.update(&bytes[..32]);
    let digest: [u8; 32] = h.finalize().into();
    assert_eq!(&bytes[32..64], &digest);
    let (header, payload) = verify(&bytes).unwrap();
    assert_eq!(header.schema, SCHEMA);
    assert_eq!(header.payload_len, len);
    assert_eq!(payload, &bytes[64..]);
}

#[test]
fn written_file_is_the_encoding_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.ckpt");
    let p = sample_payload();
    let info = write_atomic(&path, SCHEMA, &p).unwrap();
    let on_disk = fs::read(&path).unwrap();
    assert_eq!(on_disk, encode(SCHEMA, &p).unwrap());
    assert_eq!(info.file_len, on_disk.len() as u64);
    assert_eq!(info.removed_stale, 0);
    assert_eq!(read::<Payload>(&path, SCHEMA).unwrap(), p);
    assert_eq!(read_header(&path).unwrap().schema, SCHEMA);
    // Overwriting replaces it and leaves no temporary behind.
    let mut q = p.clone();
    q.step += 1;
    write_atomic(&path, SCHEMA, &q).unwrap();
    assert_eq!(read::<Payload>(&path, SCHEMA).unwrap(), q);
    assert_eq!(snapshot(dir.path()).len(), 1);
}

/// Writes `bytes` as `name` in a fresh directory, reads it back expecting failure, and checks
/// the directory is byte-for-byte unchanged.
fn read_damaged(bytes: &[u8]) -> (FormatError, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.ckpt");
    fs::write(&path, bytes).unwrap();
    let before = snapshot(dir.path());
    let err = read::<Payload>(&path, SCHEMA).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert_eq!(
        snapshot(dir.path()),
        before,
        "a failed read changed the directory"
    );
    (invalid_reason(err, &path), msg)
}

#[test]
fn wrong_magic_is_reported_with_the_bytes_found() {
    let mut bytes = encode(SCHEMA, &sample_payload()).unwrap();
    bytes[..8].copy_from_slice(b"PK\x03\x04zip!");
    let (reason, msg) = read_damaged(&bytes);
    match reason {
        FormatError::BadMagic { expected, found } => {
            assert_eq!(expected, MAGIC);
            assert_eq!(&found, b"PK\x03\x04zip!");
        }
        other => panic!("{other:?}"),
    }
    assert!(msg.contains("magic"), "{msg}");
}

#[test]
fn wrong_version_names_expected_and_found() {
    let mut bytes = encode(SCHEMA, &sample_payload()).unwrap();
    bytes[8..12].copy_from_slice(&2u32.to_le_bytes());
    let (reason, msg) = read_damaged(&bytes);
    assert!(
        matches!(
            reason,
            FormatError::UnsupportedVersion {
                expected: 1,
                found: 2
            }
        ),
        "{reason:?}"
    );
    assert!(
        msg.contains("version 2") && msg.contains("version 1"),
        "{msg}"
    );
}

#[test]
fn truncated_payload_names_declared_and_available_lengths() {
    let bytes = encode(SCHEMA, &sample_payload()).unwrap();
    let full = (bytes.len() - HEADER_LEN) as u64;
    let (reason, _) = read_damaged(&bytes[..bytes.len() - 10]);
    match reason {
        FormatError::TruncatedPayload {
            offset,
            declared,
            available,
        } => {
            assert_eq!(offset, 64);
            assert_eq!(declared, full);
            assert_eq!(available, full - 10);
        }
        other => panic!("{other:?}"),
    }
    let (reason, _) = read_damaged(&bytes[..30]);
    assert!(
        matches!(
            reason,
            FormatError::TruncatedHeader {
                len: 30,
                needed: 64
            }
        ),
        "{reason:?}"
    );
    let (reason, _) = read_damaged(&[]);
    assert!(
        matches!(reason, FormatError::TruncatedHeader { len: 0, .. }),
        "{reason:?}"
    );
}

#[test]
fn corrupted_payload_is_a_checksum_mismatch() {
    let mut bytes = encode(SCHEMA, &sample_payload()).unwrap();
    let i = HEADER_LEN + 500;
    bytes[i] = bytes[i].wrapping_add(1);
    let (reason, msg) = read_damaged(&bytes);
    match reason {
        FormatError::ChecksumMismatch {
            offset,
            len,
            stored,
            computed,
        } => {
            assert_eq!(offset, 64);
            assert_eq!(len as usize, bytes.len() - 64);
            assert_ne!(stored, computed);
            assert_eq!(stored.len(), 64);
        }
        other => panic!("{other:?}"),
    }
    assert!(msg.contains("checksum"), "{msg}");
}

#[test]
fn appended_bytes_are_rejected() {
    let mut bytes = encode(SCHEMA, &sample_payload()).unwrap();
    let end = bytes.len() as u64;
    bytes.extend_from_slice(b"junk");
    let (reason, _) = read_damaged(&bytes);
    assert!(
        matches!(reason, FormatError::TrailingBytes { offset, extra: 4 } if offset == end),
        "{reason:?}"
    );
}

#[test]
fn wrong_schema_and_wrong_type_are_distinct_errors() {
    let bytes = encode(SCHEMA + 1, &sample_payload()).unwrap();
    let (reason, _) = read_damaged(&bytes);
    assert!(
        matches!(
            reason,
            FormatError::SchemaMismatch {
                expected: SCHEMA,
                found
            } if found == SCHEMA + 1
        ),
        "{reason:?}"
    );
    // Authentic file, right schema tag, but a payload of another type.
    let other = encode(SCHEMA, &(1u8, 2u8)).unwrap();
    let (reason, _) = read_damaged(&other);
    assert!(
        matches!(
            reason,
            FormatError::Payload {
                offset: 64,
                len: 2,
                ..
            }
        ),
        "{reason:?}"
    );
    let longer = encode(SCHEMA, &vec![0u8; 40]).unwrap();
    let err = decode::<u8>(&longer, SCHEMA).unwrap_err();
    assert!(
        matches!(
            err,
            FormatError::PayloadTrailing {
                unread: 40,
                len: 41,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("absent.ckpt");
    match read::<Payload>(&path, SCHEMA).unwrap_err() {
        CheckpointError::Io {
            path: p, source, ..
        } => {
            assert_eq!(p, path);
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
        }
        other => panic!("{other:?}"),
    }
    let nowhere = dir.path().join("no_such_dir").join("x.ckpt");
    assert!(matches!(
        write_atomic(&nowhere, SCHEMA, &1u8).unwrap_err(),
        CheckpointError::Io { .. }
    ));
}

/// A payload whose `Serialize` fails half-way, as a buggy or unsupported field would.
struct FailsHalfway;

impl Serialize for FailsHalfway {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{Error, SerializeSeq};
        let mut seq = s.serialize_seq(Some(3))?;
        seq.serialize_element(&1u32)?;
        Err(S::Error::custom("field cannot be encoded"))
    }
}

#[test]
fn failed_write_keeps_the_previous_checkpoint_and_leaves_no_debris() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.ckpt");
    let p = sample_payload();
    write_atomic(&path, SCHEMA, &p).unwrap();
    let before = snapshot(dir.path());
    let err = write_atomic(&path, SCHEMA, &FailsHalfway).unwrap_err();
    assert!(matches!(err, CheckpointError::Encode { .. }), "{err:?}");
    assert_eq!(snapshot(dir.path()), before);
    assert_eq!(read::<Payload>(&path, SCHEMA).unwrap(), p);
}

#[test]
fn crash_mid_write_keeps_old_checkpoint_and_next_write_cleans_up() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.ckpt");
    let old = sample_payload();
    write_atomic(&path, SCHEMA, &old).unwrap();
    // Simulate a writer killed half-way: a partial temporary file named as write_atomic names
    // it (".NAME.tmp.PID"), holding the first half of the next checkpoint.
    let mut next = old.clone();
    next.step += 1000;
    next.weights.iter_mut().for_each(|w| *w *= 2.0);
    let next_bytes = encode(SCHEMA, &next).unwrap();
    let stale = dir.path().join(".state.ckpt.tmp.4242");
    fs::write(&stale, &next_bytes[..next_bytes.len() / 2]).unwrap();
    // An unrelated file with a similar name must survive the clean-up.
    let bystander = dir.path().join(".state.ckpt.tmp.notes");
    fs::write(&bystander, b"keep me").unwrap();

    assert_eq!(read::<Payload>(&path, SCHEMA).unwrap(), old);
    assert_eq!(stale_temp_files(&path).unwrap(), vec![stale.clone()]);

    let info = write_atomic(&path, SCHEMA, &next).unwrap();
    assert_eq!(info.removed_stale, 1);
    assert!(!stale.exists());
    assert!(stale_temp_files(&path).unwrap().is_empty());
    assert_eq!(fs::read(&bystander).unwrap(), b"keep me");
    assert_eq!(read::<Payload>(&path, SCHEMA).unwrap(), next);
}

// ---- real SIGKILLs ------------------------------------------------------------------------

const CHILD_ENV: &str = "OAC2_CHECKPOINT_KILL_TEST_PATH";
const BIG_SCHEMA: u32 = 11;
const BIG_LEN: usize = 1 << 21; // 2 Mi floats = 8 MiB per checkpoint

/// A large payload whose every element is a function of its generation, so a torn mix of
/// two generations is detectable even if it somehow passed the checksum.
#[derive(Serialize, Deserialize)]
struct Big {
    generation: u64,
    data: Vec<f32>,
}

fn big_value(generation: u64, i: usize) -> f32 {
    ((generation.wrapping_mul(2_654_435_761) ^ i as u64) % 1_000_003) as f32
}

impl Big {
    fn new(generation: u64) -> Big {
        Big {
            generation,
            data: (0..BIG_LEN).map(|i| big_value(generation, i)).collect(),
        }
    }

    fn is_whole(&self) -> bool {
        self.data.len() == BIG_LEN
            && self
                .data
                .iter()
                .enumerate()
                .all(|(i, &v)| v == big_value(self.generation, i))
    }
}

/// The child process of `sigkill_during_writes_leaves_a_valid_checkpoint`: rewrites the
/// checkpoint forever with increasing generations until killed. Does nothing when run
/// directly (`--ignored`).
#[test]
#[ignore = "child process of sigkill_during_writes_leaves_a_valid_checkpoint"]
fn checkpoint_writer_child() {
    let Some(path) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let path = PathBuf::from(path);
    let mut generation = read::<Big>(&path, BIG_SCHEMA).unwrap().generation;
    loop {
        generation += 1;
        write_atomic(&path, BIG_SCHEMA, &Big::new(generation)).unwrap();
    }
}

#[test]
fn sigkill_during_writes_leaves_a_valid_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.ckpt");
    write_atomic(&path, BIG_SCHEMA, &Big::new(0)).unwrap();
    let exe = std::env::current_exe().unwrap();
    let mut rng = stream(2026, Purpose::Testing, 6);
    let mut last_generation = 0;
    let mut killed_mid_write = 0;
    let rounds = 12;
    for round in 0..rounds {
        let mut child = Command::new(&exe)
            .args(["--exact", "checkpoint_writer_child", "--ignored"])
            .args(["--test-threads=1", "--nocapture"])
            .env(CHILD_ENV, &path)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let delay_ms = uniform(&mut rng, 40.0, 250.0);
        std::thread::sleep(Duration::from_micros((delay_ms * 1000.0) as u64));
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
        let own_temp = dir.path().join(format!(".big.ckpt.tmp.{}", child.id()));
        if own_temp.exists() {
            killed_mid_write += 1;
        }
        let ck: Big = read(&path, BIG_SCHEMA)
            .unwrap_or_else(|e| panic!("round {round}: checkpoint unreadable after SIGKILL: {e}"));
        assert!(ck.is_whole(), "round {round}: torn checkpoint");
        assert!(ck.generation >= last_generation);
        last_generation = ck.generation;
    }
    assert!(last_generation > 0, "no child ever completed a write");
    assert!(
        killed_mid_write > 0,
        "none of {rounds} kills landed during a write; the test proved nothing"
    );
    eprintln!(
        "sigkill test: {killed_mid_write}/{rounds} kills landed mid-write, last generation {last_generation}"
    );
    let info = write_atomic(&path, BIG_SCHEMA, &Big::new(last_generation + 1)).unwrap();
    assert!(info.removed_stale <= 1);
    assert!(stale_temp_files(&path).unwrap().is_empty());
    assert!(read::<Big>(&path, BIG_SCHEMA).unwrap().is_whole());
}

/// A file written by `fuzz/seeds/make_seeds.py`, an independent Python implementation of the
/// documented layout and of postcard's wire format, decodes to the values it wrote.
#[test]
fn file_from_independent_python_writer_decodes() {
    type Seed = (
        u32,
        Vec<f32>,
        String,
        Vec<(u8, Option<i64>)>,
        bool,
        Vec<oac2::rng::StreamState>,
    );
    let file = include_bytes!("../fuzz/seeds/checkpoint_decode/file_rich");
    let (count, floats, text, pairs, flag, streams): Seed = decode(&file[1..], 3).unwrap();
    assert_eq!(count, 123_456);
    assert_eq!(floats, vec![0.0, -1.5, 3.25, f32::INFINITY]);
    assert_eq!(text, "critic1.layer0.weight");
    assert_eq!(pairs, vec![(7, None), (255, Some(-42)), (0, Some(1 << 40))]);
    assert!(flag);
    assert_eq!(streams.len(), 1);
    assert_eq!(streams[0].key.to_vec(), (0u8..32).collect::<Vec<_>>());
    assert_eq!(streams[0].stream, 5);
    assert_eq!(streams[0].word_pos, (1u128 << 100) + 1);
    // And our encoder produces the very same bytes.
    let ours = encode(3, &(count, floats, text, pairs, flag, streams)).unwrap();
    assert_eq!(ours.as_slice(), &file[1..]);
}

// ---- the bulk f32 adapter -----------------------------------------------------------------

#[derive(Debug, Serialize, Deserialize)]
struct Bulk {
    #[serde(with = "oac2::train::checkpoint_file::f32_vec")]
    v: Vec<f32>,
    tail: u8,
}

proptest! {
    #[test]
    fn f32_vec_round_trip_keeps_every_bit(bits in prop::collection::vec(any::<u32>(), 0..300)) {
        let v: Vec<f32> = bits.iter().map(|&b| f32::from_bits(b)).collect();
        let bytes = encode(SCHEMA, &Bulk { v, tail: 5 }).unwrap();
        let back: Bulk = decode(&bytes, SCHEMA).unwrap();
        prop_assert_eq!(back.v.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), bits);
        prop_assert_eq!(back.tail, 5);
    }
}

#[test]
fn f32_vec_wire_is_byte_length_then_little_endian_floats() {
    let b = Bulk {
        v: vec![1.0, -0.0],
        tail: 9,
    };
    // 1.0f32 = 0x3F800000, -0.0f32 = 0x80000000; postcard bytes = varint length + raw.
    assert_eq!(
        postcard::to_allocvec(&b).unwrap(),
        vec![8, 0, 0, 0x80, 0x3F, 0, 0, 0, 0x80, 9]
    );
    // A byte length that is not a multiple of 4 is a decode error, not a panic.
    let odd = postcard::from_bytes::<Bulk>(&[3, 1, 2, 3, 9]);
    assert!(odd.is_err());
    // Self-describing formats work too.
    let json = serde_json::to_string(&b).unwrap();
    let back: Bulk = serde_json::from_str(&json).unwrap();
    assert_eq!(back.v, b.v);
}
