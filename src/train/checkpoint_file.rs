//! Versioned, checksummed, crash-safe checkpoint files holding any serde payload.
//!
//! A checkpoint is one file: a fixed 64-byte header followed by the payload encoded with
//! [`postcard`] (compact, deterministic: the same value always gives the same bytes, provided
//! the payload holds no hash maps — use `BTreeMap` or vectors). All integers little-endian.
//!
//! | offset | size | field |
//! |-------:|-----:|-------|
//! | 0      | 8    | magic `b"OAC2CKPT"` |
//! | 8      | 4    | container format version, `u32` ([`FORMAT_VERSION`]) |
//! | 12     | 4    | payload encoding, `u32` (1 = postcard 1.x, [`ENCODING_POSTCARD`]) |
//! | 16     | 4    | payload schema, `u32`, chosen by the writer (what the payload type is) |
//! | 20     | 4    | reserved, must be 0 |
//! | 24     | 8    | payload length in bytes, `u64` |
//! | 32     | 32   | SHA-256 of `payload ‖ header[0..32]` |
//! | 64     | len  | payload |
//!
//! The checksum covers the payload *and* the header fields before it, so any corruption,
//! including of the version, schema or length, is caught; a file decodes only when it is
//! exactly `64 + len` bytes long and the checksum matches.
//!
//! [`write_atomic`] never leaves a half-written file under the target name: it writes a
//! temporary file `.NAME.tmp.PID` in the same directory, fsyncs it, renames it over the target
//! and fsyncs the directory. A crash (or SIGKILL) at any point leaves either the old or the new
//! checkpoint, never a mix; temporary files left by a crash are removed by the next write.
//! Reading never changes anything on disk.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};
use thiserror::Error;

/// First eight bytes of every checkpoint file.
pub const MAGIC: [u8; 8] = *b"OAC2CKPT";
/// The container format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Payload encoding tag for postcard 1.x.
pub const ENCODING_POSTCARD: u32 = 1;
/// Length of the fixed header; the payload starts at this offset.
pub const HEADER_LEN: usize = 64;

/// Byte offsets of the header fields (see the module table).
const OFF_VERSION: usize = 8;
const OFF_ENCODING: usize = 12;
const OFF_SCHEMA: usize = 16;
const OFF_RESERVED: usize = 20;
const OFF_LEN: usize = 24;
const OFF_CHECKSUM: usize = 32;

/// What is wrong with the bytes of a checkpoint (no path: see [`CheckpointError::Invalid`]).
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum FormatError {
    /// The file is shorter than the 64-byte header.
    #[error("truncated header: {needed} bytes needed at offset 0, only {len} present")]
    TruncatedHeader {
        /// Bytes present.
        len: u64,
        /// Bytes the header needs.
        needed: u64,
    },
    /// The first 8 bytes are not `OAC2CKPT`.
    #[error(
        "not a checkpoint: magic at offset 0 is {}, expected {}",
        show_bytes(found),
        show_bytes(expected)
    )]
    BadMagic {
        /// The magic, `OAC2CKPT`.
        expected: [u8; 8],
        /// The first 8 bytes of the file.
        found: [u8; 8],
    },
    /// The container's format version is not the one this build reads.
    #[error("unsupported format version {found} at offset 8 (this build reads version {expected})")]
    UnsupportedVersion {
        /// [`FORMAT_VERSION`].
        expected: u32,
        /// The version in the file.
        found: u32,
    },
    /// The payload encoding tag is not [`ENCODING_POSTCARD`].
    #[error("unknown payload encoding {found} at offset 12 (known: 1 = postcard)")]
    UnknownEncoding {
        /// The tag in the file.
        found: u32,
    },
    /// The reserved header field is not zero.
    #[error("reserved header field at offset 20 is {found}, expected 0")]
    ReservedNonZero {
        /// The value in the file.
        found: u32,
    },
    /// The file ends before the payload length the header declares.
    #[error(
        "truncated payload: header declares {declared} bytes at offset {offset}, only {available} present"
    )]
    TruncatedPayload {
        /// Where the payload starts ([`HEADER_LEN`]).
        offset: u64,
        /// Payload length in the header.
        declared: u64,
        /// Payload bytes present.
        available: u64,
    },
    /// The file goes on after the declared payload.
    #[error("{extra} unexpected bytes after the payload end at offset {offset}")]
    TrailingBytes {
        /// Where the payload ends.
        offset: u64,
        /// Bytes after it.
        extra: u64,
    },
    /// The SHA-256 over header and payload is not the stored one (the file was changed or
    /// damaged).
    #[error(
        "checksum mismatch over header and payload ({len} payload bytes at offset {offset}): stored {stored}, computed {computed}"
    )]
    ChecksumMismatch {
        /// Where the payload starts.
        offset: u64,
        /// Payload length.
        len: u64,
        /// The checksum in the header, hex.
        stored: String,
        /// The checksum of the bytes read, hex.
        computed: String,
    },
    /// The payload is of another kind or schema version than the reader expects.
    #[error("payload schema is {found}, expected {expected}")]
    SchemaMismatch {
        /// The schema the reader asked for.
        expected: u32,
        /// The schema in the header.
        found: u32,
    },
    /// The payload (checksum correct) does not decode as the expected type.
    #[error(
        "payload ({len} bytes at offset {offset}) does not decode as the expected type: {source}"
    )]
    Payload {
        /// Where the payload starts.
        offset: u64,
        /// Payload length.
        len: u64,
        /// postcard's error.
        source: postcard::Error,
    },
    /// The payload decoded without using all of its bytes.
    #[error("payload decoding stopped at offset {offset}, {unread} of {len} payload bytes unread")]
    PayloadTrailing {
        /// Where decoding stopped.
        offset: u64,
        /// Payload length.
        len: u64,
        /// Bytes left unread.
        unread: u64,
    },
}

/// Errors reading or writing a checkpoint file; every variant names the file.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// The file exists and was read, but is not a valid checkpoint of the expected kind.
    #[error("invalid checkpoint {}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong with its bytes.
        reason: FormatError,
    },
    /// An operating-system error; `op` says what was being done.
    #[error("checkpoint {}: could not {op}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done, e.g. `rename the temporary file into place`.
        op: &'static str,
        /// The operating system's error.
        #[source]
        source: io::Error,
    },
    /// The payload could not be encoded (a serde `Serialize` impl failed).
    #[error("checkpoint {}: could not encode the payload", path.display())]
    Encode {
        /// The file being written.
        path: PathBuf,
        /// postcard's error.
        #[source]
        source: postcard::Error,
    },
    /// The target path has no file-name component (e.g. `/` or `..`).
    #[error("checkpoint path {} does not name a file", path.display())]
    NotAFile {
        /// The path given.
        path: PathBuf,
    },
}

/// The decoded header of a checkpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Header {
    /// Container format version (offset 8), [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Payload encoding (offset 12), [`ENCODING_POSTCARD`].
    pub encoding: u32,
    /// Payload schema (offset 16): what kind of payload, chosen by the writer.
    pub schema: u32,
    /// Payload length in bytes (offset 24).
    pub payload_len: u64,
    /// SHA-256 of the payload followed by header bytes 0..32 (offset 32).
    pub checksum: [u8; 32],
}

/// What [`write_atomic`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WriteInfo {
    /// Size of the checkpoint file (header + payload), bytes.
    pub file_len: u64,
    /// Stale temporary files from earlier interrupted writes that were removed.
    pub removed_stale: usize,
}

/// Encodes `payload` as a complete checkpoint (header + payload) in memory.
pub fn encode<T: Serialize + ?Sized>(schema: u32, payload: &T) -> Result<Vec<u8>, postcard::Error> {
    let bytes = vec![0u8; HEADER_LEN];
    Ok(seal(schema, postcard::to_extend(payload, bytes)?))
}

/// A checkpoint file around `payload`, bytes already encoded (e.g. to rewrite an old payload
/// version in a test).
pub fn encode_encoded(schema: u32, payload: &[u8]) -> Vec<u8> {
    let mut bytes = vec![0u8; HEADER_LEN];
    bytes.extend_from_slice(payload);
    seal(schema, bytes)
}

/// Writes the header in front of the payload that follows `HEADER_LEN` placeholder bytes.
fn seal(schema: u32, mut bytes: Vec<u8>) -> Vec<u8> {
    let len = (bytes.len() - HEADER_LEN) as u64;
    let mut hasher = Sha256::new();
    hasher.update(&bytes[HEADER_LEN..]);
    let header = header_bytes(schema, len, hasher);
    bytes[..HEADER_LEN].copy_from_slice(&header);
    bytes
}

/// Checks the header, length and checksum of a complete checkpoint held in `bytes`, and
/// returns the header and the payload bytes. Does not look at the schema or decode.
pub fn verify(bytes: &[u8]) -> Result<(Header, &[u8]), FormatError> {
    let len = bytes.len() as u64;
    if bytes.len() < OFF_ENCODING {
        // Too short even for magic + version: say what we can.
        if bytes.len() >= MAGIC.len() && bytes[..MAGIC.len()] != MAGIC {
            return Err(bad_magic(bytes));
        }
        return Err(FormatError::TruncatedHeader {
            len,
            needed: HEADER_LEN as u64,
        });
    }
    if bytes[..MAGIC.len()] != MAGIC {
        return Err(bad_magic(bytes));
    }
    let format_version = u32_at(bytes, OFF_VERSION);
    if format_version != FORMAT_VERSION {
        return Err(FormatError::UnsupportedVersion {
            expected: FORMAT_VERSION,
            found: format_version,
        });
    }
    if bytes.len() < HEADER_LEN {
        return Err(FormatError::TruncatedHeader {
            len,
            needed: HEADER_LEN as u64,
        });
    }
    let encoding = u32_at(bytes, OFF_ENCODING);
    if encoding != ENCODING_POSTCARD {
        return Err(FormatError::UnknownEncoding { found: encoding });
    }
    let reserved = u32_at(bytes, OFF_RESERVED);
    if reserved != 0 {
        return Err(FormatError::ReservedNonZero { found: reserved });
    }
    let payload_len = u64::from_le_bytes(bytes[OFF_LEN..OFF_LEN + 8].try_into().unwrap());
    let available = len - HEADER_LEN as u64;
    if payload_len > available {
        return Err(FormatError::TruncatedPayload {
            offset: HEADER_LEN as u64,
            declared: payload_len,
            available,
        });
    }
    if payload_len < available {
        return Err(FormatError::TrailingBytes {
            offset: HEADER_LEN as u64 + payload_len,
            extra: available - payload_len,
        });
    }
    let payload = &bytes[HEADER_LEN..];
    let mut hasher = Sha256::new();
    hasher.update(payload);
    hasher.update(&bytes[..OFF_CHECKSUM]);
    let computed: [u8; 32] = hasher.finalize().into();
    let stored: [u8; 32] = bytes[OFF_CHECKSUM..HEADER_LEN].try_into().unwrap();
    if computed != stored {
        return Err(FormatError::ChecksumMismatch {
            offset: HEADER_LEN as u64,
            len: payload_len,
            stored: hex(&stored),
            computed: hex(&computed),
        });
    }
    let header = Header {
        format_version,
        encoding,
        schema: u32_at(bytes, OFF_SCHEMA),
        payload_len,
        checksum: stored,
    };
    Ok((header, payload))
}

/// Decodes a complete checkpoint held in `bytes`: [`verify`], then the schema check, then the
/// postcard decode, which must consume the whole payload.
pub fn decode<T: DeserializeOwned>(bytes: &[u8], schema: u32) -> Result<T, FormatError> {
    let (header, payload) = verify(bytes)?;
    if header.schema != schema {
        return Err(FormatError::SchemaMismatch {
            expected: schema,
            found: header.schema,
        });
    }
    let len = payload.len() as u64;
    let (value, rest) =
        postcard::take_from_bytes::<T>(payload).map_err(|source| FormatError::Payload {
            offset: HEADER_LEN as u64,
            len,
            source,
        })?;
    if !rest.is_empty() {
        return Err(FormatError::PayloadTrailing {
            offset: HEADER_LEN as u64 + len - rest.len() as u64,
            len,
            unread: rest.len() as u64,
        });
    }
    Ok(value)
}

/// The bytes of the checkpoint file at `path`: a regular file (links followed), so a path to
/// `/dev/zero` is an error rather than a read that never ends.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    crate::files::read_regular(path, u64::MAX).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        op: "read the file",
        source,
    })
}

/// Reads and decodes the checkpoint at `path`, expecting payload schema `schema`.
/// Never modifies anything on disk.
pub fn read<T: DeserializeOwned>(path: &Path, schema: u32) -> Result<T, CheckpointError> {
    let bytes = read_bytes(path)?;
    decode(&bytes, schema).map_err(|reason| CheckpointError::Invalid {
        path: path.to_path_buf(),
        reason,
    })
}

/// Reads and checks only the header of the checkpoint at `path` (verifying the checksum, so the
/// whole file is read), without decoding the payload.
pub fn read_header(path: &Path) -> Result<Header, CheckpointError> {
    let bytes = read_bytes(path)?;
    verify(&bytes)
        .map(|(h, _)| h)
        .map_err(|reason| CheckpointError::Invalid {
            path: path.to_path_buf(),
            reason,
        })
}

/// Writes `payload` to `path` atomically: either the previous file or the complete new one is
/// there after any crash. Steps: remove stale temporaries of earlier interrupted writes, write
/// the temporary `.NAME.tmp.PID` next to `path` (payload streamed to disk, hashed on the way),
/// fill in the header, fsync, rename over `path`, fsync the directory.
///
/// On error the temporary file is removed and `path` is untouched.
pub fn write_atomic<T: Serialize + ?Sized>(
    path: &Path,
    schema: u32,
    payload: &T,
) -> Result<WriteInfo, CheckpointError> {
    write_atomic_with(path, schema, payload, &mut || {})
}

/// [`write_atomic`], calling `before_rename` once the temporary file is complete and fsynced
/// and before it is renamed over `path` (a hook for crash tests).
pub fn write_atomic_with<T: Serialize + ?Sized>(
    path: &Path,
    schema: u32,
    payload: &T,
    before_rename: &mut dyn FnMut(),
) -> Result<WriteInfo, CheckpointError> {
    let (dir, name) = split_path(path)?;
    let removed_stale = remove_stale_temps(path)?;
    let tmp = dir.join(format!("{}{}", temp_prefix(&name), std::process::id()));
    let io_err = |op: &'static str, p: &Path| {
        let p = p.to_path_buf();
        move |source| CheckpointError::Io {
            path: p,
            op,
            source,
        }
    };
    let result = (|| {
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(io_err("create the temporary file", &tmp))?;
        let file_len = write_to(file, schema, payload, &tmp)?;
        before_rename();
        fs::rename(&tmp, path).map_err(io_err("rename the temporary file over it", path))?;
        sync_dir(&dir).map_err(io_err("fsync its directory", &dir))?;
        Ok(file_len)
    })();
    match result {
        Ok(file_len) => Ok(WriteInfo {
            file_len,
            removed_stale,
        }),
        Err(e) => {
            // Best effort: the write failed, the target is untouched; do not leave debris.
            let _ = fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Temporary files left in `path`'s directory by interrupted writes of `path`.
pub fn stale_temp_files(path: &Path) -> Result<Vec<PathBuf>, CheckpointError> {
    let (dir, name) = split_path(path)?;
    let prefix = temp_prefix(&name);
    let entries = fs::read_dir(&dir).map_err(|source| CheckpointError::Io {
        path: dir.clone(),
        op: "list the directory",
        source,
    })?;
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| CheckpointError::Io {
            path: dir.clone(),
            op: "list the directory",
            source,
        })?;
        let file_name = entry.file_name();
        if let Some(s) = file_name.to_str()
            && let Some(pid) = s.strip_prefix(&prefix)
            && !pid.is_empty()
            && pid.bytes().all(|b| b.is_ascii_digit())
        {
            found.push(entry.path());
        }
    }
    found.sort();
    Ok(found)
}

/// Streams header placeholder + payload into `file`, then writes the real header and fsyncs.
fn write_to<T: Serialize + ?Sized>(
    file: File,
    schema: u32,
    payload: &T,
    tmp: &Path,
) -> Result<u64, CheckpointError> {
    let io_err = |op: &'static str| {
        let p = tmp.to_path_buf();
        move |source| CheckpointError::Io {
            path: p,
            op,
            source,
        }
    };
    let mut file = file;
    file.write_all(&[0u8; HEADER_LEN])
        .map_err(io_err("write the temporary file"))?;
    let (mut file, hasher, written) = stream_payload(file, payload).map_err(|e| match e {
        StreamError::Io(source) => CheckpointError::Io {
            path: tmp.to_path_buf(),
            op: "write the temporary file",
            source,
        },
        StreamError::Encode(source) => CheckpointError::Encode {
            path: tmp.to_path_buf(),
            source,
        },
    })?;
    let header = header_bytes(schema, written, hasher);
    file.seek(SeekFrom::Start(0))
        .and_then(|_| file.write_all(&header))
        .map_err(io_err("write the temporary file"))?;
    file.sync_all()
        .map_err(io_err("fsync the temporary file"))?;
    Ok(HEADER_LEN as u64 + written)
}

/// Why [`stream_payload`] failed.
enum StreamError {
    /// The first I/O error of the writer, as the OS reported it (e.g. ENOSPC).
    Io(io::Error),
    Encode(postcard::Error),
}

/// Streams `payload` (postcard) into `inner` through a 1 MB buffer (so the hash sees large
/// chunks, not 4-byte floats), hashing what was accepted: `(inner, hash, bytes written)`.
fn stream_payload<W: Write, T: Serialize + ?Sized>(
    inner: W,
    payload: &T,
) -> Result<(W, Sha256, u64), StreamError> {
    let hashing = HashingWriter {
        inner,
        hasher: Sha256::new(),
        written: 0,
        error: None,
    };
    let mut buffered = BufWriter::with_capacity(1 << 20, hashing);
    let encoded = postcard::to_io(payload, &mut buffered).map(|_| ());
    let flushed = buffered.flush();
    // On a failed final flush the writer comes back inside the error: its first error is the
    // one to report, not the wrapper postcard and the buffer saw.
    let mut hashing = match buffered.into_inner() {
        Ok(h) => h,
        Err(e) => {
            let (wrapper, mut buffered) = e.into_parts();
            return Err(StreamError::Io(
                buffered.get_mut().error.take().unwrap_or(wrapper),
            ));
        }
    };
    if let Some(source) = hashing.error.take() {
        return Err(StreamError::Io(source));
    }
    encoded.map_err(StreamError::Encode)?;
    flushed.map_err(StreamError::Io)?;
    Ok((hashing.inner, hashing.hasher, hashing.written))
}

/// The 64 header bytes for a payload of `len` bytes already fed to `hasher`.
fn header_bytes(schema: u32, len: u64, mut hasher: Sha256) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[..OFF_VERSION].copy_from_slice(&MAGIC);
    h[OFF_VERSION..OFF_ENCODING].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    h[OFF_ENCODING..OFF_SCHEMA].copy_from_slice(&ENCODING_POSTCARD.to_le_bytes());
    h[OFF_SCHEMA..OFF_RESERVED].copy_from_slice(&schema.to_le_bytes());
    h[OFF_RESERVED..OFF_LEN].copy_from_slice(&0u32.to_le_bytes());
    h[OFF_LEN..OFF_CHECKSUM].copy_from_slice(&len.to_le_bytes());
    hasher.update(&h[..OFF_CHECKSUM]);
    let digest: [u8; 32] = hasher.finalize().into();
    h[OFF_CHECKSUM..].copy_from_slice(&digest);
    h
}

/// Passes writes through to `inner`, hashing and counting what was accepted. Keeps the
/// original I/O error (postcard only reports that the writer failed).
struct HashingWriter<W> {
    inner: W,
    hasher: Sha256,
    written: u64,
    error: Option<io::Error>,
}

impl<W: Write> Write for HashingWriter<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self.inner.write(buf) {
            Ok(n) => {
                self.hasher.update(&buf[..n]);
                self.written += n as u64;
                Ok(n)
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Err(e),
            Err(e) => {
                let kind = e.kind();
                self.error = Some(e);
                Err(io::Error::new(
                    kind,
                    "checkpoint write failed (see the first error)",
                ))
            }
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

fn split_path(path: &Path) -> Result<(PathBuf, String), CheckpointError> {
    let name =
        path.file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| CheckpointError::NotAFile {
                path: path.to_path_buf(),
            })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((dir, name.to_string()))
}

fn temp_prefix(name: &str) -> String {
    format!(".{name}.tmp.")
}

fn remove_stale_temps(path: &Path) -> Result<usize, CheckpointError> {
    let stale = stale_temp_files(path)?;
    for p in &stale {
        match fs::remove_file(p) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(source) => {
                return Err(CheckpointError::Io {
                    path: p.clone(),
                    op: "remove a stale temporary file",
                    source,
                });
            }
        }
    }
    Ok(stale.len())
}

#[cfg(unix)]
fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> io::Result<()> {
    // Directories cannot be opened for syncing on this platform; the rename is still atomic.
    Ok(())
}

fn u32_at(bytes: &[u8], offset: usize) -> u32 {
    u32::from_le_bytes(bytes[offset..offset + 4].try_into().unwrap())
}

fn bad_magic(bytes: &[u8]) -> FormatError {
    let mut found = [0u8; 8];
    found.copy_from_slice(&bytes[..8]);
    FormatError::BadMagic {
        expected: MAGIC,
        found,
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Serde adapter for `Vec<f32>` fields of large payloads (replay buffers, weights):
/// `#[serde(with = "oac2::train::checkpoint_file::f32_vec")]` stores the vector as one byte
/// string of little-endian `f32`s (postcard: byte-length varint, then the raw bytes) instead of
/// element by element — the same bits (NaN payloads and `-0.0` included), encoded and decoded
/// in bulk. Also works with self-describing formats (JSON gives an array of bytes).
pub mod f32_vec {
    use serde::de::{self, SeqAccess, Visitor};
    use serde::{Deserializer, Serializer};

    /// Writes `v` as one byte string of little-endian `f32`s.
    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        if cfg!(target_endian = "little") {
            s.serialize_bytes(bytemuck::cast_slice(v))
        } else {
            let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            s.serialize_bytes(&bytes)
        }
    }

    /// Reads a byte string written by [`serialize`] (its length must be a multiple of 4).
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        d.deserialize_bytes(F32Bytes)
    }

    struct F32Bytes;

    impl<'de> Visitor<'de> for F32Bytes {
        type Value = Vec<f32>;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a byte string of little-endian f32 values (length a multiple of 4)")
        }

        fn visit_bytes<E: de::Error>(self, b: &[u8]) -> Result<Vec<f32>, E> {
            if !b.len().is_multiple_of(4) {
                return Err(E::invalid_length(b.len(), &self));
            }
            Ok(b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<f32>, A::Error> {
            let mut bytes = Vec::new();
            while let Some(b) = seq.next_element::<u8>()? {
                bytes.push(b);
            }
            self.visit_bytes(&bytes)
        }
    }
}

/// `b"OAC2CKPT"` style rendering: printable ASCII as is, other bytes as `\xNN`.
fn show_bytes(bytes: &[u8]) -> String {
    let mut s = String::from("b\"");
    for &b in bytes {
        if b.is_ascii_graphic() && b != b'"' && b != b'\\' {
            s.push(b as char);
        } else {
            s.push_str(&format!("\\x{b:02x}"));
        }
    }
    s.push('"');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Takes `room` bytes, then fails with ENOSPC like a full disk.
    struct FullAfter {
        room: usize,
    }

    impl Write for FullAfter {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            if self.room == 0 {
                return Err(io::Error::from_raw_os_error(28));
            }
            let n = buf.len().min(self.room);
            self.room -= n;
            Ok(n)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    /// A full disk is named as such (ENOSPC), not hidden behind a "write failed" wrapper,
    /// whether the disk fills inside the buffered stream or at its final flush.
    #[test]
    fn issue_12_a_full_disk_reports_enospc() {
        for (room, len) in [(100, 4 << 20), (10, 1000)] {
            let payload = vec![7u8; len];
            let Err(StreamError::Io(e)) = stream_payload(FullAfter { room }, &payload) else {
                panic!("expected an I/O error");
            };
            assert_eq!(e.raw_os_error(), Some(28), "room {room}: {e}");
            assert_eq!(e.kind(), io::ErrorKind::StorageFull);
        }
    }
}
