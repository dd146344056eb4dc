//! The paper's experiments built on the rollout: shocks (Sec. V-C) and the comparisons.

pub mod ablation;
pub mod certificate;
pub mod compare;
pub mod filtered;
pub mod shock;
