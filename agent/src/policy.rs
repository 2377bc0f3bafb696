//! What a host agent does when a node of its host ends: the manifest's restart policy
//! (`[hosts.<name>.policy.<node>]`) and its bounds.

use serde::{Deserialize, Serialize};

/// Whether a host agent starts a node again after it failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Stays down, and the status table says how it ended.
    #[default]
    Never,
    /// Started again after an exit other than a clean one (non-zero status, a signal).
    OnFailure,
}

impl Restart {
    pub fn name(self) -> &'static str {
        match self {
            Restart::Never => "never",
            Restart::OnFailure => "on-failure",
        }
    }
}

/// One node's restart policy under a host agent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Policy {
    #[serde(default)]
    pub restart: Restart,
    /// Failures in a row after which it stays down (a run of at least
    /// [`Policy::STABLE_S`] seconds starts the count again).
    #[serde(default = "default_limit")]
    pub limit: u32,
    /// Wait before the first restart, in seconds; doubled for each failure in a row, up to
    /// [`Policy::MAX_BACKOFF_S`].
    #[serde(default = "default_backoff_s")]
    pub backoff_s: f64,
}

impl Policy {
    /// A node that ran this long before it failed is failing afresh.
    pub const STABLE_S: f64 = 60.0;
    /// The back-off never grows beyond this.
    pub const MAX_BACKOFF_S: f64 = 30.0;
    /// Nor is it shorter than this: a node that fails at once is not started in a loop.
    pub const MIN_BACKOFF_S: f64 = 0.5;
    /// Failures in a row a policy may allow at most.
    pub const MAX_LIMIT: u32 = 100;

    /// The field at fault and why, when the policy is out of its bounds.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !(self.backoff_s.is_finite()
            && (Policy::MIN_BACKOFF_S..=Policy::MAX_BACKOFF_S).contains(&self.backoff_s))
        {
            return Err((
                "backoff_s",
                format!(
                    "{} is not a wait of {} to {} s",
                    self.backoff_s,
                    Policy::MIN_BACKOFF_S,
                    Policy::MAX_BACKOFF_S
                ),
            ));
        }
        if self.limit > Policy::MAX_LIMIT {
            return Err((
                "limit",
                format!(
                    "{} is more than {} failures in a row",
                    self.limit,
                    Policy::MAX_LIMIT
                ),
            ));
        }
        Ok(())
    }
}

impl Default for Policy {
    fn default() -> Policy {
        Policy {
            restart: Restart::Never,
            limit: default_limit(),
            backoff_s: default_backoff_s(),
        }
    }
}

fn default_limit() -> u32 {
    5
}

fn default_backoff_s() -> f64 {
    1.0
}
