//! Checkpoints: the whole state of a run (the test, where it is, what its folder holds so far)
//! in a versioned binary file, written so that a complete checkpoint always exists.
//!
//! Layout: the magic `GRNBRKCP`, the format version (u32 LE), the length of the grainbreak
//! version string (u16 LE) and the string, the payload length (u64 LE), the payload's CRC-32
//! (u32 LE), then the payload (postcard, which keeps every `f64` bit for bit). A new checkpoint
//! is written to a temporary file and synced; the old one is renamed to `checkpoint.prev.bin`
//! and the new one renamed into place, so a crash at any moment leaves one complete file.

use super::output::OutputState;
use crate::protocol::{Cursor, OedometerTest};
use std::path::{Path, PathBuf};

/// First bytes of every checkpoint.
pub const MAGIC: &[u8; 8] = b"GRNBRKCP";
/// Format version; a different one is refused (8: the cursor holds the servo's adaptive
/// state; 10: the pair list counts its tests of particles past half the skin; 11: releases
/// without a force cap, the geometric solid and the releases' ledger in the records).
pub const FORMAT_VERSION: u32 = 11;
/// The checkpoint of a run folder.
pub const FILE: &str = "checkpoint.bin";
/// The previous checkpoint, kept until a new one is complete.
pub const PREVIOUS: &str = "checkpoint.prev.bin";

/// A run's checkpoint, as read back.
#[derive(serde::Deserialize)]
pub struct Checkpoint {
    /// Where the run continues.
    pub cursor: Cursor,
    /// The test.
    pub test: OedometerTest,
    /// What the run folder's writer holds.
    pub output: OutputState,
}

/// The same, borrowed for writing (same fields, same order, so the same encoding).
#[derive(serde::Serialize)]
struct CheckpointRef<'a> {
    cursor: &'a Cursor,
    test: &'a OedometerTest,
    output: &'a OutputState,
}

/// A checkpoint that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Missing or unreadable.
    #[error("{path}: cannot read: {message}")]
    Io {
        /// File.
        path: String,
        /// Why.
        message: String,
    },
    /// Not a checkpoint, truncated or corrupted.
    #[error("{path}: not a valid grainbreak checkpoint: {message}")]
    Invalid {
        /// File.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// Written by an incompatible version.
    #[error(
        "{path}: written by grainbreak {written} (checkpoint format {format}); this is grainbreak {ours} (format {FORMAT_VERSION}): resume it with the version that wrote it"
    )]
    Version {
        /// File.
        path: String,
        /// Writer's version.
        written: String,
        /// Writer's format.
        format: u32,
        /// Our version.
        ours: &'static str,
    },
}

const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Encodes a checkpoint.
pub fn encode(
    cursor: &Cursor,
    test: &OedometerTest,
    output: &OutputState,
) -> anyhow::Result<Vec<u8>> {
    let payload = postcard::to_stdvec(&CheckpointRef {
        cursor,
        test,
        output,
    })?;
    let mut b = Vec::with_capacity(payload.len() + 64);
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    b.extend_from_slice(&(VERSION.len() as u16).to_le_bytes());
    b.extend_from_slice(VERSION.as_bytes());
    b.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    b.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    b.extend_from_slice(&payload);
    Ok(b)
}

/// Decodes a checkpoint; `path` names it in errors. Never panics on any input.
pub fn decode(bytes: &[u8], path: &str) -> Result<Checkpoint, CheckpointError> {
    let bad = |m: &str| CheckpointError::Invalid {
        path: path.into(),
        message: m.into(),
    };
    let mut r = bytes;
    let mut take = |n: usize, what: &str| -> Result<&[u8], CheckpointError> {
        if r.len() < n {
            return Err(bad(&format!("truncated in the {what}")));
        }
        let (a, b) = r.split_at(n);
        r = b;
        Ok(a)
    };
    if take(8, "magic")? != MAGIC {
        return Err(bad("wrong magic bytes"));
    }
    let format = u32::from_le_bytes(take(4, "header")?.try_into().expect("4 bytes"));
    let n = u16::from_le_bytes(take(2, "header")?.try_into().expect("2 bytes")) as usize;
    let written = String::from_utf8_lossy(take(n, "header")?).into_owned();
    if format != FORMAT_VERSION || written != VERSION {
        return Err(CheckpointError::Version {
            path: path.into(),
            written,
            format,
            ours: VERSION,
        });
    }
    let len = u64::from_le_bytes(take(8, "header")?.try_into().expect("8 bytes"));
    let crc = u32::from_le_bytes(take(4, "header")?.try_into().expect("4 bytes"));
    let payload = take(
        usize::try_from(len).map_err(|_| bad("payload length"))?,
        "payload",
    )?;
    if crc32fast::hash(payload) != crc {
        return Err(bad("checksum mismatch (the file is corrupted)"));
    }
    postcard::from_bytes(payload).map_err(|e| bad(&format!("payload: {e}")))
}

/// Writes the checkpoint of the run folder `dir`, keeping the previous one until the new one
/// is complete.
pub fn write(
    dir: &Path,
    cursor: &Cursor,
    test: &OedometerTest,
    output: &OutputState,
) -> anyhow::Result<()> {
    let bytes = encode(cursor, test, output)?;
    let (file, prev) = (dir.join(FILE), dir.join(PREVIOUS));
    let tmp = dir.join(format!("{FILE}.tmp-{}", std::process::id()));
    let res = (|| -> std::io::Result<()> {
        {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()?;
        }
        if file.exists() {
            std::fs::rename(&file, &prev)?;
        }
        std::fs::rename(&tmp, &file)
    })();
    if let Err(e) = res {
        let _ = std::fs::remove_file(&tmp);
        anyhow::bail!("{}: cannot write the checkpoint: {e}", file.display());
    }
    Ok(())
}

/// Reads the run folder's checkpoint, or the previous one when the latest is missing or
/// damaged (a crash between the two renames). A version mismatch is not retried.
pub fn read(dir: &Path) -> Result<(Checkpoint, PathBuf), CheckpointError> {
    let try_one = |p: PathBuf| -> Result<(Checkpoint, PathBuf), CheckpointError> {
        let bytes = std::fs::read(&p).map_err(|e| CheckpointError::Io {
            path: p.display().to_string(),
            message: e.to_string(),
        })?;
        decode(&bytes, &p.display().to_string()).map(|c| (c, p))
    };
    match try_one(dir.join(FILE)) {
        Ok(c) => Ok(c),
        Err(e @ CheckpointError::Version { .. }) => Err(e),
        Err(e) => try_one(dir.join(PREVIOUS)).map_err(|_| e),
    }
}
