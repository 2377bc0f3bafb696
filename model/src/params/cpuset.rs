//! A set of CPUs, as `[realtime]` pins the nodes to them.

use serde::{Deserialize, Serialize};

/// A set of CPUs 0..64, written as a list (`[1]`, `[0, 1]`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CpuSet(u64);

impl CpuSet {
    pub const MAX: u16 = 64;

    pub fn of(cpus: &[u16]) -> Result<CpuSet, String> {
        cpus.iter()
            .try_fold(CpuSet(0), |set, &cpu| match cpu < Self::MAX {
                true => Ok(CpuSet(set.0 | 1 << cpu)),
                false => Err(format!("CPU {cpu} is not in 0..{}", Self::MAX)),
            })
    }

    pub fn cpus(self) -> Vec<u16> {
        (0..Self::MAX).filter(|c| self.0 & (1 << c) != 0).collect()
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
}

/// The CPUs as a comma-separated list (`0,1`), as `taskset -c` and `--cpus` take them.
impl std::fmt::Display for CpuSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let list: Vec<String> = self.cpus().iter().map(u16::to_string).collect();
        f.write_str(&list.join(","))
    }
}

impl Serialize for CpuSet {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.cpus().serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for CpuSet {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<CpuSet, D::Error> {
        let cpus = Vec::<u16>::deserialize(deserializer)?;
        CpuSet::of(&cpus).map_err(serde::de::Error::custom)
    }
}
