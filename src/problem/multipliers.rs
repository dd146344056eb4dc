//! The multipliers α (terminal, obstacle, interaction) and β (the three HJB penalties).

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize};

/// α = (α₁, α₂, α₃) weigh G, Q and W; β = (β₁, β₂, β₃) weigh c_HJt, c_HJfin and c_HJgrad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Multipliers {
    #[serde(deserialize_with = "three")]
    pub alpha: [f32; 3],
    #[serde(deserialize_with = "three")]
    pub beta: [f32; 3],
}

/// Exactly three numbers, for `deserialize_with`: serde reads a `[f32; 3]` from the first three
/// entries of a longer TOML array and drops the rest without a word (`alpha = [50, 1e4, 300,
/// 0, 0, 0]` trained with the shipped β), so the whole array is read and its length checked.
pub fn three<'de, D: Deserializer<'de>>(d: D) -> Result<[f32; 3], D::Error> {
    let v = Vec::<f32>::deserialize(d)?;
    <[f32; 3]>::try_from(v.as_slice())
        .map_err(|_| D::Error::invalid_length(v.len(), &"exactly three numbers"))
}

/// [`three`] for an optional key (with `#[serde(default)]`).
pub fn three_or_none<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f32; 3]>, D::Error> {
    three(d).map(Some)
}

impl Multipliers {
    /// The six numbers in the reference's order α₁ α₂ α₃ β₁ β₂ β₃.
    pub fn to_array(&self) -> [f32; 6] {
        let [a1, a2, a3] = self.alpha;
        let [b1, b2, b3] = self.beta;
        [a1, a2, a3, b1, b2, b3]
    }

    /// From the reference's order α₁ α₂ α₃ β₁ β₂ β₃.
    pub fn from_array(v: [f32; 6]) -> Self {
        Multipliers {
            alpha: [v[0], v[1], v[2]],
            beta: [v[3], v[4], v[5]],
        }
    }
}
