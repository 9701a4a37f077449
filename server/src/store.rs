//! The embedded session store: one file per session in `<data-dir>/sessions/`,
//! written atomically (temp file, fsync, rename, fsync of the directory), so a
//! crash leaves either the old state or the new one, never a torn file.
//!
//! A file (version 3) is one safetensors buffer:
//! - float32 tensors under two prefixes: `critic.` (the critic's state,
//!   [`Critic::to_parts`]: parameters, Adam's moments, windows) and `buffer.`
//!   (the streaming buffer: `obs`, `actions`, `rewards`, `next_obs`);
//! - one metadata document, `reward_critic.session`: JSON with the version, the
//!   id, owner and creation time, counters, the per-round history and the
//!   critic's own document (`critic`);
//! - `reward_critic.sha256`: a SHA-256 over that document and every tensor
//!   (name and bytes, in name order). A file whose checksum does not match is
//!   renamed `<id>.rcs.corrupt` (kept for inspection, never loaded).
//!
//! Older files still load: version 2 held the critic as a nested safetensors
//! buffer (tensor `critic`, U8) under the same checksum; version 1 had no
//! checksum. The next store of such a session writes version 3.
//!
//! Beside it, `<id>.wal` logs streamed `train=true` samples that are not yet in
//! the file (see [`Store::append_log`]): each record is fsynced before its call
//! is answered, replayed at start, and the log is removed once the session's
//! state is stored.

use std::borrow::Cow;
use std::collections::HashMap;
use std::fs::OpenOptions;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use safetensors::{tensor::TensorView, Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use sha2::{Digest, Sha256};

use reward_critic::critic::{f32_bytes, Batch, Critic, Feature, History, Rounds, Samples, TensorSource};

/// SHA-256 (hex) over the session metadata and each `(name, bytes)` tensor, in name order.
fn checksum<'a>(meta_json: &str, tensors: impl Iterator<Item = (&'a str, &'a [u8])>) -> String {
    let mut sorted: Vec<_> = tensors.collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    let mut h = Sha256::new();
    h.update((meta_json.len() as u64).to_le_bytes());
    h.update(meta_json.as_bytes());
    for (name, bytes) in sorted {
        h.update((name.len() as u64).to_le_bytes());
        h.update(name.as_bytes());
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(bytes);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

const META_KEY: &str = "reward_critic.session";
const CHECKSUM_KEY: &str = "reward_critic.sha256";
/// The sample log's record marker.
const LOG_MAGIC: &[u8; 4] = b"RCW1";
/// The magic of a record with trusted rows: a fifth float count and section, the
/// trusted flags as 0.0 / 1.0.
const LOG_MAGIC_TRUSTED: &[u8; 4] = b"RCW2";
/// A sample-log record's header: the magic (4 bytes), the sequence (u64) and the four
/// float counts (u64 each: obs, actions, rewards, next_obs; [`LOG_MAGIC_TRUSTED`]: a
/// fifth, trusted). The floats follow, then the first [`LOG_SUM`] bytes of the
/// SHA-256 of header and floats.
const LOG_HEADER: usize = 4 + 8 + 4 * 8;
/// Bytes of the record's checksum.
const LOG_SUM: usize = 8;
/// The sample log's length field for an absent `next_obs`.
const NO_NEXT_OBS: u64 = u64::MAX;
/// 3: one document, prefixed tensors. 2 (the critic nested as bytes) and 1 (2 without
/// the checksum) are read.
const VERSION: u32 = 3;
const EXT: &str = "rcs";

/// Everything about a session that is not its critic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionMeta {
    pub id: String,
    /// Owner: SHA-256 of the creating token (hex), or empty without auth.
    pub owner: String,
    pub created_unix: u64,
    /// Deleted once idle this long (seconds); `None`: kept until deleted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ttl_seconds: Option<u64>,
}

#[derive(Serialize, Deserialize)]
struct FileMeta<'a> {
    version: u32,
    session: SessionMeta,
    pending: usize,
    /// Streamed train samples taken (the sample log's sequence).
    #[serde(default)]
    received: u64,
    /// The session's per-round record (files from before it load with none).
    /// Borrowed when writing: a store runs after every round and must not copy it.
    #[serde(default)]
    history: Cow<'a, History>,
    /// The critic's state document (version 3; its tensors are under `critic.`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    critic: Option<serde_json::Value>,
}

/// Why a session file's bytes cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The checksum does not match or is missing: the bytes changed after they were
    /// written. The file is set aside (`.rcs.corrupt`), never loaded.
    #[error("corrupt: {0}")]
    Corrupt(String),
    /// Not a session file this server reads (format, version, or contents that do not fit).
    #[error("{0}")]
    Invalid(String),
}

impl From<String> for DecodeError {
    fn from(reason: String) -> Self {
        DecodeError::Invalid(reason)
    }
}

impl From<&str> for DecodeError {
    fn from(reason: &str) -> Self {
        DecodeError::Invalid(reason.to_string())
    }
}

/// Why one session's file cannot be read back.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{}: {source}", path.display())]
    Unreadable { path: PathBuf, source: std::io::Error },
    #[error("{}: {source}", path.display())]
    Undecodable { path: PathBuf, source: DecodeError },
    #[error("{} holds session {holds}", path.display())]
    OtherSession { path: PathBuf, holds: String },
}

/// A save that failed: before the new file replaced the old one (`replaced ==
/// false`: the disk holds the previous state), or after (the new file is in
/// place, but the directory entry may not be durable).
#[derive(Debug, thiserror::Error)]
#[error("{error}")]
pub struct SaveError {
    pub replaced: bool,
    pub error: std::io::Error,
}

/// Files that could not be loaded, with the reason.
pub type Skipped = Vec<(PathBuf, String)>;

/// A session read back from disk.
pub struct Loaded {
    pub meta: SessionMeta,
    pub rounds: Rounds,
    /// When the file was last written (its mtime, seconds since the Unix epoch; 0 unknown).
    pub stored_unix: u64,
}

#[derive(Clone, Debug)]
pub struct Store {
    dir: PathBuf,
    /// Whether streamed samples are logged before their call is answered.
    sample_log: bool,
}

fn remove_if_present(path: &Path) -> std::io::Result<()> {
    match fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

impl Store {
    /// Opens (creating) `<data_dir>/sessions`.
    ///
    /// # Errors
    /// When the directory cannot be created.
    pub fn open(data_dir: &Path) -> std::io::Result<Store> {
        let dir = data_dir.join("sessions");
        fs::create_dir_all(&dir)?;
        Ok(Store { dir, sample_log: true })
    }

    /// Turns the sample log off: streamed samples short of a round are then
    /// kept in memory only, and lost on a crash (faster per-step calls).
    pub fn without_sample_log(mut self) -> Self {
        self.sample_log = false;
        self
    }

    fn path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.{EXT}"))
    }

    /// Encodes a session.
    pub fn encode(meta: &SessionMeta, rounds: &Rounds) -> Vec<u8> {
        let (critic, buffer, pending) = rounds.parts();
        let state = critic.to_parts();
        let mut tensors: Vec<(String, &[f32])> =
            state.tensors.iter().map(|(name, v)| (format!("critic.{name}"), v.as_ref())).collect();
        tensors.extend([
            ("buffer.obs".to_string(), buffer.obs.as_slice()),
            ("buffer.actions".to_string(), buffer.actions.as_slice()),
            ("buffer.rewards".to_string(), buffer.rewards.as_slice()),
        ]);
        if let Some(next) = &buffer.next_obs {
            tensors.push(("buffer.next_obs".to_string(), next.as_slice()));
        }
        // Flags as 0.0 / 1.0, so that every tensor of the file is float32.
        let trusted: Vec<f32> = buffer.trusted.iter().map(|&t| f32::from(u8::from(t))).collect();
        if !trusted.is_empty() {
            tensors.push(("buffer.trusted".to_string(), trusted.as_slice()));
        }
        let file_meta = FileMeta {
            version: VERSION,
            session: meta.clone(),
            pending,
            received: rounds.received(),
            history: Cow::Borrowed(rounds.history()),
            critic: Some(state.meta),
        };
        let json = serde_json::to_string(&file_meta).expect("serialises");
        let sum = checksum(&json, tensors.iter().map(|(n, v)| (n.as_str(), f32_bytes(v))));
        let views = tensors
            .iter()
            .map(|(n, v)| (n.as_str(), TensorView::new(Dtype::F32, vec![v.len()], f32_bytes(v)).expect("sizes match")));
        let info = HashMap::from([(META_KEY.to_string(), json), (CHECKSUM_KEY.to_string(), sum)]);
        safetensors::serialize(views, Some(info)).expect("serialises")
    }

    /// Decodes a session file (this version or an older one).
    ///
    /// # Errors
    /// A description of what is wrong with the bytes.
    pub fn decode(bytes: &[u8]) -> Result<Loaded, DecodeError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
        let json = header.metadata().as_ref().and_then(|m| m.get(META_KEY)).ok_or("session metadata missing")?;
        let meta: FileMeta = serde_json::from_str(json).map_err(|e| format!("session metadata: {e}"))?;
        let stored_sum = header.metadata().as_ref().and_then(|m| m.get(CHECKSUM_KEY));
        match (meta.version, stored_sum) {
            (2 | VERSION, Some(want)) => {
                let tensors = st.tensors();
                let got = checksum(json, tensors.iter().map(|(n, v)| (n.as_str(), v.data())));
                if &got != want {
                    return Err(DecodeError::Corrupt(format!("checksum {got} does not match the stored {want}")));
                }
            }
            (2 | VERSION, None) => return Err(DecodeError::Corrupt("the checksum is missing".into())),
            (1, _) => {} // written before checksums
            (v, _) => return Err(format!("unsupported session file version {v}").into()),
        }
        let critic = match (meta.version, meta.critic) {
            (VERSION, Some(doc)) => Critic::from_parts(doc, &TensorSource::new(&st, "critic.")),
            (VERSION, None) => return Err("the critic's state document is missing".into()),
            // Versions 1 and 2: the critic's own safetensors buffer, nested as a U8 tensor.
            _ => Critic::from_bytes(st.tensor("critic").map_err(|e| e.to_string())?.data()),
        }
        .map_err(|e| e.to_string())?;
        let tensors = TensorSource::new(&st, "buffer.");
        let floats = |name: &str| tensors.require(name).map_err(|e| e.to_string());
        let buffer = Samples {
            obs: floats("obs")?,
            actions: floats("actions")?,
            next_obs: tensors.get("next_obs").map_err(|e| e.to_string())?,
            rewards: floats("rewards")?,
            trusted: tensors
                .get("trusted")
                .map_err(|e| e.to_string())?
                .unwrap_or_default()
                .into_iter()
                .map(|t| t != 0.0)
                .collect(),
        };
        let c = critic.config();
        let rows = buffer.rewards.len();
        let needs_next = c.features.contains(&Feature::NextObs);
        if buffer.obs.len() != rows * c.obs_dim
            || buffer.actions.len() != rows * c.act_dim
            || buffer.next_obs.as_ref().map(Vec::len) != needs_next.then_some(rows * c.obs_dim)
            || !(buffer.trusted.is_empty() || buffer.trusted.len() == rows)
            || meta.pending > rows
        {
            return Err("streaming buffer does not match the config".into());
        }
        // The buffer's samples are trusted by every later round (they were checked when
        // they arrived), so a file's are checked as a request's would be.
        if rows > 0 {
            buffer.as_batch().check(c).map_err(|e| format!("streaming buffer: {e}"))?;
        }
        let rounds = Rounds::from_parts(critic, buffer, meta.pending, meta.received).with_history(meta.history.into_owned());
        Ok(Loaded { meta: meta.session, rounds, stored_unix: 0 })
    }

    /// Writes a session atomically.
    ///
    /// # Errors
    /// I/O errors; the previous file, if any, is left intact.
    pub fn save(&self, meta: &SessionMeta, rounds: &Rounds) -> Result<(), SaveError> {
        self.write_atomically(&self.path(&meta.id), &Store::encode(meta, rounds))
    }

    /// Temp file, fsync, rename, fsync of the directory. A failed write removes
    /// its temp file, so a full disk is not kept full by the attempt.
    fn write_atomically(&self, path: &Path, bytes: &[u8]) -> Result<(), SaveError> {
        let tmp = path.with_extension(format!("{EXT}.tmp"));
        let written = (|| {
            let mut f = File::create(&tmp)?;
            f.write_all(bytes)?;
            f.sync_all()?;
            fs::rename(&tmp, path)
        })();
        if let Err(error) = written {
            let _ = fs::remove_file(&tmp);
            return Err(SaveError { replaced: false, error });
        }
        self.sync_dir().map_err(|error| SaveError { replaced: true, error })
    }

    fn sync_dir(&self) -> std::io::Result<()> {
        File::open(&self.dir)?.sync_all()
    }

    /// Whether the store can take a write now: writes, syncs and removes a small
    /// probe file (`.probe`, never loaded as a session).
    ///
    /// # Errors
    /// The write's I/O error.
    pub fn probe(&self) -> std::io::Result<()> {
        let path = self.dir.join(".probe");
        self.write_atomically(&path, &[0u8; 4096]).map_err(|e| e.error)?;
        fs::remove_file(path)
    }

    /// Removes a session's file (absent is fine).
    ///
    /// # Errors
    /// I/O errors other than a missing file.
    pub fn remove(&self, id: &str) -> std::io::Result<()> {
        remove_if_present(&self.path(id))?;
        self.sync_dir()
    }

    fn log_path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.wal"))
    }

    /// Appends a streamed batch to the session's sample log and fsyncs it.
    /// `seq` is the session's received count before the batch.
    ///
    /// # Errors
    /// I/O errors; a torn record at the log's end is ignored at replay.
    pub fn append_log(&self, id: &str, seq: u64, batch: &Batch) -> std::io::Result<()> {
        if !self.sample_log {
            return Ok(());
        }
        let trusted: Vec<f32> = match batch.trusted.filter(|_| batch.any_trusted()) {
            Some(t) => t.iter().map(|&b| f32::from(u8::from(b))).collect(),
            None => Vec::new(),
        };
        let floats = [batch.obs, batch.actions, batch.rewards, batch.next_obs.unwrap_or(&[]), &trusted];
        let mut rec = Vec::with_capacity(LOG_HEADER + 8 + LOG_SUM + 4 * floats.iter().map(|f| f.len()).sum::<usize>());
        rec.extend_from_slice(if trusted.is_empty() { LOG_MAGIC } else { LOG_MAGIC_TRUSTED });
        rec.extend_from_slice(&seq.to_le_bytes());
        for f in &floats[..3] {
            rec.extend_from_slice(&(f.len() as u64).to_le_bytes());
        }
        // An absent next_obs is not an empty one (obs_dim 0).
        rec.extend_from_slice(&batch.next_obs.map_or(NO_NEXT_OBS, |n| n.len() as u64).to_le_bytes());
        if !trusted.is_empty() {
            rec.extend_from_slice(&(trusted.len() as u64).to_le_bytes());
        }
        for f in floats {
            rec.extend_from_slice(f32_bytes(f));
        }
        let sum = Sha256::digest(&rec);
        rec.extend_from_slice(&sum[..LOG_SUM]);
        let mut f = OpenOptions::new().create(true).append(true).open(self.log_path(id))?;
        let before = f.metadata()?.len();
        let written = f.write_all(&rec).and_then(|()| f.sync_data());
        if let Err(e) = written {
            // Take the partial record back, so that later records are not hidden behind it.
            return Err(match f.set_len(before).and_then(|()| f.sync_data()) {
                Ok(()) => e,
                Err(t) => std::io::Error::new(e.kind(), format!("{e}; and the log could not be cut back ({t})")),
            });
        }
        if before == 0 {
            self.sync_dir()?; // a new log: make its directory entry durable too
        }
        Ok(())
    }

    /// The logged batches `(seq, samples)`, in order, up to the first torn or
    /// corrupt record.
    pub fn read_log(&self, id: &str) -> Vec<(u64, Samples)> {
        let Ok(bytes) = fs::read(self.log_path(id)) else { return Vec::new() };
        let mut out = Vec::new();
        let mut at = 0;
        let u64_at = |b: &[u8], i: usize| b.get(i..i + 8).map(|s| u64::from_le_bytes(s.try_into().expect("8 bytes")));
        while at + LOG_HEADER <= bytes.len() && (&bytes[at..at + 4] == LOG_MAGIC || &bytes[at..at + 4] == LOG_MAGIC_TRUSTED) {
            let seq = u64_at(&bytes, at + 4).expect("in bounds");
            let counts = if &bytes[at..at + 4] == LOG_MAGIC_TRUSTED { 5 } else { 4 };
            let header = LOG_HEADER + 8 * (counts - 4);
            let Some(raw) = (0..counts).map(|k| u64_at(&bytes, at + 12 + 8 * k)).collect::<Option<Vec<u64>>>() else { break };
            let has_next = raw[3] != NO_NEXT_OBS;
            let mut lens: Vec<usize> = raw.iter().map(|&l| if l == NO_NEXT_OBS { 0 } else { l as usize }).collect();
            lens.resize(5, 0);
            let Some(body) = lens.iter().try_fold(0usize, |acc, &l| acc.checked_add(l.checked_mul(4)?)) else { break };
            let Some(end) = (at + header).checked_add(body).filter(|e| e.checked_add(LOG_SUM).is_some_and(|t| t <= bytes.len()))
            else {
                break;
            };
            if Sha256::digest(&bytes[at..end])[..LOG_SUM] != bytes[end..end + LOG_SUM] {
                break;
            }
            let mut cursor = at + header;
            let mut take = |n: usize| {
                let v: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes[cursor..cursor + 4 * n]);
                cursor += 4 * n;
                v
            };
            let (obs, actions, rewards, next) = (take(lens[0]), take(lens[1]), take(lens[2]), take(lens[3]));
            let trusted = take(lens[4]).into_iter().map(|t| t != 0.0).collect();
            out.push((seq, Samples { obs, actions, rewards, next_obs: has_next.then_some(next), trusted }));
            at = end + LOG_SUM;
        }
        out
    }

    /// Removes the sample log (after the state that holds its samples was stored).
    ///
    /// # Errors
    /// I/O errors other than a missing log.
    pub fn clear_log(&self, id: &str) -> std::io::Result<()> {
        remove_if_present(&self.log_path(id))
    }

    /// Renames a log that cannot be replayed whole to `<id>.wal.corrupt`, kept for inspection.
    pub fn set_log_aside(&self, id: &str) -> std::io::Result<PathBuf> {
        let aside = self.dir.join(format!("{id}.wal.corrupt"));
        fs::rename(self.log_path(id), &aside)?;
        Ok(aside)
    }

    /// Reads one session's file back (a session unloaded from memory).
    ///
    /// # Errors
    /// Why the file cannot be read or decoded.
    pub fn load(&self, id: &str) -> Result<Loaded, LoadError> {
        let path = self.path(id);
        let bytes = fs::read(&path).map_err(|source| LoadError::Unreadable { path: path.clone(), source })?;
        let loaded = Store::decode(&bytes).map_err(|source| LoadError::Undecodable { path: path.clone(), source })?;
        if loaded.meta.id != id {
            return Err(LoadError::OtherSession { path, holds: loaded.meta.id });
        }
        Ok(Loaded { stored_unix: modified_unix(&path), ..loaded })
    }

    /// Loads every session file, handing each to `each` as it is read (so that a
    /// caller keeping only a summary never holds them all). A file that cannot be
    /// read or decoded is reported in the list returned (path, reason) and left where it is.
    ///
    /// # Errors
    /// When the directory itself cannot be read.
    pub fn load_each(&self, mut each: impl FnMut(Loaded)) -> std::io::Result<Skipped> {
        let mut failed = Vec::new();
        let mut paths: Vec<PathBuf> = fs::read_dir(&self.dir)?.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for path in paths {
            match path.extension().and_then(|e| e.to_str()) {
                Some(EXT) => {}
                // A temp file is a write that never finished: its session's previous file stands.
                Some("tmp") => {
                    let _ = fs::remove_file(&path);
                    continue;
                }
                _ => continue,
            }
            let result = fs::read(&path).map_err(|e| DecodeError::Invalid(e.to_string())).and_then(|b| Store::decode(&b));
            match result {
                Ok(l) if path.file_stem().and_then(|s| s.to_str()) == Some(l.meta.id.as_str()) => {
                    each(Loaded { stored_unix: modified_unix(&path), ..l });
                }
                Ok(l) => failed.push((path, format!("file holds session {}, not its file name", l.meta.id))),
                Err(e @ DecodeError::Corrupt(_)) => {
                    // Kept for inspection under another name, so it is neither loaded nor lost.
                    let aside = path.with_extension(format!("{EXT}.corrupt"));
                    let moved = fs::rename(&path, &aside)
                        .map_or_else(|r| format!("; not moved aside: {r}"), |()| format!("; moved to {}", aside.display()));
                    failed.push((path, format!("{e}{moved}")));
                }
                Err(e) => failed.push((path, e.to_string())),
            }
        }
        Ok(failed)
    }

    /// [`Store::load_each`] collected.
    ///
    /// # Errors
    /// When the directory itself cannot be read.
    pub fn load_all(&self) -> std::io::Result<(Vec<Loaded>, Skipped)> {
        let mut loaded = Vec::new();
        let failed = self.load_each(|l| loaded.push(l))?;
        Ok((loaded, failed))
    }
}

/// A file's modification time in seconds since the Unix epoch (0 when unknown).
fn modified_unix(path: &Path) -> u64 {
    fs::metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_secs())
}
