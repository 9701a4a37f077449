//! The embedded session store: one file per session in `<data-dir>/sessions/`,
//! written atomically (temp file, fsync, rename, fsync of the directory), so a
//! crash leaves either the old state or the new one, never a torn file.
//!
//! A file is a safetensors buffer: tensor `critic` (the critic's own state,
//! `Critic::to_bytes`, as U8), the streaming buffer's arrays, and metadata
//! `reward_critic.session` with the id, owner, creation time and pending count.

use std::collections::HashMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use safetensors::{tensor::TensorView, Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use crate::critic::{Critic, Rounds, Samples};

const META_KEY: &str = "reward_critic.session";
const VERSION: u32 = 1;
const EXT: &str = "rcs";

/// Everything about a session that is not its critic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionMeta {
    pub id: String,
    /// Owner: SHA-256 of the creating token (hex), or empty without auth.
    pub owner: String,
    pub created_unix: u64,
}

#[derive(Serialize, Deserialize)]
struct FileMeta {
    version: u32,
    session: SessionMeta,
    pending: usize,
}

/// Files that could not be loaded, with the reason.
pub type Skipped = Vec<(PathBuf, String)>;

/// A session read back from disk.
pub struct Loaded {
    pub meta: SessionMeta,
    pub rounds: Rounds,
}

#[derive(Clone, Debug)]
pub struct Store {
    dir: PathBuf,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Store {
    /// Opens (creating) `<data_dir>/sessions`.
    ///
    /// # Errors
    /// When the directory cannot be created.
    pub fn open(data_dir: &Path) -> std::io::Result<Store> {
        let dir = data_dir.join("sessions");
        fs::create_dir_all(&dir)?;
        Ok(Store { dir })
    }

    fn path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.{EXT}"))
    }

    /// Encodes a session.
    pub fn encode(meta: &SessionMeta, rounds: &Rounds) -> Vec<u8> {
        let (critic, buffer, pending) = rounds.parts();
        let mut tensors: Vec<(&str, Vec<u8>, Dtype, usize)> = vec![
            ("critic", critic.to_bytes(), Dtype::U8, 0),
            ("buffer.obs", f32_bytes(&buffer.obs), Dtype::F32, 0),
            ("buffer.actions", f32_bytes(&buffer.actions), Dtype::F32, 0),
            ("buffer.rewards", f32_bytes(&buffer.rewards), Dtype::F32, 0),
        ];
        if let Some(next) = &buffer.next_obs {
            tensors.push(("buffer.next_obs", f32_bytes(next), Dtype::F32, 0));
        }
        for t in &mut tensors {
            t.3 = if t.2 == Dtype::U8 { t.1.len() } else { t.1.len() / 4 };
        }
        let views: Vec<(&str, TensorView)> =
            tensors.iter().map(|(n, b, d, len)| (*n, TensorView::new(*d, vec![*len], b).expect("sizes match"))).collect();
        let file_meta = FileMeta { version: VERSION, session: meta.clone(), pending };
        let info = HashMap::from([(META_KEY.to_string(), serde_json::to_string(&file_meta).expect("serialises"))]);
        safetensors::serialize(views, Some(info)).expect("serialises")
    }

    /// Decodes a session file.
    ///
    /// # Errors
    /// A description of what is wrong with the bytes.
    pub fn decode(bytes: &[u8]) -> Result<Loaded, String> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
        let json = header.metadata().as_ref().and_then(|m| m.get(META_KEY)).ok_or("session metadata missing")?;
        let meta: FileMeta = serde_json::from_str(json).map_err(|e| format!("session metadata: {e}"))?;
        if meta.version != VERSION {
            return Err(format!("unsupported session file version {}", meta.version));
        }
        let critic = Critic::from_bytes(st.tensor("critic").map_err(|e| e.to_string())?.data()).map_err(|e| e.to_string())?;
        let floats = |name: &str| -> Result<Vec<f32>, String> {
            let view = st.tensor(name).map_err(|e| format!("{name}: {e}"))?;
            Ok(view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
        };
        let next_obs = match st.tensor("buffer.next_obs") {
            Ok(_) => Some(floats("buffer.next_obs")?),
            Err(_) => None,
        };
        let buffer = Samples {
            obs: floats("buffer.obs")?,
            actions: floats("buffer.actions")?,
            next_obs,
            rewards: floats("buffer.rewards")?,
        };
        let c = critic.config();
        let rows = buffer.rewards.len();
        if buffer.obs.len() != rows * c.obs_dim || buffer.actions.len() != rows * c.act_dim || meta.pending > rows {
            return Err("streaming buffer does not match the config".into());
        }
        Ok(Loaded { meta: meta.session, rounds: Rounds::from_parts(critic, buffer, meta.pending) })
    }

    /// Writes a session atomically.
    ///
    /// # Errors
    /// I/O errors; the previous file, if any, is left intact.
    pub fn save(&self, meta: &SessionMeta, rounds: &Rounds) -> std::io::Result<()> {
        self.write_atomically(&self.path(&meta.id), &Store::encode(meta, rounds))
    }

    /// Temp file, fsync, rename, fsync of the directory. A failed write removes
    /// its temp file, so a full disk is not kept full by the attempt.
    fn write_atomically(&self, path: &Path, bytes: &[u8]) -> std::io::Result<()> {
        let tmp = path.with_extension(format!("{EXT}.tmp"));
        let written = (|| {
            let mut f = File::create(&tmp)?;
            f.write_all(bytes)?;
            f.sync_all()?;
            fs::rename(&tmp, path)
        })();
        if written.is_err() {
            let _ = fs::remove_file(&tmp);
        }
        written?;
        File::open(&self.dir)?.sync_all()
    }

    /// Whether the store can take a write now: writes, syncs and removes a small
    /// probe file (`.probe`, never loaded as a session).
    ///
    /// # Errors
    /// The write's I/O error.
    pub fn probe(&self) -> std::io::Result<()> {
        let path = self.dir.join(".probe");
        self.write_atomically(&path, &[0u8; 4096])?;
        fs::remove_file(path)
    }

    /// Removes a session's file (absent is fine).
    ///
    /// # Errors
    /// I/O errors other than a missing file.
    pub fn remove(&self, id: &str) -> std::io::Result<()> {
        match fs::remove_file(self.path(id)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// Loads every session file. A file that cannot be read or decoded is
    /// reported in the second list (path, reason) and left where it is.
    ///
    /// # Errors
    /// When the directory itself cannot be read.
    pub fn load_all(&self) -> std::io::Result<(Vec<Loaded>, Skipped)> {
        let (mut loaded, mut failed) = (Vec::new(), Vec::new());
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
            let result = fs::read(&path).map_err(|e| e.to_string()).and_then(|b| Store::decode(&b));
            match result {
                Ok(l) if path.file_stem().and_then(|s| s.to_str()) == Some(l.meta.id.as_str()) => loaded.push(l),
                Ok(l) => failed.push((path, format!("file holds session {}, not its file name", l.meta.id))),
                Err(e) => failed.push((path, e)),
            }
        }
        Ok((loaded, failed))
    }
}
