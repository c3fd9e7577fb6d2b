//! Deterministic sharding: a run belongs to shard `hash(run_id) mod n`, so any machine
//! computes the same split from the config alone, with no coordination.

use std::fmt;
use std::str::FromStr;

use crate::error::ExperimentError;

/// Shard `index` of `count` (0-based, as Slurm's `SLURM_ARRAY_TASK_ID` with `--array=0-(n-1)`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: u64,
    /// Number of shards.
    pub count: u64,
}

impl Shard {
    /// The whole experiment as one shard.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether `run_id` (hex, as made by [`crate::plan::run_id`]) falls in this shard.
    pub fn contains(&self, run_id: &str) -> bool {
        shard_of(run_id, self.count) == self.index
    }

    /// A tag for file names, e.g. `shard-2-of-8`.
    pub fn tag(&self) -> String {
        format!("shard-{}-of-{}", self.index, self.count)
    }
}

/// The shard of `run_id` among `count`: its first 64 bits modulo `count`.
pub fn shard_of(run_id: &str, count: u64) -> u64 {
    let head = &run_id[..run_id.len().min(16)];
    let h = u64::from_str_radix(head, 16).unwrap_or_else(|_| {
        // Not a hex id: fall back to FNV-1a of the text, still deterministic.
        run_id.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
            (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
        })
    });
    h % count.max(1)
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = ExperimentError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |reason: &str| ExperimentError::Shard {
            given: s.to_string(),
            reason: reason.to_string(),
        };
        let (i, n) = s.split_once('/').ok_or_else(|| err("missing `/`"))?;
        let index: u64 = i
            .trim()
            .parse()
            .map_err(|_| err("shard index is not a non-negative integer"))?;
        let count: u64 = n
            .trim()
            .parse()
            .map_err(|_| err("shard count is not a positive integer"))?;
        if count == 0 {
            return Err(err("shard count must be at least 1"));
        }
        if index >= count {
            return Err(err("shard index must be below the count"));
        }
        Ok(Shard { index, count })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        assert_eq!(
            "2/8".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 8 }
        );
        for bad in ["8/8", "1/0", "x/2", "3", "-1/2"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad} should be rejected");
        }
    }

    #[test]
    fn every_id_is_in_exactly_one_shard() {
        for k in 0..200u64 {
            let id = format!("{:024x}", k.wrapping_mul(0x9e37_79b9_7f4a_7c15));
            let n = 7;
            let owners = (0..n)
                .filter(|&i| Shard { index: i, count: n }.contains(&id))
                .count();
            assert_eq!(owners, 1);
        }
    }
}
