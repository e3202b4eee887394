//! SAC's replay buffer: a ring of transitions, sampled uniformly, saved whole in checkpoints.

use std::io::{Read, Write};
use std::path::Path;

use rand::Rng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::Batch;

/// A fixed-capacity ring of (s, a, r, s', terminated).
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    len: usize,
    pos: usize,
}

#[derive(Serialize, Deserialize)]
struct Header {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    len: usize,
    pos: usize,
}

const MAGIC: &[u8; 8] = b"LMBRB001";

impl ReplayBuffer {
    /// An empty buffer.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            capacity,
            obs_dim,
            act_dim,
            obs: vec![0.0; capacity * obs_dim],
            actions: vec![0.0; capacity * act_dim],
            rewards: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            terminated: vec![0.0; capacity],
            len: 0,
            pos: 0,
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds a transition, overwriting the oldest when full.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
    ) {
        let (i, d, a) = (self.pos, self.obs_dim, self.act_dim);
        self.obs[i * d..(i + 1) * d].copy_from_slice(obs);
        self.actions[i * a..(i + 1) * a].copy_from_slice(action);
        self.rewards[i] = reward;
        self.next_obs[i * d..(i + 1) * d].copy_from_slice(next_obs);
        self.terminated[i] = if terminated { 1.0 } else { 0.0 };
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut Pcg64Mcg) -> Batch {
        let (d, a) = (self.obs_dim, self.act_dim);
        let mut b = Batch {
            n,
            ..Default::default()
        };
        for _ in 0..n {
            let i = rng.random_range(0..self.len.max(1));
            b.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            b.actions
                .extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            b.rewards.push(self.rewards[i]);
            b.next_obs
                .extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            b.terminated.push(self.terminated[i]);
        }
        b
    }

    /// Writes the buffer (header and the filled rows) to `path`.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        let h = serde_json::to_vec(&Header {
            capacity: self.capacity,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            len: self.len,
            pos: self.pos,
        })?;
        f.write_all(MAGIC)?;
        f.write_all(&(h.len() as u64).to_le_bytes())?;
        f.write_all(&h)?;
        let (n, d, a) = (self.len, self.obs_dim, self.act_dim);
        for arr in [
            &self.obs[..n * d],
            &self.actions[..n * a],
            &self.rewards[..n],
            &self.next_obs[..n * d],
            &self.terminated[..n],
        ] {
            for x in arr {
                f.write_all(&x.to_le_bytes())?;
            }
        }
        f.flush()
    }

    /// Reads a buffer written by [`Self::save`].
    pub fn load(path: &Path) -> std::io::Result<Self> {
        let bad = |m: &str| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: {m}", path.display()),
            )
        };
        let mut f = std::io::BufReader::new(std::fs::File::open(path)?);
        let mut magic = [0u8; 8];
        f.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(bad("not an lmbope replay buffer"));
        }
        let mut len = [0u8; 8];
        f.read_exact(&mut len)?;
        let mut h = vec![0u8; u64::from_le_bytes(len) as usize];
        f.read_exact(&mut h)?;
        let h: Header = serde_json::from_slice(&h).map_err(|_| bad("bad header"))?;
        let mut b = Self::new(h.capacity, h.obs_dim, h.act_dim);
        let (n, d, a) = (h.len, h.obs_dim, h.act_dim);
        let mut read = |dst: &mut [f32]| -> std::io::Result<()> {
            let mut buf = [0u8; 4];
            for x in dst {
                f.read_exact(&mut buf)?;
                *x = f32::from_le_bytes(buf);
            }
            Ok(())
        };
        read(&mut b.obs[..n * d])?;
        read(&mut b.actions[..n * a])?;
        read(&mut b.rewards[..n])?;
        read(&mut b.next_obs[..n * d])?;
        read(&mut b.terminated[..n])?;
        b.len = h.len;
        b.pos = h.pos;
        Ok(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ring_overwrites_oldest_and_round_trips() {
        let mut b = ReplayBuffer::new(3, 2, 1);
        for i in 0..5 {
            let x = i as f32;
            b.push(&[x, x], &[x], x, &[x + 1.0, x + 1.0], i == 4);
        }
        assert_eq!(b.len(), 3);
        let s = b.sample(50, &mut Pcg64Mcg::seed_from_u64(0));
        assert!(
            s.rewards.iter().all(|&r| r >= 2.0),
            "only the last three remain"
        );
        let p = std::env::temp_dir().join(format!("lmbope-rb-{}.bin", std::process::id()));
        b.save(&p).expect("save");
        assert_eq!(ReplayBuffer::load(&p).expect("load"), b);
        let _ = std::fs::remove_file(p);
    }
}
