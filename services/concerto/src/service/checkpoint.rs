//! DIR/experiments/ID/checkpoint.bin: the learner's whole state, written to a temporary file, synced
//! and renamed into place (a crash mid-write leaves the previous checkpoint intact).
//!
//! Layout: `CCKPT001` | u64 len | JSON header | u64 len | SAC state bytes | replay as raw little-endian
//! f32 arrays (obs, act, rew, next_obs, done; lengths from the header).

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

use anyhow::{Context, Result, bail};
use concerto_learner::{LearnerCheckpoint, LearnerCounters, Ledger};
use concerto_sac::ReplayExport;
use serde::{Deserialize, Serialize};

const MAGIC: &[u8; 8] = b"CCKPT001";

/// Service-side state saved with the learner's.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    pub counters: LearnerCounters,
    pub ledger: Ledger,
    /// First write-ahead-log segment not covered by this checkpoint.
    pub wal_from: u64,
    pub best_avg_reward: Option<f64>,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub replay_len: usize,
}

fn put_f32s(w: &mut impl Write, v: &[f32]) -> Result<()> {
    for chunk in v.chunks(1 << 16) {
        let bytes: Vec<u8> = chunk.iter().flat_map(|x| x.to_le_bytes()).collect();
        w.write_all(&bytes)?;
    }
    Ok(())
}

fn get_f32s(r: &mut impl Read, n: usize) -> Result<Vec<f32>> {
    let mut bytes = vec![0u8; n.checked_mul(4).context("checkpoint length overflow")?];
    r.read_exact(&mut bytes).context("checkpoint truncated")?;
    Ok(bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

fn get_u64(r: &mut impl Read) -> Result<u64> {
    let mut b = [0u8; 8];
    r.read_exact(&mut b).context("checkpoint truncated")?;
    Ok(u64::from_le_bytes(b))
}

pub fn write(path: &Path, ck: &LearnerCheckpoint, mut header: Header) -> Result<()> {
    let tmp = path.with_extension("tmp");
    let e = &ck.replay;
    header.counters = ck.counters.clone();
    header.obs_dim = e.obs_dim;
    header.act_dim = e.act_dim;
    header.replay_len = e.rew.len();
    {
        let f = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut w = BufWriter::with_capacity(1 << 20, f);
        w.write_all(MAGIC)?;
        let h = serde_json::to_vec(&header)?;
        w.write_all(&(h.len() as u64).to_le_bytes())?;
        w.write_all(&h)?;
        w.write_all(&(ck.sac_state.len() as u64).to_le_bytes())?;
        w.write_all(&ck.sac_state)?;
        for v in [&e.obs, &e.act, &e.rew, &e.next_obs, &e.done] {
            put_f32s(&mut w, v)?;
        }
        let f = w
            .into_inner()
            .map_err(|e| anyhow::anyhow!("writing {}: {}", tmp.display(), e.error()))?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} into place", tmp.display()))?;
    Ok(())
}

pub fn read(path: &Path) -> Result<(LearnerCheckpoint, Header)> {
    let f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut r = BufReader::with_capacity(1 << 20, f);
    let mut m = [0u8; 8];
    r.read_exact(&mut m)?;
    if &m != MAGIC {
        bail!("{} is not a concerto learner checkpoint", path.display());
    }
    let hl = get_u64(&mut r)? as usize;
    let mut h = vec![0u8; hl];
    r.read_exact(&mut h)?;
    let header: Header = serde_json::from_slice(&h).context("checkpoint header")?;
    let sl = get_u64(&mut r)? as usize;
    let mut sac_state = vec![0u8; sl];
    r.read_exact(&mut sac_state)?;
    let (n, od, ad) = (header.replay_len, header.obs_dim, header.act_dim);
    let replay = ReplayExport {
        obs_dim: od,
        act_dim: ad,
        obs: get_f32s(&mut r, n * od)?,
        act: get_f32s(&mut r, n * ad)?,
        rew: get_f32s(&mut r, n)?,
        next_obs: get_f32s(&mut r, n * od)?,
        done: get_f32s(&mut r, n)?,
    };
    Ok((
        LearnerCheckpoint {
            counters: header.counters.clone(),
            sac_state,
            replay,
        },
        header,
    ))
}
