//! The paper's experiments built on the rollout: shocks (Sec. V-C) and the comparisons.

pub mod certificate;
pub mod ablation;
pub mod shock;
